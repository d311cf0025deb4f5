"""The IPC-1 executive: the paper's periodic processes as plain task functions (section 4).

`Controller` holds the three shared bases and one function per task; the scheduler calls them in
priority order on the 1 ms tick. No Zenoh here (a `DriveBus` and two callbacks), so a virtual-clock
run drives this same class in-process. The overload check runs in servo, not in the 200 ms report,
so an overload cannot run 0.4 s; a quiet drive bus is a hold, not an e-stop.
Tasks, priorities and why: docs/IPC1.md ("Tasks and priorities") and docs/ARCHITECTURE.md
("Time"); the hold: docs/BUSES.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from functools import partial
from typing import Any, Protocol

from ipc1_control.bases import (
    KinematicsStatus,
    LinkState,
    Mode,
    PeriodDisplacement,
    PlanningBase,
    SensorBase,
    SonarReading,
    SystemBase,
)
from ipc1_control.commands import Command, CommandQueue, apply_command
from ipc1_control.flight import FLIGHT_S, FlightRecord, FlightRecorder
from ipc1_control.jog import JogController
from ipc1_control.mission import JogStep, MissionRunner
from ipc1_control.overload import OverloadMonitor
from ipc1_control.servo_loop import ServoLoop
from link.bus import DriveState
from link.endpoint import SerialEndpoint
from link.frames import SonarScan
from link.line import Wire
from link.report import (
    Ipc1Report,
    JogReport,
    LinkReport,
    MissionStatus,
    OdometerReport,
    OverloadReport,
    ReportPose,
    ReportTwist,
    SonarReport,
    TaskProgress,
    WheelsReport,
)
from missions.planning import Interpolator, Plan
from omnilab.geometry import Pose2D, Twist
from omnilab.robot import Robot
from omnilab.runtime import Clock, Scheduler, Tick

# Task priorities (lower runs first within a tick).
PRIO_KINEMATICS = 0
PRIO_SERVO = 1
PRIO_SENSOR = 2
PRIO_COMMANDS = 3
PRIO_MISSION = 4
PRIO_REPORT = 5

EVENT_HISTORY = 256  # events kept for `status` and tests
DRIVE_LOST = "drive bus lost"  # mode reason (and mission pause cause) while the drive bus is quiet


class DriveBus(Protocol):
    """The drive bus as IPC-1 sees it: duties out, the world's latest state in."""

    def send_duties(self, duties: Sequence[float], t_s: float) -> None:
        """Send one PWM duty per wheel (already saturated)."""
        ...

    def latest_state(self) -> DriveState | None:
        """The newest drive state received (None before the first)."""
        ...


class Recorder(Protocol):
    """The recording hook (omnilab.recording.Recorder): the executive only hands it records."""

    def start(self, path: str) -> None: ...

    def stop(self) -> None: ...

    @property
    def active(self) -> bool: ...

    def write(self, channel: str, t_s: float, record: dict[str, Any] | FlightRecord) -> None: ...


def catchup_ticks(robot: Robot) -> int:
    """How many late ticks IPC-1's scheduler runs back to back before it gives them up: as many
    as make the drive timeout (`Controller.drive_timeout_ticks`, the same count).

    After a stall shorter than the timeout every missed tick runs and the plan is where the
    clock (and the world, which drove on with the last duties) is, so the targets meet the
    wheels; after a longer one the servo holds and lands anyway (a state more than
    drive_timeout_s of world time after the last), and ticks given up lose nothing. With the
    scheduler's default of 20, a 20-40 ms stall left the plan that far behind the wheels, and
    the loop braked them back past the tyres' grip.
    """
    a = robot.amplifier
    return max(1, math.ceil(a.drive_timeout_s / robot.rates.servo_period_s - 1e-9))


def make_scheduler(
    robot: Robot,
    clock: Clock,
    *,
    on_error: Callable[[str, BaseException], None] | None = None,
    timer: Callable[[], float] = time.perf_counter,
    phased: bool = False,
) -> Scheduler:
    """IPC-1's scheduler, the one build for the process (host.py), the virtual run and the
    test rig: its tick and its catch-up are IPC-1's, not the caller's. `phased`: its ticks at
    `rates.ipc1_phase_s` of the machine's clock (the process, beside the world's)."""
    return Scheduler(
        clock,
        robot.rates.servo_period_s,
        max_catchup_ticks=catchup_ticks(robot),
        on_error=on_error,
        timer=timer,
        phase_s=robot.rates.ipc1_phase_s if phased else None,
    )


