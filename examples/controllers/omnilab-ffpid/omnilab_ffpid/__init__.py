"""Velocity feed-forward plus PID: an example of a user-written omnilab servo model.

The built-in `pid` closes the loop on the position error only, so to hold a cruise speed its
integral has to build up the whole back-EMF voltage first, and the robot lags behind its plan while
it does. Here the duty the motor needs at the planned wheel speed is fed forward from the motor's
physics (back-EMF: V = k_e * gear * w, duty = V / V_supply), and the PID only corrects what the
model misses (friction, load, acceleration). The derivative acts on the speed error
(target speed - filtered measured speed), so cruising is not braked by the derivative term.

A model is a small class: `__init__(params, context)`, `update(...) -> duty`, `reset(measured)`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ipc1_control.servo import ControllerContext, load_params, saturate
from omnilab.schema import spec


@dataclass(frozen=True, kw_only=True)
class FeedForwardPidParams:
    """`[servo] params` of `ffpid`; unknown keys are errors naming servo.params.<key>."""

    kp: float = spec(min=0.0, max=1e4, unit="duty/rad")
    ki: float = spec(0.0, min=0.0, max=1e6, unit="duty/(rad s)")
    kd: float = spec(0.0, min=0.0, max=1e3, unit="duty s/rad")
    derivative_filter_hz: float = spec(50.0, min=0.1, max=1e5, unit="Hz")
    # Feed-forward gain; 0 (default) means the motor model's back-EMF gain k_e * gear / V_supply.
    kv: float = spec(0.0, min=0.0, max=1e3, unit="duty s/rad")
    friction_duty: float = spec(
        0.0, min=0.0, max=1.0
    )  # Coulomb friction, added along the target speed


class FeedForwardPid:
    """duty = sat( kv w_ref + friction sign(w_ref) + kp e + I + kd (w_ref - w_f) )."""

    def __init__(self, params: Mapping[str, Any], context: ControllerContext):
        p = load_params(FeedForwardPidParams, params, context)
        self.p = p
        self.kv = p.kv if p.kv > 0 else context.back_emf_duty_per_rad_s
        self.max_duty = context.max_duty
        self.tau_s = 1.0 / (2.0 * math.pi * p.derivative_filter_hz)
        self.integral = 0.0
        self.last: float | None = None
        self.speed_f = 0.0  # filtered measured wheel speed [rad/s]

    def reset(self, measured_rad: float) -> None:
        self.integral, self.last, self.speed_f = 0.0, measured_rad, 0.0

    def update(
        self, target_rad: float, measured_rad: float, target_velocity_rad_s: float, dt_s: float
    ) -> float:
        if self.last is None:
            self.last = measured_rad
        speed = (measured_rad - self.last) / dt_s
        self.last = measured_rad
        self.speed_f += dt_s / (dt_s + self.tau_s) * (speed - self.speed_f)
        error = target_rad - measured_rad
        ff = self.kv * target_velocity_rad_s
        if target_velocity_rad_s != 0.0:
            ff += math.copysign(self.p.friction_duty, target_velocity_rad_s)
        fb = self.p.kp * error + self.p.kd * (target_velocity_rad_s - self.speed_f)
        unsat = ff + fb + self.integral + self.p.ki * error * dt_s
        duty = saturate(unsat, self.max_duty)
        if duty == unsat:  # anti-windup: integrate only while not saturated
            self.integral += self.p.ki * error * dt_s
        return duty
