"""A user's plugin package with one task type of each kind, laid out as an installed distribution
(tests/test_tasks_kinds.py runs it on the virtual clock, tests/integration/test_plugin_kinds.py
in the three real processes).

Every type asks for what it wants done through `act` (missions.actions) or `plan`/`apply`, and
none is a built-in class, so the mission runner can only run them by what they ask for.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

KINDS = """
import dataclasses
from dataclasses import dataclass

from missions import CONTROL, MOTION, RECORD, SENSOR, SETTING, Task, TaskTypeBase
from missions.actions import Hold, SensorControl, SetOdometer, StartRecording
from missions.planning import plan_line
from omnilab.geometry import Pose2D


@dataclass(frozen=True)
class Hop(Task):
    dx_m: float


class HopType(TaskTypeBase):  # motion: plans
    name = "hop"
    grammar = 'hop: "hop" NUMBER'
    category = MOTION
    usage = "hop DX"

    def build(self, args):
        return Hop(args.number(0))

    def plan(self, task, ctx):
        goal = (ctx.pose.x_m + task.dx_m, ctx.pose.y_m)
        return plan_line(ctx.pose, goal, ctx.limits, ctx.period_s)


@dataclass(frozen=True)
class Crawl(Task):
    pass


class CrawlType(TaskTypeBase):  # setting: the planning context
    name = "crawl"
    grammar = 'crawl: "crawl"'
    category = SETTING
    usage = "crawl  (0.1 m/s from here on)"

    def build(self, args):
        return Crawl()

    def apply(self, task, ctx):
        return ctx.replace(limits=dataclasses.replace(ctx.limits, speed_m_s=0.1))


@dataclass(frozen=True)
class Front(Task):
    on: bool


class FrontType(TaskTypeBase):  # sensor: a sensor control for IPC-2
    name = "front"
    grammar = 'front: "front" (FRONT_ON | FRONT_OFF)\\nFRONT_ON: "on"\\nFRONT_OFF: "off"'
    category = SENSOR
    usage = "front on | front off  (sonar 0)"
    terminals = {"FRONT_ON": "'on'", "FRONT_OFF": "'off'"}

    def build(self, args):
        return Front(args.text(0) == "on")

    def act(self, task, ctx):
        return SensorControl(on=(0,)) if task.on else SensorControl(off=(0,))


@dataclass(frozen=True)
class Keep(Task):
    path: str


class KeepType(TaskTypeBase):  # record: starts a recording
    name = "keep"
    grammar = 'keep: "keep" PATH'
    category = RECORD
    usage = "keep FILE"

    def build(self, args):
        return Keep(args.text(0))

    def act(self, task, ctx):
        return StartRecording(ctx.resolve(task.path))


@dataclass(frozen=True)
class Halt(Task):
    pass


class HaltType(TaskTypeBase):  # control: a hold until the operator resumes
    name = "halt"
    grammar = 'halt: "halt"'
    category = CONTROL
    usage = "halt"

    def build(self, args):
        return Halt()

    def act(self, task, ctx):
        return Hold("halt by plugin")


@dataclass(frozen=True)
class Here(Task):
    pose: Pose2D


class HereType(TaskTypeBase):  # a pose set: the odometer
    name = "here"
    grammar = 'here: "here" NUMBER NUMBER'
    category = SETTING
    usage = "here X Y"

    def build(self, args):
        x, y = args.numbers()
        return Here(Pose2D(x, y, 0.0))

    def apply(self, task, ctx):
        return ctx.replace(pose=task.pose)

    def act(self, task, ctx):
        return SetOdometer(task.pose)
"""

ENTRY_POINTS = "[omnilab.tasks]\n" + "".join(
    f"{name} = omnilab_kinds:{name.capitalize()}Type\n"
    for name in ("hop", "crawl", "front", "keep", "halt", "here")
)

# The mission: every kind once. `here` puts the odometer at (1, 0.5) while the robot stands at
# the world's start (0, 0); `crawl` caps the speed at 0.1 m/s for the 0.2 m hop; `front off`
# switches sonar 0 off on IPC-2; `keep` records into kinds.mcap; `halt` waits for a resume; the
# last hop (0.1 m) runs after it and `record stop` (built-in) closes the file.
MISSION = "here 1 0.5\ncrawl\nhop 0.2\nfront off\nkeep kinds.mcap\nhalt\nhop 0.1\nrecord stop\n"
ODOMETER_END_M = (1.3, 0.5)  # here (1, 0.5), then 0.2 + 0.1 m along +x
TRUTH_END_M = (0.3, 0.0)  # the robot itself starts at (0, 0) and drives the same 0.3 m
# The 0.2 m hop at crawl speed 0.1 m/s and the default 0.5 m/s^2: v^2/a = 0.02 m < 0.2 m, a
# trapezoid of d/v + v/a = 2.0 + 0.2 = 2.2 s (at the default 0.3 m/s it would be 1.27 s).
CRAWL_HOP_S = 0.2 / 0.1 + 0.1 / 0.5


def install(root: Path) -> None:
    """The package and its dist-info (METADATA, entry_points.txt) in `root`, as pip lays it out,
    so importlib.metadata finds the entry points from a `root` on sys.path or PYTHONPATH."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "omnilab_kinds.py").write_text(textwrap.dedent(KINDS))
    info = root / "omnilab_kinds-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: omnilab-kinds\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
