"""The built-in task types of the language, registered exactly the way a user's plugin is.

Units: the language is SI with angles in degrees (counter-clockwise positive), because that is
what a person types; every task stores radians and SI, so nothing downstream converts again.
Values beyond the robot's limits are errors, never clamps: a mission that silently ran slower
than written would make an experiment wrong without anyone noticing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from missions import planning
from missions.actions import (
    Action,
    Hold,
    Motion,
    ReplayTaught,
    SensorControl,
    SetOdometer,
    StartRecording,
    StopRecording,
)
from missions.base import (
    CONTROL,
    MOTION,
    RECORD,
    SENSOR,
    SETTING,
    Args,
    PlanContext,
    Task,
    TaskType,
    TaskTypeBase,
    fmt,
)
from omnilab.geometry import Pose2D, wrap_angle
from omnilab.robot import Robot

if TYPE_CHECKING:
    from missions.planning import Plan

# Below this an arc's radius is zero [m]: a 1 um circle is a typo, not an intention.
MIN_ARC_RADIUS_M = 1e-6


# --- settings -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SetSpeed(Task):
    speed_m_s: float  # cruise speed of later line and arc motions [m/s]


@dataclass(frozen=True)
class SetAccel(Task):
    accel_m_s2: float  # [m/s^2]


@dataclass(frozen=True)
class SetTurnRate(Task):
    turn_rate_rad_s: float  # [rad/s]


@dataclass(frozen=True)
class SetTurnAccel(Task):
    turn_accel_rad_s2: float  # [rad/s^2]


@dataclass(frozen=True)
class SetStopDistance(Task):
    stop_distance_m: float  # obstacle closer than this in the direction of motion: stop [m]


@dataclass(frozen=True)
class SetPose(Task):
    pose: Pose2D  # the odometer is set to this pose


def _check_limit(
    args: Args, i: int, word: str, value: float, unit: str, limit: float, key: str
) -> None:
    """A setting must be positive and within the robot's maximum (in the units it was written)."""
    if value <= 0.0:
        raise args.error(i, f"{word} {fmt(value)} {unit} must be greater than zero")
    if value > limit * (1.0 + 1e-12):
        raise args.error(
            i, f"{word} {fmt(value)} {unit} exceeds the robot's limit {fmt(limit)} {unit} ({key})"
        )


def _with_limits(ctx: PlanContext, **changes: float) -> PlanContext:
    return ctx.replace(limits=dataclasses.replace(ctx.limits, **changes))


class _LimitSetting(TaskTypeBase):
    """`WORD VALUE`: one motion limit for the following tasks, checked against the robot's maximum.

    A subclass only says which: its word, unit, robot limit, task class and MotionLimits field.
    """

    category = SETTING
    unit: str  # as written in the task file
    robot_limit: str  # attribute of robot.limits holding the maximum, in `unit`
    task_class: Callable[..., Task]  # built with the value in SI (radians for angles)
    limits_field: str  # the MotionLimits field it changes, also the task's field of that name
    in_degrees = False  # the file's value is in degrees; SI is radians

    def build(self, args: Args) -> Task:
        value = args.number(0)
        limit = getattr(args.robot.limits, self.robot_limit)
        _check_limit(args, 0, self.name, value, self.unit, limit, f"limits.{self.robot_limit}")
        si_value = math.radians(value) if self.in_degrees else value
        return self.task_class(**{self.limits_field: si_value})

    def apply(self, task: Task, ctx: PlanContext) -> PlanContext:
        return _with_limits(ctx, **{self.limits_field: getattr(task, self.limits_field)})


class SpeedType(_LimitSetting):
    name = "speed"
    grammar = 'speed: "speed" NUMBER'
    usage = "speed V  (m/s)"
    unit, robot_limit, task_class, limits_field = "m/s", "max_speed_m_s", SetSpeed, "speed_m_s"


