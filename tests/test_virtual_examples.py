"""Every shipped example mission completes on the virtual clock and ends where its plan ends.

The expected end is the planner's (the paper's trapezoid and arc equations, `tasks.preview`),
mapped into the world frame: the odometer starts at the world's start pose W unless the task sets
it (`pose ...`, P at the first motion); the truth then is T = W * P^-1 applied to the plan's end.
Tolerance: 3 cm and 2 deg, the servo's in-position band plus the odometer's drift from tyre slip.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

from missions import load_mission
from missions.preview import preview
from omnilab.geometry import Pose2D, wrap_angle
from omnilab.robot import Robot
from omnilab_app.virtual import VirtualRun
from sim.worldfile import load_world

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
TASKS = sorted(p.name for p in EXAMPLES.glob("*.task"))


def _compose(a: Pose2D, b: Pose2D) -> Pose2D:
    """a * b: pose b expressed in a's frame, taken to the outer frame."""
    c, s = math.cos(a.heading_rad), math.sin(a.heading_rad)
    return Pose2D(
        a.x_m + c * b.x_m - s * b.y_m,
        a.y_m + s * b.x_m + c * b.y_m,
        wrap_angle(a.heading_rad + b.heading_rad),
    )


def _inverse(p: Pose2D) -> Pose2D:
    c, s = math.cos(p.heading_rad), math.sin(p.heading_rad)
    return Pose2D(-(c * p.x_m + s * p.y_m), s * p.x_m - c * p.y_m, -p.heading_rad)


def test_examples_are_all_covered() -> None:
    assert len(TASKS) >= 7 and "square.task" in TASKS


@pytest.mark.parametrize("name", TASKS)
def test_example_completes_where_planned(name: str, robot: Robot, tmp_path: Path) -> None:
    # A copy, so `record start` (relative to the task file) and teach files stay in tmp_path.
    for f in EXAMPLES.iterdir():
        if f.is_file():
            shutil.copy(f, tmp_path / f.name)
    task = tmp_path / name
    world = load_world(None)
    run = VirtualRun(robot, world, seed=11)
    run.boot()
    start = run.controller.system.pose  # the world's start pose W (set like `omnilab run`)
    plan = preview(load_mission(task, robot), robot, start)
    moving = [i for i in plan.items if i.plans]
    assert moving, f"{name} has no motion"
    p0 = moving[0].start_pose  # P: the odometer when the robot first moves
    expected = _compose(_compose(start, _inverse(p0)), plan.end.pose)
    run.start_mission(task)
    resumed: list[float] = []

    def operator(r: VirtualRun) -> bool:
        m = r.controller.mission
        if m.paused and m.cause is not None and m.cause.value == "pause task":
            r.command("resume")  # a `pause` task waits for the operator: resume at once
            resumed.append(r.t)
        return False

    s = run.run(timeout_s=plan.duration_s + 20.0, until=operator)
    assert s.completed, s.text()
    assert s.estops == 0
    err = math.hypot(s.truth["x"] - expected.x_m, s.truth["y"] - expected.y_m)
    assert err < 0.03, f"truth {s.truth} vs planned end {expected}: {err * 1000:.0f} mm"
    assert abs(wrap_angle(s.truth["heading"] - expected.heading_rad)) < math.radians(2.0)
    assert s.duration_s is not None and s.duration_s >= plan.duration_s - 0.01
