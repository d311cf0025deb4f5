"""The per-tick servo step (paper module i) and the odometer update, as one pure object.

Design
------
* Paper: "each servo cycle takes the kinematics displacement for its period, divides it into 10
  equal parts, converts it to joint displacements and outputs it". Here a period's body-frame
  displacement (dx, dy, dtheta) arrives in the system base as a `PeriodDisplacement`; when its
  `period` number changes, the loop computes the wheel increments of the whole period once
  (inverse kinematics is linear, so A (d / n) == (A d) / n) and adds one n-th to the wheel angle
  targets on each of the next n ticks (n = kinematics_period_s / servo_period_s = 10). After n
  ticks the targets have advanced by exactly the period's wheel increments and then HOLD: if
  kinematics stops delivering, the wheels stop (a stale command is zero velocity).
* Measurement: cumulative encoder counts -> wheel angles [rad] (counts per wheel revolution =
  encoder counts per motor revolution * gear ratio). Measured increments go through the forward
  kinematics into the odometer (arc-exact, omnilab.geometry.se2_exp), so with a perfect plant the
  odometer retraces the commanded path exactly.
* The controller (servo.py, one per wheel) turns target, measurement and target speed into a duty;
  the loop saturates the duty again and replaces a non-finite one by 0, so a user's model can never
  send a bad number to the amplifier.
* Disabled (e-stop, before start): duties are 0, targets follow the measured angles and the
  controllers are reset every tick, so enabling again causes no jump and no wound-up integral.
* Pure: no clock, no Zenoh; `tick()` is given the counts and the displacement, and returns a
  `ServoOutput` the executive copies into the system base and onto `drive/cmd`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ipc1_control.bases import PeriodDisplacement, WheelState, frozen_array
from ipc1_control.kinematics import Odometer, OmniKinematics
from ipc1_control.servo import Controller, make_controllers, saturate
from omnilab.geometry import Pose2D, Twist
from omnilab.robot import Robot


@dataclass(frozen=True)
class ServoOutput:
    """One tick's result (arrays in wheel order, read-only)."""

    duty: np.ndarray  # PWM duties to send on drive/cmd
    target_rad: np.ndarray  # wheel angle targets after this tick's part of the period
    position_rad: np.ndarray  # measured wheel angles
    increment_rad: np.ndarray  # measured wheel angle change since the previous tick
    velocity_rad_s: np.ndarray  # increment / tick
    target_velocity_rad_s: np.ndarray  # this tick's target increment / tick
    following_error_rad: np.ndarray  # target - position
    pose: Pose2D  # odometer
    kinematics: OmniKinematics = field(repr=False, compare=False)

    @cached_property
    def twist(self) -> Twist:
        """Measured body twist (forward kinematics of velocity_rad_s), computed when asked."""
        return self.kinematics.forward(self.velocity_rad_s)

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
    ) -> None:
        if len(controllers) != kinematics.wheel_count:
            raise ValueError(f"{len(controllers)} controllers for {kinematics.wheel_count} wheels")
        if subdivisions < 1 or tick_s <= 0 or counts_per_wheel_rev <= 0:
            raise ValueError("subdivisions, tick_s and counts_per_wheel_rev must be positive")
        self.kinematics = kinematics
        self.controllers = list(controllers)
        self.odometer = odometer if odometer is not None else Odometer(kinematics)
        self.rad_per_count = 2.0 * math.pi / counts_per_wheel_rev
        self.tick_s = tick_s
        self.subdivisions = subdivisions
        self.max_duty = max_duty
        n = kinematics.wheel_count
        self._targets = np.zeros(n)
        self._previous: np.ndarray | None = None  # wheel angles at the previous tick
        self._step = np.zeros(n)  # target increment per tick of the current period
        self._ticks_left = 0
        self._period: int | None = None
        self.enabled = True
        self.periods_cut_short = 0  # a new period arrived before the last one was fully output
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

    def enable(self) -> None:
        """Resume closed-loop control from where the wheels are now (after reset)."""
        self.enabled = True
        if self._previous is not None:
            self._targets = self._previous.copy()
            for c, q in zip(self.controllers, self._previous, strict=True):
                c.reset(float(q))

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
            self._step[:] = 0.0
            self._ticks_left = 0
            return
        wheel_increments = self.kinematics.inverse_displacement(*values)
        self._step = wheel_increments / self.subdivisions
        self._ticks_left = self.subdivisions

    def tick(
        self, encoder_counts: Sequence[int] | np.ndarray, displacement: PeriodDisplacement
    ) -> ServoOutput:
        """One servo tick: measurement -> odometer; period subdivision -> targets -> duties."""
        counts = np.asarray(encoder_counts, dtype=float)
        if counts.shape != self._targets.shape or not np.all(np.isfinite(counts)):
            # Fail safe: a bad drive/state sample is dropped and the wheels get zero duty.
            self.bad_inputs += 1
            position = self._previous if self._previous is not None else self._targets.copy()
            return self._output(np.zeros_like(self._targets), position, np.zeros_like(position))
        position = counts * self.rad_per_count
        if self._previous is None:  # first sample: start at rest where the wheels are
            self._previous = position.copy()
            self._targets = position.copy()
            for c, q in zip(self.controllers, position, strict=True):
                c.reset(float(q))
        increment = position - self._previous
        self._previous = position
        self.odometer.update(increment)

        if displacement.period != self._period:
            self._start_period(displacement)
        if self.enabled and self._ticks_left > 0:
            self._targets = self._targets + self._step
            self._ticks_left -= 1
            target_velocity = self._step / self.tick_s
        else:
            target_velocity = np.zeros_like(self._targets)

        duty = np.zeros_like(self._targets)
        if self.enabled:
            for i, controller in enumerate(self.controllers):
                u = controller.update(
                    float(self._targets[i]),
                    float(position[i]),
                    float(target_velocity[i]),
                    self.tick_s,
                )
                duty[i] = saturate(float(u), self.max_duty)
        else:
            self._ticks_left = 0  # periods arriving while disabled are discarded, not replayed
            self._targets = position.copy()
            for c, q in zip(self.controllers, position, strict=True):
                c.reset(float(q))
        return self._output(duty, position, increment, target_velocity)

    def _output(
        self,
        duty: np.ndarray,
        position: np.ndarray,
        increment: np.ndarray,
        target_velocity: np.ndarray | None = None,
    ) -> ServoOutput:
        # Every array here is fresh or never modified in place again: mark read-only, no copy.
        tv = target_velocity if target_velocity is not None else np.zeros_like(duty)
        return ServoOutput(
            duty=_read_only(duty),
            target_rad=_read_only(self._targets),
            position_rad=_read_only(position),
            increment_rad=_read_only(increment),
            velocity_rad_s=_read_only(increment / self.tick_s),
            target_velocity_rad_s=_read_only(tv),
            following_error_rad=_read_only(self._targets - position),
            pose=self.odometer.pose,
            kinematics=self.kinematics,
        )


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a