class AccelType(_LimitSetting):
    name = "accel"
    grammar = 'accel: "accel" NUMBER'
    usage = "accel A  (m/s^2)"
    unit, robot_limit, task_class, limits_field = "m/s^2", "max_accel_m_s2", SetAccel, "accel_m_s2"


class TurnRateType(_LimitSetting):
    name = "turnrate"
    grammar = 'turnrate: "turnrate" NUMBER'
    usage = "turnrate W  (deg/s)"
    unit, robot_limit, limits_field = "deg/s", "max_turn_rate_deg_s", "turn_rate_rad_s"
    task_class, in_degrees = SetTurnRate, True


class TurnAccelType(_LimitSetting):
    name = "turnaccel"
    grammar = 'turnaccel: "turnaccel" NUMBER'
    usage = "turnaccel B  (deg/s^2)"
    unit, robot_limit, limits_field = "deg/s^2", "max_turn_accel_deg_s2", "turn_accel_rad_s2"
    task_class, in_degrees = SetTurnAccel, True


class StopDistanceType(TaskTypeBase):
    name = "stopdist"
    grammar = 'stopdist: "stopdist" NUMBER'
    category = SETTING
    usage = "stopdist D  (m)"

    def build(self, args: Args) -> Task:
        d = args.number(0)
        if d < 0.0:
            raise args.error(0, f"stopdist {fmt(d)} m is negative; expected a distance >= 0 m")
        reach = args.robot.sonar.max_range_m
        if d > reach:
            raise args.error(
                0,
                f"stopdist {fmt(d)} m is beyond the sonar's range {fmt(reach)} m "
                "(sonar.max_range_m): no obstacle could ever be seen that far",
            )
        return SetStopDistance(d)

    def apply(self, task: SetStopDistance, ctx: PlanContext) -> PlanContext:
        return ctx.replace(stop_distance_m=task.stop_distance_m)


class PoseType(TaskTypeBase):
    name = "pose"
    grammar = 'pose: "pose" NUMBER NUMBER NUMBER'
    category = SETTING
    usage = "pose X Y HEADING  (m m deg)"

    def build(self, args: Args) -> Task:
        x, y, h = args.numbers()
        return SetPose(Pose2D(x, y, wrap_angle(math.radians(h))))

    def apply(self, task: SetPose, ctx: PlanContext) -> PlanContext:
        return ctx.replace(pose=task.pose)

    def act(self, task: SetPose, ctx: PlanContext) -> SetOdometer:
        return SetOdometer(task.pose)


# --- motion -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LineTo(Task):
    x_m: float  # target, world frame
    y_m: float


@dataclass(frozen=True)
class LineBy(Task):
    dx_m: float  # displacement, world frame
    dy_m: float


@dataclass(frozen=True)
class Move(Task):
    forward_m: float  # displacement, body frame at the start of the move
    left_m: float


@dataclass(frozen=True)
class Rotate(Task):
    delta_rad: float  # counter-clockwise positive; may exceed a full turn


@dataclass(frozen=True)
class RotateTo(Task):
    heading_rad: float  # absolute, in (-pi, pi]; turned the short way


@dataclass(frozen=True)
class GoTo(Task):
    x_m: float
    y_m: float
    heading_rad: float  # reached while translating, the short way


@dataclass(frozen=True)
class Arc(Task):
    center_dx_m: float  # centre relative to the start position, world frame
    center_dy_m: float
    sweep_rad: float  # signed swept central angle, counter-clockwise positive
    rotate: bool = False  # True: the paper's arc with self-rotation (heading turns with sweep)

    @property
    def radius_m(self) -> float:
        return math.hypot(self.center_dx_m, self.center_dy_m)


@dataclass(frozen=True)
class TeachReplay(Task):
    path: str | None = None  # teach file as written; None: the points taught in this session


