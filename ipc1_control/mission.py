"""The mission runner (paper b, d, e): one task after another, stepped every 10 ms, never blocking.

Each step runs the jog, the current task (what its type's `act` asks) and, while a plan moves,
the obstacle check on the sonars facing the motion. A stop is a braking plan; the rest of the plan
is replanned from the odometer pose when the way is clear or the drive bus is back.
The whole behaviour and its reasons: docs/IPC1.md, "Missions".
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from ipc1_control.bases import (
    Mode,
    PlanningWriter,
    PlanProgress,
    SensorBase,
    SystemBase,
)
from ipc1_control.jog import JogController
from ipc1_control.limiter import TwistLimiter
from link.frames import SensorCtrl
from missions.actions import (
    Hold,
    Motion,
    ReplayTaught,
    SensorControl,
    SetOdometer,
    StartRecording,
    StopRecording,
)
from missions.base import PlanContext, Task, TaskTypes, act
from missions.builtin import plan_through
from missions.planning import MotionLimits, Plan
from missions.preview import advance
from missions.registry import default_registry
from omnilab.errors import OmnilabError
from omnilab.geometry import Pose2D, Twist, se2_exp, wrap_angle
from omnilab.robot import Robot

if TYPE_CHECKING:
    from missions.mission import Mission


class RecordingPort(Protocol):
    """The recorder as record actions use it."""

    def start(self, path: str) -> None: ...

    def stop(self) -> None: ...


class MissionPorts(Protocol):
    """What the mission runner reads and drives of IPC-1 (the executive's Controller is one):
    the bases it reads (kinematics' progress is in the system base), the jog, the drive hold,
    the serial endpoint and the recorder, and the mode, event, pose and sensor sinks. Nothing
    else reaches it."""

    robot: Robot
    system: SystemBase
    sensor: SensorBase
    jog: JogController
    wheel_names: tuple[str, ...]
    teach_points: list[Pose2D]
    endpoint: Any  # the serial endpoint (send_reliable), or None without IPC-2
    drive_lost: bool
    drive_losses: int

    @property
    def recorder(self) -> RecordingPort | None: ...

    @property
    def commanded(self) -> Twist: ...

    @property
    def landing(self) -> bool: ...

    def emit(self, event: str, t_s: float, **fields: Any) -> None: ...

    def set_mode(self, mode: Mode, reason: str = "") -> None: ...

    def set_pose(self, pose: Pose2D) -> None: ...

    def anchor_targets(self) -> None: ...

    def invalidate_sensor(self, index: int) -> None: ...


HOLD_S = 1.0  # the direction must stay clear this long before resuming [s]
MOVING_EPS_M_S = 1e-4  # slower than this is "not moving" for the obstacle check
MOVING_EPS_RAD_S = 1e-4
# A motion task is done when its plan is and every wheel is within this of its target [rad]
# (0.05 rad is 2.5 mm at the rim of a 50 mm wheel); a wheel that does not get there in
# SETTLE_TIMEOUT_S fails the task (the overload check usually e-stops long before).
IN_POSITION_RAD = 0.05
SETTLE_TIMEOUT_S = 3.0


class Phase(enum.Enum):
    IDLE = "idle"
    RUNNING = "running"  # a plan is being interpolated (or a task is being started)
    BRAKING = "braking"  # a braking plan runs; then PAUSED
    PAUSED = "paused"  # at rest, waiting for clear / data / operator
    WAIT_ACK = "wait_ack"  # a sensor-control command is on the line
    DONE = "done"
    FAILED = "failed"
    ABORTED = "aborted"


class PauseCause(enum.Enum):
    OBSTACLE = "obstacle"
    CANNOT_SEE = "cannot see"
    OPERATOR = "operator"
    TASK = "pause task"
    DRIVE_LOST = "drive bus lost"  # the executive's drive hold (executive.DRIVE_LOST)


class BrakePlan(Plan):
    """Decelerate the current body twist to rest within the limits, on the arc it was on.

    Period j (0-based) of n moves with the constant twist v0 (n - 1 - j) / n, so the speed drops by
    v0 / n <= accel * period each period and the last period is at rest.
    """

    kind = "brake"

    def __init__(self, start: Pose2D, twist: Twist, limits: MotionLimits, period_s: float):
        v0 = math.hypot(twist.vx_m_s, twist.vy_m_s)
        w0 = abs(twist.omega_rad_s)
        n = TwistLimiter(limits.accel_m_s2, limits.turn_accel_rad_s2).periods_to_rest(
            twist, period_s
        )
        poses = [start]
        pose = start
        for j in range(n):
            f = (n - 1 - j) / n * period_s
            pose = se2_exp(pose, twist.vx_m_s * f, twist.vy_m_s * f, twist.omega_rad_s * f)
            poses.append(pose)
        super().__init__(start, poses[-1], period_s, n)
        self._poses = poses
        self._v0 = v0
        self._w0 = w0
        self.limits = limits

    @property
    def distance_m(self) -> float:
        return sum(
            math.hypot(b.x_m - a.x_m, b.y_m - a.y_m)
            for a, b in zip(self._poses[:-1], self._poses[1:], strict=True)
        )

    @property
    def peak_speed_m_s(self) -> float:
        return self._v0 * (self.n_periods - 1) / self.n_periods

    @property
    def peak_turn_rate_rad_s(self) -> float:
        return self._w0 * (self.n_periods - 1) / self.n_periods

    def _pose(self, k: int) -> Pose2D:
        return self._poses[k]

    def replan(
        self, current: Pose2D, limits: MotionLimits | None = None, *, k: int | None = None
    ) -> Plan:
        return BrakePlan(current, Twist.zero(), limits or self.limits, self.period_s)


@dataclass
class _Interrupted:
    """The plan a stop interrupted, and how far it had got."""

    plan: Plan
    k: int
    direction_rad: float | None  # body-frame direction of motion when stopped (None: rotating)


class MissionRunner:
    """Runs a Mission on the controller's bases; `step(t)` every mission period."""

    def __init__(self, controller: MissionPorts, planning: PlanningWriter):
        self.c = controller
        self.robot = controller.robot
        self.planning = planning
        self.period_s = self.robot.rates.mission_period_s
        self.hold_s = HOLD_S
        self.phase = Phase.IDLE
        self.cause: PauseCause | None = None
        self.message = ""  # why the mission failed / was aborted, or what it waits for
        self.mission: Mission | None = None
        self.registry: TaskTypes | None = None
        self._steps: list[Task] = []
        self._labels: list[str] = []
        self.task_index = -1
        self._plans: list[Plan] = []
        self._plan: Plan | None = None
        self._plan_id = 0
        self._ctx: PlanContext | None = None
        self._interrupted: _Interrupted | None = None
        self._clear_since: float | None = None
        self._settle_since: float | None = None
        self._in_position_since: float | None = None
        self._cause_before_loss: PauseCause | None = None  # a pause the drive hold covered
        self._losses_seen = controller.drive_losses  # the executive's hold count, last step
        self._held = False  # this step: a drive hold is on, landing, or was since the last step
        self._ack: tuple[bool, str] | None = None
        self.enabled_mask = (1 << len(self.robot.sonar.transducer)) - 1
        self.replans = 0
        self.stops = 0
        # Sonar geometry: beam axes in the body frame and the half-angle they cover.
        sonar = self.robot.sonar
        self._axes = [t.angle_rad for t in sonar.transducer]
        n = len(sonar.transducer)
        self._cover_rad = max(math.radians(sonar.beam_width_deg) / 2, math.pi / n) + 1e-6

    # -- state ----------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """A mission is in progress (moving, braking, paused or waiting for an ACK)."""
        return self.phase in (Phase.RUNNING, Phase.BRAKING, Phase.PAUSED, Phase.WAIT_ACK)

    @property
    def paused(self) -> bool:
        return self.phase in (Phase.BRAKING, Phase.PAUSED)

    def status(self) -> dict[str, Any]:
        task = self._steps[self.task_index] if 0 <= self.task_index < len(self._steps) else None
        return {
            "state": self.phase.value,
            "cause": None if self.cause is None else self.cause.value,
            "message": self.message,
            "source": None if self.mission is None else self.mission.source,
            "task_index": self.task_index,
            "task_count": len(self._steps),
            "task": None if task is None else task.statement,
            "stops": self.stops,
            "replans": self.replans,
            "sonar_enabled_mask": self.enabled_mask,
        }

    # -- control from commands ------------------------------------------------------------------
    def start(self, mission: Mission, t_s: float, registry: TaskTypes | None = None) -> None:
        """Start `mission` from the odometer pose (the caller checked the mode)."""
        self.mission = mission
        self.registry = registry or mission.registry or default_registry()
        steps = list(mission.steps())
        self._steps = [s.task for s in steps]
        self._labels = [s.label for s in steps]
        base_dir = None
        if mission.source and not mission.source.startswith("<"):
            base_dir = Path(mission.source).resolve().parent
        self._ctx = PlanContext.start(self.robot, self.c.system.pose, base_dir)
        self.task_index = -1
        self._plans = []
        self._plan = None
        self._interrupted = None
        self.cause = None
        self.message = ""
        self.stops = 0
        self.replans = 0
        self.phase = Phase.RUNNING
        self.c.set_mode(Mode.MISSION, mission.source)
        self.c.emit("mission_start", t_s, source=mission.source, tasks=len(self._steps))
        self._next_task(t_s)

    def pause(self, t_s: float) -> None:
        """Operator pause: brake to rest, wait for resume."""
        if self.phase is Phase.RUNNING and self._plan is not None:
            self._stop(t_s, PauseCause.OPERATOR)
        elif self.paused:
            self.cause = PauseCause.OPERATOR
            self.c.emit("pause", t_s, cause="operator")

    def resume(self, t_s: float) -> None:
        """Operator resume: leave any pause now (an obstacle still there stops it again)."""
        if self.phase is Phase.PAUSED:
            self._resume(t_s, "operator")
        elif self.phase is Phase.BRAKING:
            self.cause = PauseCause.OBSTACLE  # resume as soon as at rest and clear

    def abort(self, t_s: float, reason: str, *, quiet: bool = False) -> None:
        """Stop the mission: the plan is dropped at once (e-stop) or braked (operator abort)."""
        if not self.running:
            return
        if not quiet and self._plan is not None and self.phase is Phase.RUNNING:
            self._install(self._brake_plan())
        else:
            self._install(None)
        self._plans = []
        self._interrupted = None
        self.phase = Phase.ABORTED
        self.message = reason
        self.c.set_mode(Mode.IDLE, reason)
        self.c.emit("mission_aborted", t_s, reason=reason)

    # -- the step -------------------------------------------------------------------------------
    def step(self, t_s: float) -> None:
        self._held = self._drive_held()
        phase = self.phase
        if phase is Phase.RUNNING:
            self._step_running(t_s)
        elif phase is Phase.BRAKING:
            if self._plan_finished():
                self.phase = Phase.PAUSED
                self._clear_since = None
        elif phase is Phase.PAUSED:
            self._step_paused(t_s)
        elif phase is Phase.WAIT_ACK and self._ack is not None:
            ok, reason = self._ack
            self._ack = None
            if ok:
                self._task_done(t_s)
            else:
                task = self._steps[self.task_index]
                self._fail(t_s, f"{task.where}: sensor control '{task.statement}' failed: {reason}")
        self._progress()

    def _plan_finished(self) -> bool:
        ks = self.c.system.kinematics
        return self._plan is None or (ks.plan_id == self._plan_id and ks.plan_done)

    def _step_running(self, t_s: float) -> None:
        plan = self._plan
        if plan is None:
            return
        if self._held:
            # Nothing is measured, or the wheels are landing from a hold: a moving plan pauses,
            # a settling one waits (its timers too).
            self._settle_since = None
            self._in_position_since = None
            if not self._plan_finished():
                self._stop(t_s, PauseCause.DRIVE_LOST)
            return
        if self._plan_finished():
            if self._plans:
                self._install(self._plans.pop(0))
                return
            err = self.c.system.wheels.following_error_rad
            worst = int(abs(err).argmax()) if len(err) else 0
            if len(err) and abs(err[worst]) > IN_POSITION_RAD:
                self._in_position_since = None
                if self._settle_since is None:
                    self._settle_since = t_s
                if t_s - self._settle_since < SETTLE_TIMEOUT_S:
                    return
                task = self._steps[self.task_index]
                self._fail(
                    t_s,
                    f"{task.where}: '{task.statement}': wheel {self.c.wheel_names[worst]} did not "
                    f"reach its target (following error {err[worst]:.3f} rad after "
                    f"{SETTLE_TIMEOUT_S:g} s)",
                )
                return
            # In position: hold it for the overload time, so an axis that is about to be declared
            # overloaded (stalled against a wall, say) does not count as having finished.
            if self._in_position_since is None:
                self._in_position_since = t_s
            if t_s - self._in_position_since < self.robot.overload.time_s + self.period_s - 1e-9:
                return
            self._settle_since = None
            self._in_position_since = None
            self._task_done(t_s)
            return
        if plan.distance_m > 0 or plan.peak_turn_rate_rad_s > 0:
            blocked = self._blocked(t_s, self.c.commanded)
            if blocked is not None:
                self._stop(t_s, blocked)

    def _drive_held(self) -> bool:
        """A drive hold is on, landing, or began and ended since the last step.

        A hold can be over within one mission period (IPC-1 away for 50 ms, two fresh states),
        and the plan it interrupted must not carry on from where the wheels no longer are.
        """
        losses = self.c.drive_losses
        seen, self._losses_seen = self._losses_seen, losses
        return self.c.drive_lost or self.c.landing or losses != seen

    def _step_paused(self, t_s: float) -> None:
        if self.cause in (PauseCause.OPERATOR, PauseCause.TASK):
            return
        if self._held:
            self._clear_since = None
            if self.cause is not PauseCause.DRIVE_LOST:
                # Paused for the way ahead already: that pause's own wait applies once back.
                self._cause_before_loss = self.cause
                self._change_cause(t_s, PauseCause.DRIVE_LOST)
            return
        if self.cause is PauseCause.DRIVE_LOST and self.robot.mission.after_drive_loss == "wait":
            # The robot description asks for a person after a drive loss: the operator's
            # `resume` carries on (and an obstacle still there stops it again).
            self._cause_before_loss = None
            self._change_cause(t_s, PauseCause.OPERATOR)
            return
        if self.cause is PauseCause.DRIVE_LOST and self._cause_before_loss is not None:
            before, self._cause_before_loss = self._cause_before_loss, None
            self._change_cause(t_s, before)
        it = self._interrupted
        direction = it.direction_rad if it is not None else None
        # Clear means: room to get back to the plan's cruise speed and still stop in time, so a
        # resumed motion does not stop again at once.
        speed = it.plan.peak_speed_m_s if it is not None else 0.0
        reason = self._blocked_in(t_s, direction, speed_m_s=speed)
        if reason is None and self.cause is PauseCause.DRIVE_LOST:
            self._resume(t_s, "drive back")  # clear ahead and measured again: carry on now
            return
        if reason is not None:
            if reason is not self.cause:
                self._change_cause(t_s, reason)
            self._clear_since = None
            return
        if self._clear_since is None:
            self._clear_since = t_s
        if t_s - self._clear_since >= self.hold_s - 1e-9:
            self._resume(t_s, "clear")

    def _change_cause(self, t_s: float, cause: PauseCause) -> None:
        """A pause goes on for another reason (a drive hold, then "cannot see"...): the mode
        says it, and a `pause_cause` event, so a log shows why the robot still waits."""
        was = self.cause
        self.cause = cause
        self.c.set_mode(Mode.PAUSED, cause.value)
        self.c.emit(
            "pause_cause",
            t_s,
            cause=cause.value,
            was=None if was is None else was.value,
            task_index=self.task_index,
        )

    # -- obstacle check -------------------------------------------------------------------------
    def stop_distance_m(self, speed_m_s: float) -> float:
        """Braking distance at `speed_m_s` plus the margin, or the mission's `stopdist`."""
        ctx = self._ctx
        if ctx is not None and ctx.stop_distance_m is not None:
            return ctx.stop_distance_m
        accel = ctx.limits.accel_m_s2 if ctx is not None else self.robot.limits.default_accel_m_s2
        return speed_m_s * speed_m_s / (2.0 * accel) + self.robot.limits.stop_margin_m

    def covering_sensors(self, direction_rad: float) -> list[int]:
        """Enabled transducers whose beam covers the body-frame direction `direction_rad`."""
        return [
            i
            for i, axis in enumerate(self._axes)
            if self.enabled_mask >> i & 1
            and abs(wrap_angle(axis - direction_rad)) <= self._cover_rad
        ]

    def _blocked(self, t_s: float, twist: Twist) -> PauseCause | None:
        speed = math.hypot(twist.vx_m_s, twist.vy_m_s)
        if speed < MOVING_EPS_M_S:
            return None  # rotating in place or standing: the round chassis sweeps nothing new
        return self._blocked_in(t_s, math.atan2(twist.vy_m_s, twist.vx_m_s), speed)

    def _blocked_in(
        self, t_s: float, direction_rad: float | None, speed_m_s: float
    ) -> PauseCause | None:
        """OBSTACLE / CANNOT_SEE in that direction now, or None when clear."""
        if direction_rad is None:
            return None
        sensors = self.covering_sensors(direction_rad)
        if not sensors:
            return None  # the operator switched these sonars off: nothing to look with
        if self.c.endpoint is not None and not self.c.sensor.link.up:
            return PauseCause.CANNOT_SEE
        max_age = self.robot.serial.max_age_s
        limit = self.stop_distance_m(speed_m_s)
        seen = False
        for i in sensors:
            r = self.c.sensor.reading(i)
            if r.age_s(t_s) > max_age:
                continue
            seen = True
            if r.valid and math.isfinite(r.range_m):
                ahead = r.range_m * math.cos(wrap_angle(self._axes[i] - direction_rad))
                if ahead < limit:
                    return PauseCause.OBSTACLE
        return None if seen else PauseCause.CANNOT_SEE

    # -- stop / resume --------------------------------------------------------------------------
    def _brake_plan(self) -> Plan:
        ks = self.c.system.kinematics
        assert self._plan is not None
        start = self._plan.pose_at(ks.k)  # the reference pose kinematics has reached
        ctx = self._ctx
        limits = ctx.limits if ctx is not None else MotionLimits.defaults(self.robot)
        return BrakePlan(start, self.c.commanded, limits, self.robot.rates.kinematics_period_s)

    def _stop(self, t_s: float, cause: PauseCause) -> None:
        plan = self._plan
        assert plan is not None
        k = self.c.system.kinematics.k if self.c.system.kinematics.plan_id == self._plan_id else 0
        tw = self.c.commanded
        moving = math.hypot(tw.vx_m_s, tw.vy_m_s) >= MOVING_EPS_M_S
        if moving:
            direction: float | None = math.atan2(tw.vy_m_s, tw.vx_m_s)
        else:
            mid = plan.twist_at(min(k, plan.n_periods - 1))
            direction = (
                math.atan2(mid.vy_m_s, mid.vx_m_s)
                if math.hypot(mid.vx_m_s, mid.vy_m_s) >= MOVING_EPS_M_S
                else None
            )
        self._interrupted = _Interrupted(plan, k, direction)
        if cause is PauseCause.DRIVE_LOST:
            # No loop to brake with (the executive holds the wheels, duties zero): drop the plan
            # and wait at once, so nothing is interpolated while nothing is measured.
            self._install(None)
            self.phase = Phase.PAUSED
        else:
            self._install(self._brake_plan())
            self.phase = Phase.BRAKING
        self.cause = cause
        self._cause_before_loss = None
        self.stops += 1
        self._clear_since = None
        self.c.set_mode(Mode.PAUSED, cause.value)
        pose = self.c.system.pose
        self.c.emit(
            "pause",
            t_s,
            cause=cause.value,
            task_index=self.task_index,
            pose={"x": pose.x_m, "y": pose.y_m, "heading": pose.heading_rad},
        )

    def _resume(self, t_s: float, why: str) -> None:
        self.c.set_mode(Mode.MISSION, self.mission.source if self.mission else "")
        self.phase = Phase.RUNNING
        self.cause = None
        self.c.emit("resume", t_s, why=why, task_index=self.task_index)
        interrupted = self._interrupted
        self._interrupted = None
        if interrupted is None:
            self._task_done(t_s)  # a `pause` task ends with the resume
            return
        pose = self.c.system.pose
        ctx = self._ctx
        limits = ctx.limits if ctx is not None else None
        try:
            rest = interrupted.plan.replan(pose, limits, k=interrupted.k)
        except ValueError as exc:
            self._fail(t_s, f"cannot replan after the pause: {exc}")
            return
        self.replans += 1
        # The rest starts at the odometer pose: the wheels' targets must too, or whatever the
        # servo still lags (a landing's tail) is carried to the end of the task.
        self.c.anchor_targets()
        self.c.emit(
            "replan",
            t_s,
            task_index=self.task_index,
            from_pose={"x": pose.x_m, "y": pose.y_m, "heading": pose.heading_rad},
            plan=rest.summary(),
        )
        self._install(rest)

    # -- tasks ----------------------------------------------------------------------------------
    def _install(self, plan: Plan | None) -> None:
        self._settle_since = None
        self._in_position_since = None
        self._plan = plan
        self._plan_id = self.planning.set_plan(plan)

    def _progress(self) -> None:
        ks = self.c.system.kinematics
        plan = self._plan
        label = ""
        if 0 <= self.task_index < len(self._steps):
            label = self._steps[self.task_index].statement
            if self._labels[self.task_index]:
                label = f"{label} [{self._labels[self.task_index]}]"
        done = ks.k if plan is not None and ks.plan_id == self._plan_id else 0
        total = plan.n_periods if plan is not None else 0
        self.planning.set_progress(PlanProgress(done, total, self.task_index, label))

    def _task_done(self, t_s: float) -> None:
        if 0 <= self.task_index < len(self._steps):
            task = self._steps[self.task_index]
            self.c.emit("task_done", t_s, task_index=self.task_index, task=task.statement)
        self._next_task(t_s)

    def _fail(self, t_s: float, message: str) -> None:
        self._install(None)
        self._plans = []
        self._interrupted = None
        self.phase = Phase.FAILED
        self.message = message
        self.c.set_mode(Mode.IDLE, "mission failed")
        self.c.emit("task_failed", t_s, task_index=self.task_index, message=message)

    def _next_task(self, t_s: float) -> None:
        """Start tasks until one takes time (a plan, an ACK, a hold) or the mission ends.

        Each task is run by what its type's `act` asks for (missions.actions), never by its
        class, so a plugin's task of any kind runs as a built-in does."""

        assert self.registry is not None and self._ctx is not None
        while True:
            self.task_index += 1
            self._install(None)
            if self.task_index >= len(self._steps):
                self.phase = Phase.DONE
                self.message = "completed"
                self.c.set_mode(Mode.IDLE, "mission done")
                self.c.emit("mission_done", t_s, tasks=len(self._steps))
                return
            task = self._steps[self.task_index]
            task_type = self.registry.get(task.type_name)
            # Plan from where the robot believes it is (the paper replans from the current point).
            ctx = self._ctx.replace(pose=self.c.system.pose)
            try:
                action = act(task_type, task, ctx)
                if isinstance(action, Hold):
                    self._ctx = task_type.apply(task, ctx)
                    self.phase = Phase.PAUSED
                    self.cause = PauseCause.TASK
                    self._interrupted = None
                    self.c.set_mode(Mode.PAUSED, action.reason)
                    self.c.emit("pause", t_s, cause=action.reason, task_index=self.task_index)
                    return
                if isinstance(action, SensorControl):
                    self._ctx = task_type.apply(task, ctx)
                    if self._send_sensor_ctrl(action, t_s):
                        return
                    self.c.emit("task_done", t_s, task_index=self.task_index, task=task.statement)
                    continue
                if isinstance(action, StartRecording | StopRecording):
                    self._ctx = task_type.apply(task, ctx)
                    self._record(task, action)
                    self.c.emit("task_done", t_s, task_index=self.task_index, task=task.statement)
                    continue
                plans: Sequence[Plan]
                if isinstance(action, ReplayTaught):
                    plans, after = (
                        plan_through(self.c.teach_points, ctx),
                        task_type.apply(task, ctx),
                    )
                elif isinstance(action, Motion):
                    plans, after = action.plans, task_type.apply(task, ctx)
                else:  # None or a pose set: the type's plans (maybe none) and its context
                    plans, after = advance(task, ctx, self.registry)
                self._ctx = after
                if isinstance(action, SetOdometer):
                    self.c.set_pose(action.pose)
            except (OmnilabError, ValueError, OSError) as exc:
                message = exc.format_message() if isinstance(exc, OmnilabError) else str(exc)
                self._fail(t_s, message)
                return
            if plans:
                self._plans = list(plans)
                self._install(self._plans.pop(0))
                self.phase = Phase.RUNNING
                self.c.emit("task_start", t_s, task_index=self.task_index, task=task.statement)
                return
            self.c.emit("task_done", t_s, task_index=self.task_index, task=task.statement)

    def _record(self, task: Task, action: StartRecording | StopRecording) -> None:
        rec = self.c.recorder
        if rec is None:
            raise task.error("no recorder in this run: record tasks need one")
        if isinstance(action, StartRecording):
            rec.start(str(action.path))
        else:
            rec.stop()

    def _send_sensor_ctrl(self, action: SensorControl, t_s: float) -> bool:
        """Send the action's SENSOR_CTRL; True if the mission must wait for the ACK."""
        mask = self.enabled_mask
        for i in action.on:
            mask |= 1 << i
        for i in action.off:
            mask &= ~(1 << i)
        period_ms = 0 if action.period_s is None else round(action.period_s * 1000)
        f = self.robot.sonar.filter
        self.enabled_mask = mask
        for i in range(len(self._axes)):
            if not mask >> i & 1:
                self.c.invalidate_sensor(i)
        ep = self.c.endpoint
        if ep is None:
            return False  # in-process run without IPC-2: the mask applies to the check only
        cmd = SensorCtrl(
            enable_mask=mask,
            period_ms=period_ms,
            gate_mm=round(f.gate_m * 1000),
            max_misses=f.max_misses,
            median_window=f.median_window,
        )
        self._ack = None
        self.phase = Phase.WAIT_ACK

        def done(ok: bool, reason: str) -> None:
            self._ack = (ok, reason)

        ep.send_reliable(cmd, on_done=done)
        return True


class JogStep:
    """The jog ramp (paper module c) as its own task, each mission period just before the
    mission's: the JogController's deadman and ramp, its twist into the planning base, the jog
    mode. Halted, at once, while a mission runs or the e-stop is latched. It shares the
    planning base's writer with the mission runner: they are the two halves of the mission
    step, run in turn on one thread."""

    def __init__(
        self, ports: MissionPorts, planning: PlanningWriter, mission_running: Callable[[], bool]
    ):
        self.c = ports
        self.planning = planning
        self.mission_running = mission_running
        self.period_s = ports.robot.rates.mission_period_s
        self.active = False  # the jog's twist is in the planning base

    def step(self, t_s: float) -> None:
        jog = self.c.jog
        if self.mission_running() or self.c.system.mode is Mode.ESTOP:
            if self.active:
                jog.halt()
                self.planning.set_jog(None)
                self.active = False
            return
        twist = jog.step(self.period_s)
        if self.c.drive_lost or self.c.landing:
            # The wheels are held, or landing to rest from a hold: the servo discards what
            # kinematics delivers meanwhile, so a ramp that ran on would meet wheels at rest at
            # full jog speed when the landing ends, a step the loop answers at full duty with
            # the tyres slipping (and current the body's motion does not explain: the overload
            # check's e-stop). The ramp waits at rest; the key and its deadman run on.
            jog.rest()
            twist = jog.twist
        active = not jog.at_rest or jog.asked
        if active:
            self.planning.set_jog(twist)
            self.c.set_mode(Mode.JOG, jog.label)
        elif self.active:
            self.planning.set_jog(None)
            self.c.set_mode(Mode.IDLE, "jog at rest")
        self.active = active
