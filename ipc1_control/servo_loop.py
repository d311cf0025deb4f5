"""The per-tick servo step (paper module i) and the odometer update, as one pure object.

Each 10 ms period's displacement reaches the wheel targets in ten equal 1 ms parts, then the
targets hold, so a stale command is zero velocity. The loop saturates every duty again and replaces
a non-finite one by 0, so a user's model never sends a bad number to the amplifier. No clock, no
Zenoh, and plain floats on the 1 ms path (numpy's per-call overhead dwarfs the arithmetic).
Subdivision, odometer, disabled, landing and cost: docs/IPC1.md, "Servo loop and servo control".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

import numpy as np

from ipc1_control.bases import PeriodDisplacement, WheelState, frozen_array
from ipc1_control.kinematics import Odometer, OmniKinematics
from ipc1_control.pid import saturate
from ipc1_control.servo import Controller, make_controllers
from omnilab.geometry import Pose2D, Twist
from omnilab.robot import Robot

# How far apart the rates of the world's clock and IPC-1's may be, as a fraction: hosts on two
# machines count their 1 ms ticks on two crystals (20-100 ppm apart without NTP), so a world
# whose clock is slower falls one tick behind every 1/(rate difference) ticks and would reach
# the drive timeout's "world behind" hold in minutes (40 ticks at 50 ppm: 13 min). A world
# behind is forgiven one tick after every 1/CLOCK_RATE_TOLERANCE ticks it has been behind, so
# a rate difference below 1000 ppm never accumulates, while a world starved even to 99.5 % of
# real time still does (docs/IPC1.md, "The servo on the world's time line").
CLOCK_RATE_TOLERANCE: Final = 1e-3


class ServoOutput:
    """One tick's result, in wheel order.

    The tick's values are tuples of plain floats (the plural names); the read-only arrays of
    the singular names are built from them on first read, since at 1 kHz nothing but a
    plot, a test or the system base's `WheelState` (read every 10 ms at most) wants arrays.
    A plain class with Final fields, not a frozen dataclass: compiled, it is built in a tenth
    of the time (a dataclass's generated __init__ stays interpreted), once every millisecond.
    """

    def __init__(
        self,
        duties: tuple[float, ...],
        targets_rad: tuple[float, ...],
        positions_rad: tuple[float, ...],
        increments_rad: tuple[float, ...],
        velocities_rad_s: tuple[float, ...],
        target_velocities_rad_s: tuple[float, ...],
        following_errors_rad: tuple[float, ...],
        pose: Pose2D,
        kinematics: OmniKinematics,
    ) -> None:
        self.duties: Final = duties  # PWM duties to send on drive/cmd
        self.targets_rad: Final = targets_rad  # wheel angle targets after this tick's part
        self.positions_rad: Final = positions_rad  # measured wheel angles
        self.increments_rad: Final = increments_rad  # measured change since the previous tick
        self.velocities_rad_s: Final = velocities_rad_s  # increment / tick
        self.target_velocities_rad_s: Final = target_velocities_rad_s  # target increment / tick
        self.following_errors_rad: Final = following_errors_rad  # target - position
        self.pose: Final = pose  # odometer
        self.kinematics: Final = kinematics
        self._rows_built: np.ndarray | None = None
        self._twist: Twist | None = None

    @property
    def _rows(self) -> np.ndarray:
        """The seven arrays as rows of ONE read-only array (rows of it are read-only views)."""
        rows = self._rows_built
        if rows is None:
            rows = np.array(
                [
                    *self.duties,
                    *self.targets_rad,
                    *self.positions_rad,
                    *self.increments_rad,
                    *self.velocities_rad_s,
                    *self.target_velocities_rad_s,
                    *self.following_errors_rad,
                ]
            ).reshape(7, len(self.duties))
            rows.flags.writeable = False
            self._rows_built = rows
        return rows

    @property
    def duty(self) -> np.ndarray:
        return self._rows[0]

    @property
    def target_rad(self) -> np.ndarray:
        return self._rows[1]

    @property
    def position_rad(self) -> np.ndarray:
        return self._rows[2]

    @property
    def increment_rad(self) -> np.ndarray:
        return self._rows[3]

    @property
    def velocity_rad_s(self) -> np.ndarray:
        return self._rows[4]

    @property
    def target_velocity_rad_s(self) -> np.ndarray:
        return self._rows[5]

    @property
    def following_error_rad(self) -> np.ndarray:
        return self._rows[6]

    @property
    def twist(self) -> Twist:
        """Measured body twist (forward kinematics of velocity_rad_s), computed when asked."""
        twist = self._twist
        if twist is None:
            twist = self._twist = self.kinematics.forward(np.array(self.velocities_rad_s))
        return twist

    def wheel_state(self, t_s: float, current_a: Sequence[float] | np.ndarray) -> WheelState:
        """The system base's record of this tick (currents come from drive/state)."""
        return WheelState(
            t_s=t_s,
            target_rad=self.target_rad,
            position_rad=self.position_rad,
            velocity_rad_s=self.velocity_rad_s,
            duty=self.duty,
            current_a=frozen_array(current_a),
            following_error_rad=self.following_error_rad,
        )


class ServoLoop:
    """Subdivision of the period displacement, inverse kinematics, controllers, odometer."""

    def __init__(
        self,
        kinematics: OmniKinematics,
        controllers: Sequence[Controller],
        *,
        counts_per_wheel_rev: float,
        tick_s: float,
        subdivisions: int,
        max_duty: float,
        odometer: Odometer | None = None,
        max_lag_ticks: int = 50,
        clock_rate_tolerance: float = CLOCK_RATE_TOLERANCE,
    ) -> None:
        if len(controllers) != kinematics.wheel_count:
            raise ValueError(f"{len(controllers)} controllers for {kinematics.wheel_count} wheels")
        if subdivisions < 1 or tick_s <= 0 or counts_per_wheel_rev <= 0 or max_lag_ticks < 1:
            raise ValueError(
                "subdivisions, tick_s, counts_per_wheel_rev and max_lag_ticks must be positive"
            )
        if not 0.0 < clock_rate_tolerance < 1.0:
            raise ValueError(f"clock_rate_tolerance {clock_rate_tolerance} not in (0, 1)")
        self.kinematics = kinematics
        self.controllers = list(controllers)
        self.odometer = odometer if odometer is not None else Odometer(kinematics)
        self.rad_per_count = 2.0 * math.pi / counts_per_wheel_rev
        self.tick_s = tick_s
        self.subdivisions = subdivisions
        self.max_duty = max_duty
        n = kinematics.wheel_count
        self.n = n
        # Per-wheel state as tuples of plain floats: at n = 3 Python float arithmetic is several
        # times cheaper than numpy's per-call overhead, and the loop runs every millisecond.
        self._zeros: tuple[float, ...] = (0.0,) * n
        self._targets: tuple[float, ...] = self._zeros  # at the world's time: what the PID sees
        self._plan: tuple[float, ...] = self._zeros  # the plan's targets at IPC-1's newest tick
        # The plan's targets and target speeds of IPC-1's last max_lag_ticks + 1 ticks (a ring
        # indexed by tick count), so that a world behind IPC-1's clock gets the targets of its
        # own time; `_lag`: IPC-1 ticks the world's time is behind (negative: ahead).
        self.max_lag_ticks = max_lag_ticks
        self._ring_len = max_lag_ticks + 1
        self._plan_ring: list[tuple[float, ...]] = [self._plan] * self._ring_len
        self._speed_ring: list[tuple[float, ...]] = [self._zeros] * self._ring_len
        self._count = 0  # IPC-1 ticks the plan has advanced (the ring's newest index)
        self._lag = 0
        self.lag_clamped = 0  # ticks the world was further behind than the ring holds
        # One tick of lag forgiven after this many ticks behind: the clocks' rates differ.
        self._forgive_every = max(1, round(1.0 / clock_rate_tolerance))
        self._behind_ticks = 0  # ticks behind since the last forgiven one (or since lag 0)
        self.lag_forgiven = 0  # ticks of lag forgiven so far (CLOCK_RATE_TOLERANCE)
        self._previous: tuple[float, ...] | None = None  # wheel angles at the previous tick
        self._step: tuple[float, ...] = self._zeros  # target increment per tick of the period
        self._step_speed: tuple[float, ...] = self._zeros  # the same per second [rad/s]
        self._ticks_left = 0
        self._period: int | None = None
        self.enabled = True
        self._landing_v: tuple[float, ...] | None = None  # wheel speeds the landing starts at
        self._landing_n = 0  # ticks of the landing ramp
        self._landing_j = 0  # ticks of it done
        self.periods_cut_short = 0  # a new period arrived before the last one was fully output
        self._last_duty: tuple[float, ...] = (0.0,) * n  # the duty of the last measured tick
        self._pending_s = 0.0  # world time measured since the controllers last ran [s]
        self._target_velocity: tuple[float, ...] = (0.0,) * n  # the last tick's [rad/s]
        self.held_ticks = 0  # ticks the controllers did not run, the last duty held
        self.controller_dt_s = 0.0  # world time the controllers ran over this tick (0: held)
        self.bad_inputs = 0  # ticks with non-finite counts or a bad displacement (dropped)

    @classmethod
    def from_robot(cls, robot: Robot, controllers: Sequence[Controller] | None = None) -> ServoLoop:
        """The loop for a robot description; controllers from robot.servo unless given."""
        rates = robot.rates
        return cls(
            OmniKinematics.from_robot(robot),
            controllers if controllers is not None else make_controllers(robot),
            counts_per_wheel_rev=robot.encoder_counts_per_wheel_rev,
            tick_s=rates.servo_period_s,
            subdivisions=rates.ticks(rates.kinematics_period_s),
            max_duty=robot.amplifier.max_duty,
            # IPC-1 holds once the world is drive_timeout_s behind (the executive): the ring
            # keeps a period more than that.
            max_lag_ticks=rates.ticks(robot.amplifier.drive_timeout_s)
            + rates.ticks(rates.kinematics_period_s),
        )

    # -- control -------------------------------------------------------------------------------
    @property
    def pose(self) -> Pose2D:
        return self.odometer.pose

    def set_pose(self, pose: Pose2D) -> None:
        """`pose X Y HEADING` / the console's "set pose": moves the odometer, not the wheels."""
        self.odometer.set_pose(pose)

    def disable(self) -> None:
        """Zero duties from the next tick on (e-stop); targets then track the measurement."""
        self.enabled = False
        self._ticks_left = 0
        self._landing_v = None

    def enable(self) -> None:
        """Resume closed-loop control from where the wheels are now (after reset)."""
        self.enabled = True
        self._last_duty = self._zeros
        self._pending_s = 0.0
        if self._previous is not None:
            self._sync(self._previous)
            for c, q in zip(self.controllers, self._previous, strict=True):
                c.reset(q)

    def anchor_targets(self) -> None:
        """Targets to the measured angles, the controllers' state kept: a plan made from the
        odometer pose (a replan) must start where the targets are, or the following error of
        that moment stays in the targets as an offset to the end (1.4 mm after a drive hold)."""
        if self._previous is not None:
            self._sync(self._previous)

    def _sync(self, targets: tuple[float, ...]) -> None:
        """Plan and targets at `targets`, the world's time taken to be IPC-1's (lag 0)."""
        self._targets = self._plan = targets
        self._lag = 0
        self._behind_ticks = 0
        k = self._count % self._ring_len
        self._plan_ring[k] = targets
        self._speed_ring[k] = self._zeros

    @property
    def lag_ticks(self) -> int:
        """How many of IPC-1's ticks the world's time is behind (negative: ahead, while
        IPC-1 catches up): the targets the controllers see are the plan's of that many ticks
        ago."""
        return self._lag

    def land(self, velocities_rad_s: Sequence[float], ramp_s: float) -> None:
        """Enable at the measured angles with targets moving at `velocities_rad_s` [rad/s],
        all slowed together to rest over `ramp_s` [s] (the caller derives it from the body's
        deceleration limits).

        Tick j (0-based) of the n = ceil(ramp_s / tick_s) tick ramp moves the targets by
        v (n - 1 - j) / n * tick_s: the speed drops by v / n per tick and the last is at rest.
        """
        if len(velocities_rad_s) != self.n or not ramp_s >= 0:
            raise ValueError(f"landing needs {self.n} wheel speeds and a ramp time >= 0")
        self.enable()
        v = tuple(float(w) if math.isfinite(w) else 0.0 for w in velocities_rad_s)
        n = math.ceil(ramp_s / self.tick_s - 1e-9) if any(v) else 0
        self._landing_v = v if n > 0 else None
        self._landing_n = n
        self._landing_j = 0

    @property
    def landing(self) -> bool:
        """A landing ramp is running (period displacements are discarded meanwhile)."""
        return self._landing_v is not None

    @property
    def targets_rad(self) -> np.ndarray:
        return frozen_array(self._targets)

    # -- the tick ------------------------------------------------------------------------------
    def _start_period(self, d: PeriodDisplacement) -> None:
        if self._ticks_left > 0:
            self.periods_cut_short += 1
        self._period = d.period
        values = (d.dx_m, d.dy_m, d.dtheta_rad)
        if not all(math.isfinite(v) for v in values):
            self.bad_inputs += 1
            self._step = self._step_speed = self._zeros
            self._ticks_left = 0
            return
        wheel_increments = self.kinematics.inverse_displacement(*values)
        self._step = step = tuple((wheel_increments / self.subdivisions).tolist())
        tick_s = self.tick_s
        self._step_speed = tuple([v / tick_s for v in step])
        self._ticks_left = self.subdivisions

    def _measure(self, encoder_counts: Sequence[int] | np.ndarray) -> tuple[float, ...] | None:
        """Counts as plain floats, or None for a sample that is not n finite numbers."""
        if isinstance(encoder_counts, tuple):
            pass  # the drive state's counts: the usual case, tested first
        elif isinstance(encoder_counts, np.ndarray):
            if encoder_counts.ndim != 1:
                return None
            encoder_counts = encoder_counts.tolist()
        try:
            counts = tuple([float(c) for c in encoder_counts])
        except (TypeError, ValueError):
            return None
        if len(counts) != self.n or not all(map(math.isfinite, counts)):
            return None
        return counts

    def tick(
        self,
        encoder_counts: Sequence[int] | np.ndarray,
        displacement: PeriodDisplacement,
        *,
        world_ticks: int = 1,
        due_ticks: int = 0,
    ) -> ServoOutput:
        """One servo tick: measurement -> odometer; period subdivision -> targets -> duties.

        `world_ticks`: how many servo ticks of the world's time the counts moved on since the
        previous call's (1: a new measurement one tick on, the usual case; 0: the same one
        again, the drive bus late or the world stalled; more: the world ran steps between two
        of IPC-1's ticks). `due_ticks`: IPC-1's ticks already due after this one (its scheduler
        catching up).

        The plan advances one part a tick on IPC-1's clock; the controllers compare the
        measurement with the plan's targets of the measurement's own time. A world behind
        IPC-1's clock (stalled, or running slow) gets the targets of `lag_ticks` ago, so the
        wheels are never driven after a plan that ran on while they could not move; a world
        ahead (IPC-1 late) gets the newest targets, and the ticks IPC-1 runs back to back then
        bring them to its time. Without a new measurement the last duty is held; the next runs
        the controllers over the world time since the last (their dt). Why: a PID fed a
        position that stands still while its targets move on winds up, and the world that
        wakes (or catches up its steps) with that duty lurches (docs/IPC1.md).
        """
        counts = self._measure(encoder_counts)
        zeros = self._zeros
        if counts is None:
            # Fail safe: a bad drive/state sample is dropped and the wheels get zero duty.
            self.bad_inputs += 1
            position = self._previous if self._previous is not None else self._targets
            return self._output(zeros, position, zeros, zeros)
        k = self.rad_per_count
        wheels = range(self.n)  # (the landing below has an `n` of its own: its tick count)
        position = tuple([counts[i] * k for i in wheels])
        if self._previous is None:  # first sample: start at rest where the wheels are
            self._previous = position
            self._sync(position)
            for c, q in zip(self.controllers, position, strict=True):
                c.reset(q)
        previous = self._previous
        increment = tuple([position[i] - previous[i] for i in wheels])
        self._previous = position
        self.odometer.update(increment)  # type: ignore[arg-type]  # any sequence of n floats

        if displacement.period != self._period:
            self._start_period(displacement)
        s = world_ticks if world_ticks > 0 else 0
        tick_s = self.tick_s
        ready = False  # the targets are at the newest measurement's time: run the controllers
        if self.enabled:
            self._pending_s += s * tick_s
            if self._landing_v is not None:
                self._land_steps(s)
                ready = self._pending_s > 0.0
            else:
                ready = self._follow_plan(s, due_ticks)
        target_velocity = self._target_velocity

        if self.enabled and not ready:
            duty = self._last_duty
            self.held_ticks += 1
            self.controller_dt_s = 0.0
        elif self.enabled:
            dt, limit = self._pending_s, self.max_duty
            self._pending_s = 0.0
            self.controller_dt_s = dt
            controllers, targets = self.controllers, self._targets
            duty = tuple(
                [
                    saturate(
                        float(
                            controllers[i].update(targets[i], position[i], target_velocity[i], dt)
                        ),
                        limit,
                    )
                    for i in wheels
                ]
            )
            self._last_duty = duty
        else:
            duty = zeros
            self._last_duty = zeros
            self._pending_s = 0.0
            self.controller_dt_s = 0.0
            self._ticks_left = 0  # periods arriving while disabled are discarded, not replayed
            self._target_velocity = target_velocity = zeros
            self._sync(position)
            for c, q in zip(self.controllers, position, strict=True):
                c.reset(q)
        return self._output(duty, position, increment, target_velocity)

    def _follow_plan(self, s: int, due_ticks: int) -> bool:
        """Advance the plan one part (IPC-1's tick) and the world `s` ticks; set the targets to
        the plan's at the world's time. True when they are at it (the controllers may run)."""
        plan, step = self._plan, self._step
        if self._ticks_left > 0:
            self._plan = plan = tuple([plan[i] + step[i] for i in range(self.n)])
            self._ticks_left -= 1
            speed = self._step_speed
        else:
            speed = self._zeros
        count = self._count + 1
        self._count = count
        length = self._ring_len
        self._plan_ring[count % length] = plan
        self._speed_ring[count % length] = speed
        lag = self._lag + 1 - s
        if lag < -due_ticks:  # the world ahead of every tick IPC-1 has due: nothing to wait for
            lag = -due_ticks
        if lag > 0:
            behind = self._behind_ticks + 1
            if behind >= self._forgive_every:  # (a slower clock's tick: CLOCK_RATE_TOLERANCE)
                behind = 0
                lag -= 1
                self.lag_forgiven += 1
            self._behind_ticks = behind
        else:
            self._behind_ticks = 0
        if lag > self.max_lag_ticks:
            lag = self.max_lag_ticks
            self.lag_clamped += 1
        self._lag = lag
        if lag <= 0:  # (the world ahead: the newest targets the plan has)
            self._targets, self._target_velocity = plan, speed
            return self._pending_s > 0.0
        i = (count - lag) % length
        self._targets, self._target_velocity = self._plan_ring[i], self._speed_ring[i]
        return self._pending_s > 0.0

    def _land_steps(self, s: int) -> None:
        """`s` ticks of the landing ramp (one per tick of world time; it ends at rest)."""
        self._ticks_left = 0  # what kinematics delivers meanwhile is discarded
        landing = self._landing_v
        assert landing is not None
        n, tick_s = self._landing_n, self.tick_s
        targets = self._targets
        for _ in range(s):
            j = self._landing_j
            scale = (n - 1 - j) / n
            velocity = tuple([w * scale for w in landing])
            targets = tuple([q + w * tick_s for q, w in zip(targets, velocity, strict=True)])
            self._target_velocity = velocity
            self._landing_j = j + 1
            if j + 1 >= n:
                self._landing_v = None
                break
        self._sync(targets)

    def _output(
        self,
        duty: tuple[float, ...],
        position: tuple[float, ...],
        increment: tuple[float, ...],
        target_velocity: tuple[float, ...],
    ) -> ServoOutput:
        targets, tick_s = self._targets, self.tick_s
        return ServoOutput(
            duty,
            targets,
            position,
            increment,
            tuple([dq / tick_s for dq in increment]),
            target_velocity,
            tuple([targets[i] - position[i] for i in range(len(targets))]),
            self.odometer.pose,
            self.kinematics,
        )
