"""The twist limiter shared by the jog ramp and the brake (ipc1_control/limiter.py)."""

from __future__ import annotations

import math

import pytest

from ipc1_control.limiter import TwistLimiter
from omnilab.geometry import Twist


def test_a_step_keeps_the_diagonal_and_each_limit() -> None:
    lim = TwistLimiter(max_accel_m_s2=1.0, max_turn_accel_rad_s2=2.0)
    # From rest toward (0.3, 0.3) m/s: the vector grows by a dt = 0.01 m/s along the diagonal,
    # each axis by 0.01 / sqrt 2; the yaw toward 1 rad/s by alpha dt = 0.02 rad/s.
    t = lim.step(Twist.zero(), Twist(0.3, 0.3, 1.0), 0.01)
    assert (t.vx_m_s, t.vy_m_s) == pytest.approx((0.01 / math.sqrt(2), 0.01 / math.sqrt(2)))
    assert t.omega_rad_s == pytest.approx(0.02)
    # Within one step of the goal: the goal itself.
    near = Twist(0.295, 0.3, 0.99)
    assert lim.step(near, Twist(0.3, 0.3, 1.0), 0.01) == Twist(0.3, 0.3, 1.0)


def test_periods_to_rest_is_set_by_the_tighter_limit() -> None:
    lim = TwistLimiter(max_accel_m_s2=0.5, max_turn_accel_rad_s2=1.0)
    # 0.3 m/s at 0.5 m/s^2 takes 0.6 s = 60 periods of 10 ms; 0.5 rad/s at 1 rad/s^2 takes 50.
    assert lim.periods_to_rest(Twist(0.3, 0.0, 0.5), 0.01) == 60
    assert lim.periods_to_rest(Twist(0.0, 0.0, 0.9), 0.01) == 90
    assert lim.periods_to_rest(Twist.zero(), 0.01) == 1