class LineToType(TaskTypeBase):
    name = "line_to"
    grammar = 'line_to: "line" "to" NUMBER NUMBER'
    category = MOTION
    usage = "line to X Y  (m, world frame)"

    def build(self, args: Args) -> Task:
        x, y = args.numbers()
        return LineTo(x, y)

    def plan(self, task: LineTo, ctx: PlanContext) -> Plan:
        return planning.plan_line(ctx.pose, (task.x_m, task.y_m), ctx.limits, ctx.period_s)


class LineByType(TaskTypeBase):
    name = "line_by"
    grammar = 'line_by: "line" "by" NUMBER NUMBER'
    category = MOTION
    usage = "line by DX DY  (m, world frame)"

    def build(self, args: Args) -> Task:
        dx, dy = args.numbers()
        return LineBy(dx, dy)

    def plan(self, task: LineBy, ctx: PlanContext) -> Plan:
        goal = (ctx.pose.x_m + task.dx_m, ctx.pose.y_m + task.dy_m)
        return planning.plan_line(ctx.pose, goal, ctx.limits, ctx.period_s)


class MoveType(TaskTypeBase):
    name = "move"
    grammar = 'move: "move" NUMBER NUMBER'
    category = MOTION
    usage = "move FORWARD LEFT  (m, body frame)"

    def build(self, args: Args) -> Task:
        f, left = args.numbers()
        return Move(f, left)

    def plan(self, task: Move, ctx: PlanContext) -> Plan:
        c, s = math.cos(ctx.pose.heading_rad), math.sin(ctx.pose.heading_rad)
        goal = (
            ctx.pose.x_m + c * task.forward_m - s * task.left_m,
            ctx.pose.y_m + s * task.forward_m + c * task.left_m,
        )
        return planning.plan_line(ctx.pose, goal, ctx.limits, ctx.period_s)


class RotateType(TaskTypeBase):
    name = "rotate"
    grammar = 'rotate: "rotate" NUMBER'
    category = MOTION
    usage = "rotate DEG  (counter-clockwise positive)"

    def build(self, args: Args) -> Task:
        return Rotate(math.radians(args.number(0)))

    def plan(self, task: Rotate, ctx: PlanContext) -> Plan:
        return planning.plan_rotate(ctx.pose, task.delta_rad, ctx.limits, ctx.period_s)


class RotateToType(TaskTypeBase):
    name = "rotate_to"
    grammar = 'rotate_to: "rotate" "to" NUMBER'
    category = MOTION
    usage = "rotate to HEADING  (deg)"

    def build(self, args: Args) -> Task:
        return RotateTo(wrap_angle(math.radians(args.number(0))))

    def plan(self, task: RotateTo, ctx: PlanContext) -> Plan:
        delta = wrap_angle(task.heading_rad - ctx.pose.heading_rad)
        return planning.plan_rotate(ctx.pose, delta, ctx.limits, ctx.period_s)


class GoToType(TaskTypeBase):
    name = "goto"
    grammar = 'goto: "goto" NUMBER NUMBER NUMBER'
    category = MOTION
    usage = "goto X Y HEADING  (m m deg; straight line while turning)"

    def build(self, args: Args) -> Task:
        x, y, h = args.numbers()
        return GoTo(x, y, wrap_angle(math.radians(h)))

    def plan(self, task: GoTo, ctx: PlanContext) -> Plan:
        return planning.plan_line(
            ctx.pose, (task.x_m, task.y_m), ctx.limits, ctx.period_s, heading_rad=task.heading_rad
        )


