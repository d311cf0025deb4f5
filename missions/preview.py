"""Fold a mission through the planning context without a robot: what `omnilab check` prints and
`omnilab plan` draws, and the same stepping the IPC-1 executor uses (`advance`).

Why a dry run matters: a mission that plans here plans identically on the robot (same planners,
same limits, same 10 ms quantisation), so a student sees durations, distances and peak speeds,
and any planning error with its file:line:col, before anything moves.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from missions.base import MOTION, RECORD, SENSOR, SETTING, PlanContext, Task, TaskTypes, fmt
from missions.mission import Mission
from missions.planning import Plan
from missions.registry import default_registry
from omnilab.errors import UsageError
from omnilab.geometry import Pose2D
from omnilab.robot import Robot

MAX_PREVIEW_STEPS = 100_000  # a `repeat 1000000` is fine to run, not to tabulate


@dataclass(frozen=True)
class TaskPreview:
    """One task of the unrolled mission, as planned."""

    task: Task
    category: str
    kind: str  # plan kind ("line", "rotate", "arc", "wait") or the task type's name
    passes: str  # "2/4" inside a repeat
    start_s: float  # mission time when the task starts [s]
    duration_s: float
    distance_m: float
    peak_speed_m_s: float
    peak_turn_rate_rad_s: float
    start_pose: Pose2D
    end_pose: Pose2D
    plans: tuple[Plan, ...]
    note: str = ""

    @property
    def line(self) -> int:
        return self.task.line

    @property
    def statement(self) -> str:
        return self.task.statement

    def summary(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "line": self.line,
            "statement": self.statement,
            "passes": self.passes,
            "start_s": self.start_s,
            "duration_s": self.duration_s,
            "distance_m": self.distance_m,
            "peak_speed_m_s": self.peak_speed_m_s,
            "peak_turn_rate_rad_s": self.peak_turn_rate_rad_s,
            "note": self.note,
        }


@dataclass(frozen=True)
class Preview:
    mission: Mission
    start_pose: Pose2D
    items: tuple[TaskPreview, ...]
    end: PlanContext

    @property
    def plans(self) -> list[Plan]:
        """Every plan in execution order (for drawing)."""
        return [p for item in self.items for p in item.plans]

    @property
    def duration_s(self) -> float:
        return sum(i.duration_s for i in self.items)

    @property
    def distance_m(self) -> float:
        return sum(i.distance_m for i in self.items)

    @property
    def peak_speed_m_s(self) -> float:
        return max((i.peak_speed_m_s for i in self.items), default=0.0)

    @property
    def peak_turn_rate_rad_s(self) -> float:
        return max((i.peak_turn_rate_rad_s for i in self.items), default=0.0)

    @property
    def skipped(self) -> list[TaskPreview]:
        return [i for i in self.items if i.note.startswith("skipped")]


def advance(
    task: Task, ctx: PlanContext, registry: TaskTypes
) -> tuple[tuple[Plan, ...], PlanContext]:
    """Plan one task from `ctx`: its plans (maybe none) and the context after it.

    A planner's ValueError (a degenerate motion) becomes a SourceError at the task's line.
    """
    task_type = registry.get(task.type_name)
    try:
        planned = task_type.plan(task, ctx)
    except ValueError as exc:
        raise task.error(f"cannot plan '{task.statement}': {exc}") from None
    plans: tuple[Plan, ...]
    if planned is None:
        plans = ()
    elif isinstance(planned, Plan):
        plans = (planned,)
    else:
        plans = tuple(planned)
    after = task_type.apply(task, ctx)
    if plans:
        after = after.replace(pose=plans[-1].end)
    return plans, after


def preview(
    mission: Mission,
    robot: Robot,
    start_pose: Pose2D | None = None,
    *,
    registry: TaskTypes | None = None,
    base_dir: Path | None = None,
) -> Preview:
    """Plan every task of the mission in order, repeats unrolled."""
    registry = registry or mission.registry or default_registry()
    if base_dir is None and mission.source and not mission.source.startswith("<"):
        base_dir = Path(mission.source).resolve().parent
    ctx = PlanContext.start(robot, start_pose, base_dir)
    first = ctx.pose
    items: list[TaskPreview] = []
    t = 0.0
    for n, step in enumerate(mission.steps()):
        if n >= MAX_PREVIEW_STEPS:
            raise UsageError(
                f"{mission.source}: the preview stops after {MAX_PREVIEW_STEPS} tasks "
                "(a very large repeat?)"
            )
        task = step.task
        task_type = registry.get(task.type_name)
        before = ctx
        plans, ctx = advance(task, ctx, registry)
        duration = sum((p.duration_s for p in plans), 0.0)
        kinds = sorted({p.kind for p in plans})
        items.append(
            TaskPreview(
                task=task,
                category=task_type.category,
                kind=kinds[0] if len(kinds) == 1 else task.type_name,
                passes=step.label,
                start_s=t,
                duration_s=duration,
                distance_m=sum((p.distance_m for p in plans), 0.0),
                peak_speed_m_s=max((p.peak_speed_m_s for p in plans), default=0.0),
                peak_turn_rate_rad_s=max((p.peak_turn_rate_rad_s for p in plans), default=0.0),
                start_pose=before.pose,
                end_pose=ctx.pose,
                plans=plans,
                note=_note(task, task_type.category, plans, task_type),
            )
        )
        t += duration
    return Preview(mission, first, tuple(items), ctx)


def _note(task: Task, category: str, plans: Sequence[Plan], task_type: object) -> str:
    """A few words for the table: what a task that does not move does."""
    if category == MOTION and not plans:
        return str(getattr(task_type, "skip_note", "skipped in preview (needs run-time data)"))
    if task.type_name == "pause":
        return "waits for the operator to resume"
    if category in (SETTING, SENSOR, RECORD):
        return _setting_note(task)
    if len(plans) > 1:
        return f"{len(plans)} segments"
    return ""


def _setting_note(task: Task) -> str:
    from missions import builtin as b

    match task:
        case b.SetSpeed():
            return f"speed {fmt(task.speed_m_s)} m/s"
        case b.SetAccel():
            return f"accel {fmt(task.accel_m_s2)} m/s^2"
        case b.SetTurnRate():
            return f"turn rate {fmt(_deg(task.turn_rate_rad_s))} deg/s"
        case b.SetTurnAccel():
            return f"turn accel {fmt(_deg(task.turn_accel_rad_s2))} deg/s^2"
        case b.SetStopDistance():
            return f"stop distance {fmt(task.stop_distance_m)} m"
        case b.SetPose():
            p = task.pose
            return f"odometer set to ({fmt(p.x_m)}, {fmt(p.y_m)}) m, {fmt(_deg(p.heading_rad))} deg"
        case b.SonarSwitch():
            which = " ".join(str(i) for i in task.sensors)
            return f"sonar {which} {'on' if task.on else 'off'} (sent to IPC-2)"
        case b.SonarPeriod():
            return f"sonar scan every {fmt(task.period_s * 1000.0)} ms (sent to IPC-2)"
        case b.RecordStart():
            return f"recording to {task.path}"
        case b.RecordStop():
            return "recording stops"
    return ""


def _deg(rad: float) -> float:
    import math

    return math.degrees(rad)