def _noop_publish(_: dict[str, Any]) -> None:
    return None


class Controller:
    """IPC-1's bases and task functions; wire `install(scheduler)` or call the tasks yourself."""

    def __init__(
        self,
        robot: Robot,
        drive: DriveBus,
        *,
        endpoint: Any | None = None,
        publish_status: Callable[[dict[str, Any]], None] = _noop_publish,
        publish_event: Callable[[dict[str, Any]], None] = _noop_publish,
        recorder: Recorder | None = None,
    ):
        self.robot = robot
        self.drive = drive
        self.endpoint = endpoint
        self.publish_status = publish_status
        self.publish_event = publish_event
        self.recorder = recorder
        names = [w.name for w in robot.wheels.wheel]
        self.n = len(names)
        self.wheel_names = tuple(names)
        self.servo_dt_s = robot.rates.servo_period_s
        self.period_s = robot.rates.kinematics_period_s
        self.subdivisions = robot.rates.ticks(self.period_s)  # paper: 10 parts per period

        # The three shared-memory bases, one writer each.
        self.system = SystemBase(names)
        self.planning = PlanningBase()
        self.sensor = SensorBase(len(robot.sonar.transducer))
        self._sys = self.system.claim_writer("executive control core")
        self._sensor_w = self.sensor.claim_writer("sensor receive")
        planning_w = self.planning.claim_writer("mission step")

        # Control core (kinematics + servo + odometer + overload).
        self.servo = ServoLoop.from_robot(robot)  # subdivision, inverse kinematics, PID, odometer
        self.kinematics = self.servo.kinematics
        self.odometer = self.servo.odometer
        self.overload = OverloadMonitor.from_robot(robot)
        self.interpolator = Interpolator()
        self._scan_listeners: list[Callable[[int, float], None]] = []
        self._plan_id_seen = 0
        self._period = 0
        self._zero_duty = [0.0] * self.n
        self._last_counts: tuple[int, ...] | None = None
        self._current: tuple[float, ...] = (0.0,) * self.n
        self._state_seq: int | None = None
        self.stale_drive_ticks = 0  # ticks without a new drive state
        self.drive_states = 0
        # Quiet drive bus: a hold needs BOTH this many servo ticks (20 at 1 ms / 20 ms) AND
        # drive_timeout_s on the clock without a new state. Ticks alone would hold falsely when
        # IPC-1 runs late ticks back to back after a stall of its own (20 ticks in a millisecond,
        # the world cannot keep up); clock time alone would hold when both processes were
        # descheduled together and IPC-1 merely woke first.
        self.drive_timeout_s = robot.amplifier.drive_timeout_s
        self.drive_timeout_ticks = catchup_ticks(robot)
        # A state that comes more than drive_timeout_s of WORLD time after the last one used (as
        # many world steps missed as the hold counts ticks) is a spell without measurements as
        # well: IPC-1 itself was away (descheduled) while the world ran on. Both kinds hold, and
        # a hold ends on two fresh states, whose world times give the wheel speeds the servo
        # lands from (ServoLoop.land).
        self.drive_lost = False
        self.drive_losses = 0
        self._state_world_t: float | None = None  # world time of the newest state used [s]
        self._states_in_hold = 0  # fresh states since the hold began (two end it)
        self._landing_from_rad_s: tuple[float, ...] = (0.0,) * self.n
        self._now: Callable[[], float] | None = None  # the scheduler's clock, once installed
        self._last_state_t = 0.0  # clock time of the newest drive state [s]
        self._lost_since = 0.0  # the newest state before the current (or last) hold [s]
        self._mode_after_loss: tuple[Mode, str] = (Mode.IDLE, "")
        self._commanded = Twist.zero()
        self._velocity_every = self.subdivisions  # measured body twist: once per period
        self.trip_message = ""
        # The servo's last FLIGHT_S, every tick; an e-stop keeps a copy (`omnilab blackbox`).
        self.flight = FlightRecorder(self.wheel_names, round(FLIGHT_S / self.servo_dt_s))
        self.last_flight: FlightRecord | None = None

        # Mission step: runner, jog, commands.
        self.jog = JogController(robot.limits)
        self.mission = MissionRunner(self, planning_w)
        self.jog_step = JogStep(self, planning_w, lambda: self.mission.running)
        self.commands = CommandQueue()
        self.teach_points: list[Pose2D] = []

        # Report and events.
        self.events: deque[dict[str, Any]] = deque(maxlen=EVENT_HISTORY)
        self.last_report: dict[str, Any] = {}
        self.scheduler: Scheduler | None = None
        self._link_was_up: bool | None = None
        self._link_stats_cache: dict[str, Any] = {}
        self._now_s = 0.0  # the current tick's time, for callbacks that are not told it
        if endpoint is not None:
            endpoint.on_message = self._on_serial_message

    # -- wiring ---------------------------------------------------------------------------------
    def install(self, scheduler: Scheduler) -> None:
        """Register every task on `scheduler` in the paper's priority order."""
        r = self.robot.rates
        self.scheduler = scheduler
        self._now = scheduler.clock.now
        scheduler.add_periodic(
            "kinematics", r.kinematics_period_s, self.kinematics_task, priority=PRIO_KINEMATICS
        )
        scheduler.add_periodic("servo", r.servo_period_s, self.servo_task, priority=PRIO_SERVO)
        self.commands.flag = scheduler.add_event(
            "commands", self.command_task, priority=PRIO_COMMANDS
        )
        # The two halves of the mission step, in this order within a tick (equal priority).
        scheduler.add_periodic("jog", r.mission_period_s, self.jog_task, priority=PRIO_MISSION)
        scheduler.add_periodic(
            "mission", r.mission_period_s, self.mission_task, priority=PRIO_MISSION
        )
        scheduler.add_periodic("report", r.report_period_s, self.report_task, priority=PRIO_REPORT)

    # -- events -----------------------------------------------------------------------------------
    def emit(self, event: str, t_s: float, **fields: Any) -> None:
        """One event on `ipc1/events`: pause, resume, replan, estop, link down/up, task done..."""
        record: dict[str, Any] = {"event": event, "t": t_s, **fields}
        self.events.append(record)
        self.publish_event(record)
        if self.recorder is not None and self.recorder.active:
            self.recorder.write("events", t_s, record)

    # -- kinematics (paper h) -------------------------------------------------------------------
    def kinematics_task(self, tick: Tick) -> None:
        """Next period's body displacement from the active plan or the jog twist."""
        plan_id = self.planning.plan_id
        if plan_id != self._plan_id_seen:
            plan = self.planning.plan
            self.interpolator.start(plan if isinstance(plan, Plan) else None)
            self._plan_id_seen = plan_id
        self._period += 1
        interp = self.interpolator
        jog = self.planning.jog
        jogging = False
        if self.system.mode is Mode.ESTOP:
            d = (0.0, 0.0, 0.0)
        elif interp.plan is not None and not interp.done:
            d = interp.next_displacement()
        elif jog is not None:
            t = self.period_s
            d = (jog.vx_m_s * t, jog.vy_m_s * t, jog.omega_rad_s * t)
            jogging = True
        else:
            d = (0.0, 0.0, 0.0)
        self._sys.set_displacement(PeriodDisplacement(self._period, d[0], d[1], d[2]))
        t = self.period_s
        self._commanded = Twist(d[0] / t, d[1] / t, d[2] / t)
        plan = interp.plan
        self._sys.set_kinematics(
            KinematicsStatus(
                plan_id=plan_id,
                k=interp.k,
                n=0 if plan is None else plan.n_periods,
                jogging=jogging,
            )
        )

    # -- servo (paper i) ------------------------------------------------------------------------
    def servo_task(self, tick: Tick) -> None:
        """One tick of the servo: measure, odometer, subdivide, inverse kinematics, PID, out."""
        state = self.drive.latest_state()
        now = tick.t if self._now is None else self._now()
        away = False  # this state follows the last one used after a long world-time gap
        fresh = state is not None and state.seq != self._state_seq and len(state.counts) == self.n
        world_ticks = 0  # servo ticks of world time the counts moved on (0: none new)
        if fresh and state is not None:  # (fresh implies a state; said again for the type)
            last_t, last_counts = self._state_world_t, self._last_counts
            gap_s = math.inf if last_t is None else state.t - last_t
            # (the first state, or a restarted world whose clock began again: one tick on)
            world_ticks = max(1, round(gap_s / self.servo_dt_s)) if 0.0 < gap_s < math.inf else 1
            if last_counts is not None and gap_s > self.drive_timeout_s + 1e-9:
                away = True
            elif self.drive_lost and last_counts is not None:
                # Wheel speeds over one world step or a few: what the landing starts from.
                k = self.servo.rad_per_count
                self._landing_from_rad_s = (
                    tuple(
                        [
                            (c - c0) * k / gap_s
                            for c, c0 in zip(state.counts, last_counts, strict=True)
                        ]
                    )
                    if gap_s > 0
                    else (0.0,) * self.n  # a restarted world: its clock began again
                )
            previous_state_t = self._last_state_t
            self._last_counts = state.counts
            self._current = state.currents_a
            self._state_seq = state.seq
            self._state_world_t = state.t
            self.drive_states += 1
            self.stale_drive_ticks = 0
            self._last_state_t = now
            self._states_in_hold = min(self._states_in_hold + 1, 2)
        else:
            self.stale_drive_ticks += 1  # the last counts again: no motion measured this tick
        if self._last_counts is None:  # no world yet: nothing to close the loop on
            self.drive.send_duties(self._zero_duty, tick.t)
            return
        back = False
        if away or (
            self.stale_drive_ticks >= self.drive_timeout_ticks
            and now - self._last_state_t >= self.drive_timeout_s - 1e-9
        ):
            if not self.drive_lost:
                if away:  # the spell began at the state before this late one
                    # Away on IPC-1's clock too, or did the world run its steps in a burst (a
                    # stalled world catching up its time line) between two of IPC-1's ticks?
                    ipc1_gap_s = now - previous_state_t
                    why = "ipc1 late" if ipc1_gap_s >= self.drive_timeout_s else "world ahead"
                    self._drive_lost(tick.t, why, since=previous_state_t)
                else:
                    self._drive_lost(tick.t, "no state", since=self._last_state_t)
            self._states_in_hold = 1 if away else 0  # a late state is the first of the two
            self.servo.disable()  # every tick: a reset during the hold must not close the loop
        elif self.drive_lost:
            if self._states_in_hold >= 2:
                self._drive_back(tick.t)
                back = True  # this tick still disabled: the servo lands on fresh counts
            else:
                self.servo.disable()
        # IPC-1's ticks already due after this one (its scheduler catching up after a stall).
        due_ticks = int((now - tick.t) / self.servo_dt_s) if now > tick.t else 0
        out = self.servo.tick(
            self._last_counts,
            self.system.displacement,
            world_ticks=world_ticks,
            due_ticks=due_ticks,
        )
        self.drive.send_duties(out.duties, tick.t)
        self.flight.note(
            tick.t,
            self._state_world_t,
            self.servo.lag_ticks,
            self.servo.controller_dt_s,
            out.duties,
            out.targets_rad,
            out.positions_rad,
            out.velocities_rad_s,
            self._current,
        )
        if fresh and not self.drive_lost and self.servo.lag_ticks >= self.drive_timeout_ticks:
            # The world runs, but drive_timeout_s behind IPC-1's clock (starved, slower than
            # real time): the plan is that far ahead of the wheels. Hold, as for a quiet bus.
            self._drive_lost(tick.t, "world behind", since=self._last_state_t)
            self._states_in_hold = 0
            self.servo.disable()
        measured_dt_s = self.servo.controller_dt_s
        if self.servo.enabled and measured_dt_s > 0.0:
            # On the world's time line, as the servo: only a tick that closed the loop on a new
            # measurement, over the world time since the last (a starved world's 40 ms of
            # states are not 0.2 s of IPC-1's ticks).
            trip = self.overload.update(
                measured_dt_s,
                out.following_errors_rad,
                self._current,
                out.velocities_rad_s,
                out.duties,
                self._state_seq,
            )
            if trip is not None:
                self.trigger_estop(
                    tick.t,
                    trip.message,
                    wheel=trip.wheel,
                    reason=trip.reason,
                    evidence=None if trip.evidence is None else trip.evidence.as_dict(),
                )
        self._sys.set_pose(out.pose)
        if back:
            if self.system.mode is not Mode.ESTOP:
                # Targets at the fresh measurement, moving at the measured wheel speeds, ramped
                # to rest: no braking past the tyres' grip (ServoLoop.land).
                self.servo.land(self._landing_from_rad_s, self.landing_time_s())
        elif tick.index % self._velocity_every == 0 and self._states_in_hold > 1:
            # (not across a hold: that increment spans the whole gap, not one tick)
            self._sys.set_velocity(out.twist)
        # Built when read (report, recorder, mission: every 10 ms at most), not every tick.
        self._sys.set_wheels_lazy(partial(out.wheel_state, tick.t, self._current))

    def landing_time_s(self) -> float:
        """How long the landing takes: the measured body twist to rest within the robot's
        hardest braking (limits.max_accel_m_s2, max_turn_accel), which the tyres' grip allows."""
        tw = self.kinematics.forward(self._landing_from_rad_s)
        lim = self.robot.limits
        return max(
            math.hypot(tw.vx_m_s, tw.vy_m_s) / lim.max_accel_m_s2,
            abs(tw.omega_rad_s) / lim.max_turn_accel_rad_s2,
        )

    @property
    def landing(self) -> bool:
        """The servo is bringing the wheels to rest after a hold (nothing else drives them)."""
        return self.servo.landing

    # -- quiet drive bus ------------------------------------------------------------------------
    def _drive_lost(self, t_s: float, why: str, *, since: float) -> None:
        """No drive state used for drive_timeout_s: hold (zero duties, jog halted), say so.

        `why`: "no state" (the bus was quiet), "ipc1 late" (IPC-1 was away, the world ran on),
        "world ahead" (the world ran that much world time in a burst between two ticks of
        IPC-1, catching up after a stall of its own: the robot ran on the last duties as well)
        or "world behind" (states come, but the world's time fell that far behind IPC-1's
        clock: a starved world running slower than real time);
        `since`: IPC-1's clock time of the last state before the spell.
        """
        self.drive_lost = True
        self.drive_losses += 1
        self._lost_since = since
        self._mode_after_loss = (self.system.mode, self.system.mode_reason)
        self.jog.halt()
        if self.system.mode is not Mode.ESTOP:
            self._sys.set_mode(Mode.PAUSED, DRIVE_LOST)
        self.drive.send_duties(self._zero_duty, t_s)
        self.emit(
            "drive_lost",
            t_s,
            why=why,
            since=self._lost_since,
            ticks=self.stale_drive_ticks,
            timeout_s=self.drive_timeout_s,
        )

    def _drive_back(self, t_s: float) -> None:
        """States again: the mode the hold covered (or what was asked meanwhile), an event."""
        self.drive_lost = False
        mode, reason = self._mode_after_loss
        if self.system.mode is not Mode.ESTOP:
            self._sys.set_mode(mode, reason)
        quiet_s = self._last_state_t - self._lost_since  # clock time between the two states
        self.emit(
            "drive_back",
            t_s,
            quiet_s=quiet_s,
            since=self._lost_since,
            wheel_speeds_rad_s=list(self._landing_from_rad_s),
        )

    # -- e-stop and reset -----------------------------------------------------------------------
    def trigger_estop(
        self,
        t_s: float,
        message: str,
        *,
        wheel: str = "",
        reason: str = "",
        evidence: dict[str, float | None] | None = None,
    ) -> None:
        """Duties to zero at once, mission aborted, event; latched until `reset`.

        `evidence`: what an overload trip was decided on (`LoadEvidence`), in the event."""
        if self.system.mode is Mode.ESTOP:
            return
        self.last_flight = flight = self.flight.freeze(t_s, reason or "operator", message)
        if self.recorder is not None and self.recorder.active:
            self.recorder.write("blackbox", t_s, flight)  # encoded by the writer, in pieces
        self._sys.set_mode(Mode.ESTOP, message)
        self.trip_message = message
        self.servo.disable()
        self.drive.send_duties(self._zero_duty, t_s)
        self.jog.halt()
        self.mission.abort(t_s, f"emergency stop: {message}", quiet=True)
        more = {} if evidence is None else {"evidence": evidence}
        self.emit("estop", t_s, wheel=wheel, reason=reason or "operator", message=message, **more)

    def reset(self, t_s: float) -> None:
        """Leave the e-stop: clear the latch, targets where the wheels are, controllers fresh."""
        self.overload.reset()
        self.servo.enable()  # during a drive hold, servo_task disables it again until states return
        self.trip_message = ""
        if self.drive_lost:
            self._mode_after_loss = (Mode.IDLE, "reset")
            self._sys.set_mode(Mode.PAUSED, DRIVE_LOST)
        else:
            self._sys.set_mode(Mode.IDLE, "reset")
        self.emit("reset", t_s)

    def set_mode(self, mode: Mode, reason: str = "") -> None:
        """Mode changes asked by the mission step; the e-stop latch wins over everything."""
        if self.system.mode is Mode.ESTOP and mode is not Mode.ESTOP:
            return
        if self.drive_lost:  # the hold's mode stays until states return; this is shown then
            self._mode_after_loss = (mode, reason)
            return
        if self.system.mode is not mode or self.system.mode_reason != reason:
            self._sys.set_mode(mode, reason)

    def anchor_targets(self) -> None:
        """The wheels' targets where they are measured (a replan starts there)."""
        self.servo.anchor_targets()

    def set_pose(self, pose: Pose2D) -> None:
        """Set the odometer ('set pose' of the menu); wheel targets are unaffected."""
        self.servo.set_pose(pose)
        self._sys.set_pose(pose)

    @property
    def moving(self) -> bool:
        """Anything commanded or still rolling (planned motion, jog ramp)."""
        c = self._commanded
        return (
            bool(c.vx_m_s or c.vy_m_s or c.omega_rad_s or not self.jog.at_rest)
            or self.servo.landing
            or self.mission.running
        )

    @property
    def commanded(self) -> Twist:
        """Body twist commanded this period (kinematics output / period)."""
        return self._commanded

    # -- sensor receive (paper f) ---------------------------------------------------------------
    def _on_serial_message(self, message: Any) -> None:
        """A validated frame from the serial endpoint (its rx task, this thread): scans stored."""
        if isinstance(message, SonarScan):
            t_s = self.endpoint.clock.now() if self.endpoint is not None else self._now_s
            self.store_scan(message.scan_id, message.ranges_mm, message.valid_mask, t_s)
            for listener in self._scan_listeners:
                listener(message.scan_id, t_s)

    def add_scan_listener(self, listener: Callable[[int, float], None]) -> None:
        """Call `listener(scan_id, t_s)` after each scan from the line is stored (the
        recording taps); on the sensor-receive task's thread, so it must be quick."""
        self._scan_listeners.append(listener)

    def store_scan(
        self, scan_id: int, ranges_mm: Sequence[int], valid_mask: int, t_s: float
    ) -> None:
        """Validate one scan and store its usable readings (range inside the sonar's band)."""
        sonar = self.robot.sonar
        lo, hi = sonar.min_range_m, sonar.max_range_m
        for i, mm in enumerate(ranges_mm[: len(sonar.transducer)]):
            valid = bool(valid_mask >> i & 1)
            r = mm / 1000.0
            if valid and lo - 1e-3 <= r <= hi + 1e-3:
                self._sensor_w.store(
                    i, SonarReading(range_m=r, valid=True, t_s=t_s, scan_id=scan_id)
                )
            elif valid:
                self._sensor_w.invalidate(i)  # claimed valid but impossible: drop it
            else:
                # No echo within range is a statement too: nothing there up to max range.
                self._sensor_w.store(
                    i, SonarReading(range_m=math.inf, valid=False, t_s=t_s, scan_id=scan_id)
                )

    def store_reading(self, index: int, range_m: float | None, t_s: float) -> None:
        """Store one reading directly (in-process runs that bypass IPC-2 and the line)."""
        if range_m is None:
            self._sensor_w.store(index, SonarReading(range_m=math.inf, valid=False, t_s=t_s))
        else:
            self._sensor_w.store(index, SonarReading(range_m=range_m, valid=True, t_s=t_s))

    def invalidate_sensor(self, index: int) -> None:
        """A transducer switched off: its last reading must not be used any more."""
        self._sensor_w.invalidate(index)

    def set_link(self, up: bool, t_s: float, stats: dict[str, Any] | None = None) -> None:
        """Link state into the sensor base; up/down edges become events."""
        last = self.sensor.link.last_frame_t_s
        self._sensor_w.set_link(
            LinkState(up=up, last_frame_t_s=t_s if up else last, stats=dict(stats or {}))
        )
        if self._link_was_up is not None and up != self._link_was_up:
            self.emit("link_up" if up else "link_down", t_s)
        self._link_was_up = up

    def _poll_link(self, t_s: float) -> None:
        ep = self.endpoint
        if ep is None:
            return
        up = ep.state != "down"  # "degraded" still delivers valid scans
        self.set_link(up, t_s, self._link_stats_cache)

    def _refresh_link_stats(self) -> None:
        """Counters of the line for the report (a full snapshot: every 200 ms only)."""
        ep = self.endpoint
        if ep is None:
            return
        stats = ep.stats.to_dict()
        self._link_stats_cache = {k: v for k, v in stats.items() if _is_number(v)}

    # -- commands -------------------------------------------------------------------------------
    def submit(self, command: Command, reply: Callable[[dict[str, Any]], None]) -> None:
        """Queue a validated command (any thread); applied at the next tick, then `reply` called."""
        self.commands.submit(command, reply)

    def command_task(self, tick: Tick) -> None:
        """Apply queued commands on the scheduler thread; every one gets exactly one reply."""
        self.commands.drain(lambda command: apply_command(self, command, tick.t))

    # -- mission step (paper b, d, e) -----------------------------------------------------------
    def jog_task(self, tick: Tick) -> None:
        """The jog ramp and its deadman (before the mission's step); never blocks."""
        self.jog_step.step(tick.t)

    def mission_task(self, tick: Tick) -> None:
        """The link's state, the mission runner, the mode; never blocks."""
        self._now_s = tick.t
        self._poll_link(tick.t)
        self.mission.step(tick.t)

    # -- report (paper g) -----------------------------------------------------------------------
    def report_task(self, tick: Tick) -> None:
        """Take the status report's snapshot in the tick; turning it into JSON for the
        publisher and the recorder is posted off the tick (`Scheduler.offload`)."""
        self._refresh_link_stats()
        part = self._snapshot_of_bases(tick.t)
        if self.scheduler is None:
            for _stage in self._send_report(part):
                pass
        else:
            counters = self.scheduler.stats.counters()  # this tick's counts, consistent
            self.scheduler.offload.post("report", lambda: self._send_report(part, counters))

    def _send_report(
        self, part: Ipc1Report, counters: dict[str, Any] | None = None
    ) -> Iterator[None]:
        """In stages that each fit a gap between two ticks (`omnilab.runtime.Offload`): from
        cold caches the scheduler's figures take ~350 us, the dict ~120, the JSON and put ~370."""
        snapshot = self._with_scheduler(part, counters)
        yield
        report = snapshot.to_dict()
        self.last_report = report
        yield
        self.publish_status(report)
        if self.recorder is not None and self.recorder.active:
            self.recorder.write("report", snapshot.t, report)

    def snapshot(self, t_s: float) -> Ipc1Report:
        """The report: mode, task, pose, velocities, wheels, sonar, link, executive timing."""
        return self._with_scheduler(self._snapshot_of_bases(t_s))

    def _with_scheduler(
        self, part: Ipc1Report, counters: dict[str, Any] | None = None
    ) -> Ipc1Report:
        """The report with its scheduler's figures, which the report task adds off the tick:
        percentiles of the last 4096 ticks (half the report's cost in the tick) mean the same
        a few ticks later; the counts are the tick's (`counters`), so they agree."""
        sched = self.scheduler
        if sched is None:
            return part
        executive = {**sched.summary(counters), **part.executive}
        return dataclasses.replace(part, executive=executive)

    def _snapshot_of_bases(self, t_s: float) -> Ipc1Report:
        """Everything of the report that must be one tick's state: all but the scheduler's."""
        sysb = self.system
        pose = sysb.pose
        vel = sysb.velocity
        cmd = self._commanded
        wheels = sysb.wheels
        max_age = self.robot.serial.max_age_s
        sonar = tuple(
            SonarReport(
                range_m=r.range_m if math.isfinite(r.range_m) else None,
                valid=bool(r.valid and r.age_s(t_s) <= max_age),
                age_s=r.age_s(t_s) if math.isfinite(r.t_s) else None,
            )
            for r in self.sensor.readings
        )
        link = self.sensor.link
        executive: dict[str, Any] = {}
        executive["stale_drive_ticks"] = self.stale_drive_ticks
        executive["drive_states"] = self.drive_states
        executive["drive_lost"] = self.drive_lost
        executive["drive_losses"] = self.drive_losses
        executive["landing"] = self.servo.landing
        executive["held_duty_ticks"] = self.servo.held_ticks  # no new state: last duty held
        executive["world_lag_ticks"] = self.servo.lag_ticks  # the world behind IPC-1's clock
        executive["world_lag_forgiven"] = self.servo.lag_forgiven  # two clocks' rates apart
        prog = self.planning.progress
        return Ipc1Report(
            t=t_s,
            mode=sysb.mode.value,
            mode_reason=sysb.mode_reason,
            mission=MissionStatus(**self.mission.status()),
            task=TaskProgress(
                index=prog.task_index,
                label=prog.label,
                periods_done=prog.periods_done,
                periods_total=prog.periods_total,
                progress=prog.fraction,
            ),
            pose=ReportPose(pose.x_m, pose.y_m, pose.heading_rad),
            velocity_cmd=ReportTwist(cmd.vx_m_s, cmd.vy_m_s, cmd.omega_rad_s),
            velocity_meas=ReportTwist(vel.vx_m_s, vel.vy_m_s, vel.omega_rad_s),
            wheels=WheelsReport(
                names=self.wheel_names,
                target_rad=tuple(wheels.target_rad.tolist()),
                position_rad=tuple(wheels.position_rad.tolist()),
                velocity_rad_s=tuple(wheels.velocity_rad_s.tolist()),
                duty=tuple(wheels.duty.tolist()),
                current_a=tuple(wheels.current_a.tolist()),
                following_error_rad=tuple(wheels.following_error_rad.tolist()),
            ),
            sonar=sonar,
            link=LinkReport(
                up=link.up,
                state="none" if self.endpoint is None else self.endpoint.state,
                age_s=(t_s - link.last_frame_t_s) if math.isfinite(link.last_frame_t_s) else None,
                stats=dict(link.stats),
            ),
            jog=JogReport(self.jog.speed_m_s, self.jog.label, self.jog.clamped),
            odometer=OdometerReport(self.odometer.distance_m, self.odometer.rotation_rad),
            overload=OverloadReport(self.overload.tripped is not None, self.trip_message),
            teach_points=len(self.teach_points),
            recording=bool(self.recorder is not None and self.recorder.active),
            executive=executive,
        )


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def build_ipc1(
    robot: Robot,
    sched: Scheduler,
    clock: Clock,
    wire: Wire,
    drive: DriveBus,
    *,
    seed: int | None = None,
    publish_status: Callable[[dict[str, Any]], None] = _noop_publish,
    publish_event: Callable[[dict[str, Any]], None] = _noop_publish,
    recorder: Recorder | None = None,
) -> tuple[Controller, SerialEndpoint]:
    """IPC-1 on the scheduler it is given (`make_scheduler`), from the ports it is given: its
    end of the serial line, the drive bus, the report and event sinks, the recorder. The one
    build for the process (host.py, Zenoh ports) and the virtual run (in-memory ports), so the
    two cannot drift; every task and its priority is declared here and in `Controller.install`.
    """
    endpoint = SerialEndpoint(robot, "ipc1", wire, clock, sched, seed=seed, priority=PRIO_SENSOR)
    controller = Controller(
        robot,
        drive,
        endpoint=endpoint,
        publish_status=publish_status,
        publish_event=publish_event,
        recorder=recorder,
    )
    controller.install(sched)
    if recorder is not None:  # the 10 ms channels and each scan (docs/RECORDING.md)
        from ipc1_control.taps import Ipc1Taps  # mcap is imported with it: only when recording

        Ipc1Taps(controller, recorder).install(sched, robot.rates.mission_period_s)
    return controller, endpoint