class ArcType(TaskTypeBase):
    name = "arc"
    grammar = 'arc: "arc" "center" NUMBER NUMBER "angle" NUMBER arc_rotate?\narc_rotate: "rotate"'
    category = MOTION
    usage = "arc center DX DY angle DEG [rotate]  (m m deg; centre relative to the start)"

    def build(self, args: Args) -> Task:
        dx, dy, sweep_deg = args.numbers()
        if math.hypot(dx, dy) < MIN_ARC_RADIUS_M:
            raise args.error(
                0,
                f"arc radius is zero: the centre offset ({fmt(dx)}, {fmt(dy)}) m is the start "
                "position itself",
            )
        if sweep_deg == 0.0:
            raise args.error(2, "arc angle 0 deg sweeps nothing; expected a non-zero angle")
        return Arc(dx, dy, math.radians(sweep_deg), rotate=args.has("arc_rotate"))

    def plan(self, task: Arc, ctx: PlanContext) -> Plan:
        return planning.plan_arc(
            ctx.pose,
            (task.center_dx_m, task.center_dy_m),
            task.sweep_rad,
            ctx.limits,
            ctx.period_s,
            rotate=task.rotate,
        )


class TeachReplayType(TaskTypeBase):
    """Replay taught poses in order, each one reached goto-style (straight line while turning)."""

    name = "teach_replay"
    grammar = 'teach_replay: "teach" "replay" [PATH]'
    category = MOTION
    usage = "teach replay [FILE]  (the session's taught points, or a teach file)"
    skip_note = "skipped in preview (needs taught points)"

    def build(self, args: Args) -> Task:
        path = args.text(0) if args.values else None
        if path is not None and not path:
            raise args.error(0, "expected a teach file name, got an empty string")
        return TeachReplay(path)

    def plan(self, task: TeachReplay, ctx: PlanContext) -> Sequence[Plan] | None:
        """Plans through the taught points; None when they are not known yet (taught later)."""
        from missions.teach import load_teach_points

        if task.path is None:
            return None
        file = ctx.resolve(task.path)
        if not file.exists():
            return None
        return plan_through(load_teach_points(file), ctx)

    def act(self, task: TeachReplay, ctx: PlanContext) -> ReplayTaught | Motion:
        """The session's points (IPC-1 has them), or the file's, which must be there by now."""
        if task.path is None:
            return ReplayTaught()
        plans = self.plan(task, ctx)
        if not plans:
            raise task.error(f"teach file '{task.path}' not found or empty")
        return Motion(plans)


def plan_through(points: Sequence[Pose2D], ctx: PlanContext) -> list[Plan]:
    """One goto-style line per taught pose, skipping poses the robot is already at."""
    plans: list[Plan] = []
    here = ctx.pose
    for p in points:
        if (
            math.hypot(p.x_m - here.x_m, p.y_m - here.y_m) < 1e-9
            and abs(wrap_angle(p.heading_rad - here.heading_rad)) < 1e-9
        ):
            continue
        plan = planning.plan_line(
            here, (p.x_m, p.y_m), ctx.limits, ctx.period_s, heading_rad=p.heading_rad
        )
        plans.append(plan)
        here = plan.end
    return plans


# --- control ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Wait(Task):
    seconds: float  # stand still this long [s]


@dataclass(frozen=True)
class Pause(Task):
    """Stand still until the operator resumes."""


class WaitType(TaskTypeBase):
    name = "wait"
    grammar = 'wait: "wait" NUMBER'
    category = CONTROL
    usage = "wait SECONDS"

    def build(self, args: Args) -> Task:
        s = args.number(0)
        if s < 0.0:
            raise args.error(0, f"wait {fmt(s)} s is negative; expected seconds >= 0")
        return Wait(s)

    def plan(self, task: Wait, ctx: PlanContext) -> Plan:
        return planning.plan_wait(ctx.pose, task.seconds, ctx.period_s)


class PauseType(TaskTypeBase):
    name = "pause"
    grammar = 'pause: "pause"'
    category = CONTROL
    usage = "pause  (until the operator resumes)"

    def build(self, args: Args) -> Task:
        return Pause()

    def act(self, task: Pause, ctx: PlanContext) -> Hold:
        return Hold("pause task")


# --- sensor control -----------------------------------------------------------------------------


@dataclass(frozen=True)
class SonarSwitch(Task):
    on: bool  # True: enable these sensors; False: disable them
    sensors: tuple[int, ...]  # indices into robot.sonar.transducer


