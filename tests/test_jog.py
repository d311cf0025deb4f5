"""Keyboard jog (paper module c): directions, deadman, acceleration-limited ramps, speed setting.

Default robot: jog speed 0.2 m/s, max speed 0.8 m/s, max accel 1.0 m/s^2, max turn rate
120 deg/s, max turn accel 360 deg/s^2, deadman 0.6 s. Steps of 10 ms (the mission period).
"""

from __future__ import annotations

import math

import pytest

from ipc1_control.jog import JogCommand, JogController
from omnilab.errors import UsageError
from omnilab.geometry import Twist
from omnilab.robot import Robot

DT = 0.010


def run(jog: JogController, seconds: float) -> list[Twist]:
    return [jog.step(DT) for _ in range(round(seconds / DT))]


def speed(t: Twist) -> float:
    return math.hypot(t.vx_m_s, t.vy_m_s)


def test_deadman_stops_after_jog_deadman_s_without_a_command(robot: Robot) -> None:
    lim = robot.limits
    jog = JogController(lim)
    jog.command(JogCommand.FORWARD)
    # Ramp to 0.2 m/s at 1 m/s^2 takes 0.2 s; then cruise until the deadman expires at 0.6 s.
    before = run(jog, 0.59)
    assert before[-1] == Twist(lim.jog_speed_m_s, 0.0, 0.0)
    assert jog.active_command is JogCommand.FORWARD
    run(jog, 0.02)  # now 0.61 s since the key: the deadman has expired
    assert jog.active_command is JogCommand.STOP
    assert jog.target() == Twist.zero()
    # It ramps down at max_accel: from 0.2 m/s, at rest within 0.2 s more.
    run(jog, 0.2)
    assert jog.twist == Twist.zero()
    assert jog.at_rest


def test_key_repeat_keeps_the_jog_alive(robot: Robot) -> None:
    # A terminal repeats a held key about 30 times a second; every repeat restarts the deadman.
    jog = JogController(robot.limits)
    for _ in range(60):  # 2 s of repeats every 1/30 s (3 or 4 ticks of 10 ms)
        jog.command(JogCommand.LEFT)
        run(jog, 0.03)
    assert jog.twist == Twist(0.0, robot.limits.jog_speed_m_s, 0.0)


def test_deadman_default_is_longer_than_a_key_repeat_delay(robot: Robot) -> None:
    # Common terminal/X11 auto-repeat delays are 250-600 ms before the first repeat.
    assert robot.limits.jog_deadman_s == 0.6
    assert JogController(robot.limits).deadman_s == robot.limits.jog_deadman_s


def test_ramps_respect_the_acceleration_limits(robot: Robot) -> None:
    lim = robot.limits
    jog = JogController(lim)
    jog.set_speed(0.5)
    sequence = [JogCommand.FORWARD, JogCommand.BACK, JogCommand.ROTATE_LEFT, JogCommand.RIGHT]
    previous = jog.twist
    max_dv = lim.max_accel_m_s2 * DT
    max_dw = lim.max_turn_accel_rad_s2 * DT
    for cmd in sequence:
        jog.command(cmd)
        for twist in run(jog, 0.5):
            dv = math.hypot(twist.vx_m_s - previous.vx_m_s, twist.vy_m_s - previous.vy_m_s)
            assert dv <= max_dv + 1e-12
            assert abs(twist.omega_rad_s - previous.omega_rad_s) <= max_dw + 1e-12
            previous = twist
    # Time to full speed is speed / accel: 0.5 / 1.0 = 0.5 s = 50 steps (not fewer).
    jog = JogController(lim)
    jog.set_speed(0.5)
    jog.command(JogCommand.FORWARD)
    twists = run(jog, 0.5)
    assert twists[48].vx_m_s < 0.5
    assert twists[49].vx_m_s == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("cmd", "angle_deg"),
    [
        (JogCommand.FORWARD_LEFT, 45.0),
        (JogCommand.FORWARD_RIGHT, -45.0),
        (JogCommand.BACK_LEFT, 135.0),
        (JogCommand.BACK_RIGHT, -135.0),
        (JogCommand.FORWARD, 0.0),
        (JogCommand.LEFT, 90.0),
        (JogCommand.RIGHT, -90.0),
        (JogCommand.BACK, 180.0),
    ],
)
def test_directions_have_the_jog_speed_and_their_direction(
    robot: Robot, cmd: JogCommand, angle_deg: float
) -> None:
    jog = JogController(robot.limits)
    jog.command(cmd)
    twists = run(jog, 0.4)
    final = twists[-1]
    v = robot.limits.jog_speed_m_s
    # A diagonal moves at the jog speed along the diagonal: v, not v * sqrt(2).
    assert speed(final) == pytest.approx(v)
    a = math.radians(angle_deg)
    assert final.vx_m_s == pytest.approx(v * math.cos(a), abs=1e-12)
    assert final.vy_m_s == pytest.approx(v * math.sin(a), abs=1e-12)
    assert final.omega_rad_s == 0.0
    # ... and the direction holds during the ramp too (vector acceleration limit).
    for t in twists[:5]:
        assert math.atan2(t.vy_m_s, t.vx_m_s) == pytest.approx(a, abs=1e-9)


