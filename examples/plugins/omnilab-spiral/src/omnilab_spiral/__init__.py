"""Two task types added from outside the platform, the way the paper meant its openness.

- `spiral TURNS PITCH`: a spiral of half-circle arcs whose radius grows by PITCH/2 at every half
  turn (so by PITCH per turn), translation only, starting straight ahead. Built on `plan_arc`.
- `polygon N SIDE`: a regular N-gon of side SIDE metres, driven counter-clockwise by translation
  (heading unchanged), starting straight ahead. Built on `plan_line`.

Each is a grammar fragment, a `build` that validates the words into a frozen dataclass task, and
a `plan` that returns the Plans (one per arc or side) the IPC-1 interpolator will run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from missions import MOTION, Args, PlanContext, Task, TaskTypeBase
from missions.planning import Plan, plan_arc, plan_line

__all__ = ["Polygon", "PolygonType", "Spiral", "SpiralType", "spiral_radii"]


@dataclass(frozen=True)
class Spiral(Task):
    turns: float  # full turns, may be fractional in half turns
    pitch_m: float  # radius growth per full turn [m]


def spiral_radii(turns: float, pitch_m: float) -> list[float]:
    """Radius of each half-circle arc: PITCH/2, PITCH, 3 PITCH/2, ..."""
    halves = round(2 * turns)
    return [(k + 1) * pitch_m / 2 for k in range(halves)]


class SpiralType(TaskTypeBase):
    name = "spiral"
    grammar = 'spiral: "spiral" NUMBER NUMBER'
    category = MOTION
    usage = "spiral TURNS PITCH  (turns in steps of 0.5, m per turn)"

    def build(self, args: Args) -> Task:
        turns, pitch = args.numbers()
        if turns <= 0 or abs(2 * turns - round(2 * turns)) > 1e-9:
            raise args.error(0, f"spiral turns {turns:g} must be a positive multiple of 0.5")
        if pitch <= 0:
            raise args.error(1, f"spiral pitch {pitch:g} m must be greater than zero")
        return Spiral(turns, pitch)

    def plan(self, task: Spiral, ctx: PlanContext) -> list[Plan]:
        plans: list[Plan] = []
        here = ctx.pose
        h = ctx.pose.heading_rad  # the spiral is drawn in the frame of the start heading
        for k, r in enumerate(spiral_radii(task.turns, task.pitch_m)):
            # The centre lies on the normal of the current tangent: left of the start for the
            # first arc, then alternately behind and ahead across the spiral's axis.
            side = 1.0 if k % 2 == 0 else -1.0
            offset = (-math.sin(h) * r * side, math.cos(h) * r * side)
            plan = plan_arc(here, offset, math.pi, ctx.limits, ctx.period_s)
            plans.append(plan)
            here = plan.end
        return plans


@dataclass(frozen=True)
class Polygon(Task):
    sides: int
    side_m: float


class PolygonType(TaskTypeBase):
    name = "polygon"
    grammar = 'polygon: "polygon" INT NUMBER'
    category = MOTION
    usage = "polygon N SIDE  (N >= 3 sides of SIDE m)"

    def build(self, args: Args) -> Task:
        n = args.integer(0)
        side = args.number(1)
        if n < 3:
            raise args.error(0, f"polygon needs at least 3 sides, got {n}")
        if side <= 0:
            raise args.error(1, f"polygon side {side:g} m must be greater than zero")
        return Polygon(n, side)

    def plan(self, task: Polygon, ctx: PlanContext) -> list[Plan]:
        plans: list[Plan] = []
        here = ctx.pose
        for k in range(task.sides):
            direction = ctx.pose.heading_rad + 2 * math.pi * k / task.sides
            goal = (
                here.x_m + task.side_m * math.cos(direction),
                here.y_m + task.side_m * math.sin(direction),
            )
            plan = plan_line(here, goal, ctx.limits, ctx.period_s)
            plans.append(plan)
            here = plan.end
        return plans
