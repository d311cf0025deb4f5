"""The built-in PID of the servo (paper module i): one wheel's position loop on plain floats.

A compiled kernel (omnilab.kernels): it runs three times every millisecond. Its parameters are
validated in `ipc1_control.servo` (`PidParams`, `pid_controller`, which hands them here as
numbers), whose dataclasses the schema loader reads and so stay interpreted; nothing here reads
a configuration or raises.
The law and its anti-windup: docs/IPC1.md, "Servo loop and servo control".
"""

from __future__ import annotations

import math

# anti_windup, as the loop tests it: an int compare, not a string compare, every tick. The keys
# are PidParams.anti_windup's choices (tests/test_servo.py holds the two equal).
ANTI_WINDUP_MODES = {"clamp": 0, "backcalc": 1, "none": 2}
_CLAMP, _BACKCALC = ANTI_WINDUP_MODES["clamp"], ANTI_WINDUP_MODES["backcalc"]


def saturate(value: float, limit: float) -> float:
    """Clamp to [-limit, limit]; NaN becomes 0 (fail safe: a bad number never reaches a motor)."""
    # Comparisons, not min/max and isfinite: this runs four times a wheel every millisecond.
    # Every comparison with NaN is False, so NaN falls through to the last line; +-inf clamp.
    if value > limit:
        return limit
    if value < -limit:
        return -limit
    return value if value == value else 0.0


class PidController:
    """PID position loop of one wheel with saturation, anti-windup and a filtered derivative.

    duty = sat( kp e + I - kd w_f + kff w_ref ),  e = target - measured,
    w_f = low-passed d(measured)/dt (first order, cut-off derivative_filter_hz), I = integral ki e.
    `tracking_gain_1_s` is the back-calculation gain 1/Tt [1/s] that `pid_controller` derived.
    """

    def __init__(
        self,
        *,
        kp: float,  # [duty/rad]
        ki: float,  # [duty/(rad s)]
        kd: float,  # [duty s/rad]
        derivative_filter_hz: float,  # 0: no filter
        kff: float,  # velocity feed-forward [duty s/rad]
        anti_windup: str,  # a key of ANTI_WINDUP_MODES
        tracking_gain_1_s: float,
        max_duty: float,
    ) -> None:
        self.max_duty = max_duty
        self._kp, self._ki, self._kd, self._kff = kp, ki, kd, kff
        self._filtered = derivative_filter_hz > 0
        # Derivative low-pass time constant [s], fixed by the params (0: no filter).
        self._tau_s = 1.0 / (2.0 * math.pi * derivative_filter_hz) if self._filtered else 0.0
        self._windup = ANTI_WINDUP_MODES[anti_windup]
        self._kt = tracking_gain_1_s
        self._integral = 0.0  # duty
        self._has_last = False
        self._last_measured = 0.0  # [rad], once _has_last
        self._velocity_f = 0.0  # filtered wheel speed [rad/s]
        self.last_terms = (0.0, 0.0, 0.0, 0.0)  # P, I, D, FF of the last tick [duty], for plots

    def reset(self, measured_rad: float) -> None:
        self._integral = 0.0
        self._last_measured = measured_rad
        self._has_last = True
        self._velocity_f = 0.0

    def update(
        self, target_rad: float, measured_rad: float, target_velocity_rad_s: float, dt_s: float
    ) -> float:
        if not (math.isfinite(target_rad) and math.isfinite(measured_rad)) or dt_s <= 0:
            return 0.0  # fail safe: bad input never drives a motor
        if not self._has_last:
            self._last_measured = measured_rad
            self._has_last = True
        raw_velocity = (measured_rad - self._last_measured) / dt_s
        self._last_measured = measured_rad
        if self._filtered:
            alpha = dt_s / (dt_s + self._tau_s)  # backward-Euler first-order low-pass
            self._velocity_f += alpha * (raw_velocity - self._velocity_f)
        else:
            self._velocity_f = raw_velocity
        error = target_rad - measured_rad
        p_term = self._kp * error
        d_term = -self._kd * self._velocity_f
        ff_term = self._kff * target_velocity_rad_s if math.isfinite(target_velocity_rad_s) else 0.0
        increment = self._ki * error * dt_s
        unsat = p_term + self._integral + increment + d_term + ff_term
        duty = saturate(unsat, self.max_duty)
        if self._windup == _CLAMP:
            # Integrate only when that does not push further into saturation.
            if unsat == duty or (unsat > duty) != (increment > 0):
                self._integral += increment
        elif self._windup == _BACKCALC:
            self._integral += increment + self._kt * (duty - unsat) * dt_s
        else:
            self._integral += increment
        self.last_terms = (p_term, self._integral, d_term, ff_term)
        return duty