def test_rotation_both_ways_in_place(robot: Robot) -> None:
    lim = robot.limits
    # Turn rate = the same fraction of the max turn rate as the jog speed is of the max speed:
    # 0.2 / 0.8 * 120 deg/s = 30 deg/s.
    expected = math.radians(lim.max_turn_rate_deg_s) * lim.jog_speed_m_s / lim.max_speed_m_s
    for cmd, sign in ((JogCommand.ROTATE_LEFT, 1.0), (JogCommand.ROTATE_RIGHT, -1.0)):
        jog = JogController(lim)
        jog.command(cmd)
        final = run(jog, 0.5)[-1]
        assert (final.vx_m_s, final.vy_m_s) == (0.0, 0.0)
        assert final.omega_rad_s == pytest.approx(sign * expected)


def test_speed_setting_is_refused_above_the_robot_limit(robot: Robot) -> None:
    lim = robot.limits
    jog = JogController(lim)
    with pytest.raises(UsageError) as info:
        jog.set_speed(lim.max_speed_m_s + 0.1)
    assert "limits.max_speed_m_s" in str(info.value)
    assert jog.speed_m_s == lim.jog_speed_m_s  # unchanged
    with pytest.raises(UsageError):
        jog.set_speed(0.0)
    with pytest.raises(UsageError):
        jog.set_speed(math.nan)
    jog.set_speed(lim.max_speed_m_s)  # the limit itself is allowed
    assert jog.turn_rate_rad_s == pytest.approx(lim.max_turn_rate_rad_s)
    with pytest.raises(UsageError) as info:
        jog.set_turn_rate(lim.max_turn_rate_rad_s * 1.5)
    assert "limits.max_turn_rate_deg_s" in str(info.value)


def test_halt_zeroes_at_once_and_stop_ramps(robot: Robot) -> None:
    jog = JogController(robot.limits)
    jog.command(JogCommand.FORWARD)
    run(jog, 0.3)
    jog.stop()
    assert jog.step(DT).vx_m_s == pytest.approx(0.2 - robot.limits.max_accel_m_s2 * DT)
    jog.halt()
    assert jog.twist == Twist.zero()
    assert jog.step(DT) == Twist.zero()


def test_parse_names_and_refuses_unknown(robot: Robot) -> None:
    assert JogCommand.parse("forward-left") is JogCommand.FORWARD_LEFT
    assert JogCommand.parse("CCW") is JogCommand.ROTATE_LEFT
    assert JogCommand.parse("backward") is JogCommand.BACK
    with pytest.raises(UsageError) as info:
        JogCommand.parse("up")
    assert "forward" in str(info.value)


def test_a_velocity_command_is_reached_at_max_accel_and_falls_to_rest_with_the_deadman(
    robot: Robot,
) -> None:
    # /cmd_vel 0.3 m/s forward, 0.2 m/s left: |v| = 0.361 m/s, reached at 1 m/s^2 in 0.361 s
    # (the ramp is a vector limit: the direction holds), then held until the deadman (0.6 s).
    jog = JogController(robot.limits)
    assert jog.command_velocity(Twist(0.3, 0.2, 0.5)) is False  # within every limit
    assert jog.label == "velocity" and jog.asked
    ramp = run(jog, 0.37)
    assert ramp[-1] == Twist(0.3, 0.2, 0.5)
    assert all(abs(t.vy_m_s * 0.3 - t.vx_m_s * 0.2) < 1e-12 for t in ramp)  # along (0.3, 0.2)
    run(jog, 0.24)  # 0.61 s since the command
    assert jog.target() == Twist.zero() and not jog.asked
    run(jog, 0.4)
    assert jog.at_rest


def test_a_velocity_beyond_the_limits_is_clamped_to_them_and_counted(robot: Robot) -> None:
    # 3 m/s at 45 deg with 10 rad/s: the linear vector is scaled to max_speed (0.8 m/s, still at
    # 45 deg), the yaw rate clamped to 120 deg/s; each clamped command is counted.
    lim = robot.limits
    jog = JogController(lim)
    assert jog.command_velocity(Twist(3.0 / math.sqrt(2), 3.0 / math.sqrt(2), -10.0)) is True
    target = jog.target()
    assert speed(target) == pytest.approx(lim.max_speed_m_s)
    assert target.vx_m_s == pytest.approx(target.vy_m_s)
    assert target.omega_rad_s == pytest.approx(-lim.max_turn_rate_rad_s)
    jog.command_velocity(Twist(0.1, 0.0, 0.0))
    assert jog.clamped == 1
    jog.command(JogCommand.BACK)  # a key replaces the velocity command
    assert jog.label == "back" and jog.target().vx_m_s < 0
