"""The one acceleration limit of a body twist, for the jog ramp and the brake (in the spirit of
ros2_controllers' SpeedLimiter: velocity in, limited velocity out, nothing else known).

Linear velocity is limited as a vector (so a diagonal keeps its direction while it ramps) by
max_accel, the yaw rate on its own by max_turn_accel. Plan-time profiles (the trapezoids of
missions/planning.py) are not steps of a limiter and stay where they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from omnilab.geometry import Twist


def _approach(current: float, target: float, max_step: float) -> float:
    if abs(target - current) <= max_step:
        return target
    return current + math.copysign(max_step, target - current)


@dataclass(frozen=True)
class TwistLimiter:
    max_accel_m_s2: float  # [m/s^2] on the linear velocity vector
    max_turn_accel_rad_s2: float  # [rad/s^2] on the yaw rate

    def step(self, current: Twist, goal: Twist, dt_s: float) -> Twist:
        """One step of `dt_s` from `current` toward `goal`, each change within its limit."""
        vx, vy = current.vx_m_s, current.vy_m_s
        ex, ey = goal.vx_m_s - vx, goal.vy_m_s - vy
        gap = math.hypot(ex, ey)
        max_dv = self.max_accel_m_s2 * dt_s
        if gap <= max_dv:
            vx, vy = goal.vx_m_s, goal.vy_m_s
        else:
            vx += ex / gap * max_dv
            vy += ey / gap * max_dv
        omega = _approach(current.omega_rad_s, goal.omega_rad_s, self.max_turn_accel_rad_s2 * dt_s)
        return Twist(vx, vy, omega)

    def periods_to_rest(self, twist: Twist, period_s: float) -> int:
        """The fewest periods in which `twist`, scaled down evenly (so it stays on its arc),
        reaches rest with every change within its limit (at least one)."""
        v0 = math.hypot(twist.vx_m_s, twist.vy_m_s)
        w0 = abs(twist.omega_rad_s)
        return max(
            1,
            math.ceil(v0 / (self.max_accel_m_s2 * period_s) - 1e-9),
            math.ceil(w0 / (self.max_turn_accel_rad_s2 * period_s) - 1e-9),
        )