@dataclass(frozen=True)
class SonarPeriod(Task):
    period_s: float  # scan period sent to IPC-2 [s]


class SonarType(TaskTypeBase):
    name = "sonar"
    grammar = "\n".join(
        [
            'sonar: "sonar" (sonar_on | sonar_off | sonar_period)',
            'sonar_on: "on" (sonar_all | INT+)',
            'sonar_off: "off" (sonar_all | INT+)',
            'sonar_all: "all"',
            'sonar_period: "period" NUMBER',
        ]
    )
    category = SENSOR
    usage = "sonar on all | sonar on I J ... | sonar off all | sonar off I ... | sonar period MS"

    def build(self, args: Args) -> Task:
        n = len(args.robot.sonar.transducer)
        if args.has("sonar_period"):
            ms = args.number(0)
            return SonarPeriod(_check_sonar_period(args, ms, args.robot) / 1000.0)
        on = args.has("sonar_on")
        if args.has("sonar_all"):
            return SonarSwitch(on, tuple(range(n)))
        seen: list[int] = []
        for i, index in enumerate(args.integers()):
            if not 0 <= index < n:
                raise args.error(
                    i, f"sonar {index} does not exist: the robot has {n} sonars, 0 to {n - 1}"
                )
            if index in seen:
                raise args.error(i, f"sonar {index} is listed twice")
            seen.append(index)
        return SonarSwitch(on, tuple(seen))

    def act(self, task: SonarSwitch | SonarPeriod, ctx: PlanContext) -> SensorControl:
        if isinstance(task, SonarPeriod):
            return SensorControl(period_s=task.period_s)
        return SensorControl(on=task.sensors) if task.on else SensorControl(off=task.sensors)


def _check_sonar_period(args: Args, ms: float, robot: Robot) -> float:
    """A scan period shorter than one echo's round trip at full range cannot be honoured."""
    window_ms = robot.sonar.listen_window_s * 1000.0
    if ms <= 0.0:
        raise args.error(0, f"sonar period {fmt(ms)} ms must be greater than zero")
    if ms < window_ms:
        raise args.error(
            0,
            f"sonar period {fmt(ms)} ms is shorter than one echo's round trip at full range, "
            f"{window_ms:.1f} ms (2 sonar.max_range_m / sonar.speed_of_sound_m_s)",
        )
    if ms > 10_000.0:
        raise args.error(0, f"sonar period {fmt(ms)} ms exceeds the maximum 10000 ms")
    return ms


# --- record -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordStart(Task):
    path: str  # recording file as written (relative to the mission file)


@dataclass(frozen=True)
class RecordStop(Task):
    pass


class RecordType(TaskTypeBase):
    name = "record"
    grammar = "\n".join(
        [
            'record: "record" (record_start | record_stop)',
            'record_start: "start" PATH',
            'record_stop: "stop"',
        ]
    )
    category = RECORD
    usage = "record start FILE | record stop"

    def build(self, args: Args) -> Task:
        if args.has("record_stop"):
            return RecordStop()
        path = args.text(0)
        if not path:
            raise args.error(0, "expected a recording file name, got an empty string")
        return RecordStart(path)

    def act(self, task: RecordStart | RecordStop, ctx: PlanContext) -> Action:
        if isinstance(task, RecordStart):
            return StartRecording(ctx.resolve(task.path))
        return StopRecording()


BUILTIN_TYPES: tuple[type[TaskTypeBase], ...] = (
    SpeedType,
    AccelType,
    TurnRateType,
    TurnAccelType,
    StopDistanceType,
    PoseType,
    LineToType,
    LineByType,
    MoveType,
    RotateType,
    RotateToType,
    GoToType,
    ArcType,
    TeachReplayType,
    WaitType,
    PauseType,
    SonarType,
    RecordType,
)


def builtin_types() -> list[TaskType]:
    """Fresh instances of every built-in task type."""
    return [cls() for cls in BUILTIN_TYPES]
