"""SE(2) helpers: angle wrapping and the exact constant-twist exponential / logarithm."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from omnilab.geometry import Pose2D, se2_exp, se2_log, wrap_angle

coord = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)


def close_pose(a: Pose2D, b: Pose2D, tol: float) -> bool:
    return (
        abs(a.x_m - b.x_m) <= tol
        and abs(a.y_m - b.y_m) <= tol
        and abs(wrap_angle(a.heading_rad - b.heading_rad)) <= tol
    )


def test_wrap_angle_range_and_boundaries() -> None:
    # (-pi, pi]: pi stays pi, -pi becomes pi, whole turns vanish.
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi
    assert wrap_angle(2 * math.pi) == 0.0
    assert math.isclose(wrap_angle(-3 * math.pi / 2), math.pi / 2)
    assert math.isclose(wrap_angle(7.0), 7.0 - 2 * math.pi)


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_is_same_direction_in_range(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_exp_quarter_circle() -> None:
    # Unit forward speed with yaw rate 1/r for (pi/2) r seconds: a quarter circle of radius r about
    # the centre (0, r) on the left, ending at (r, r) facing +y.
    r = 0.7
    end = se2_exp(Pose2D(0.0, 0.0, 0.0), math.pi / 2 * r, 0.0, math.pi / 2)
    assert close_pose(end, Pose2D(r, r, math.pi / 2), 1e-12)


def test_exp_from_rotated_pose_is_rotated() -> None:
    # Moving 1 m "forward" while facing +y from (1, 2) lands at (1, 3); sideways (+y body) while
    # facing +y goes to -x world.
    p = Pose2D(1.0, 2.0, math.pi / 2)
    assert close_pose(se2_exp(p, 1.0, 0.0, 0.0), Pose2D(1.0, 3.0, math.pi / 2), 1e-12)
    assert close_pose(se2_exp(p, 0.0, 1.0, 0.0), Pose2D(0.0, 2.0, math.pi / 2), 1e-12)


def test_exp_half_turn_with_sideways_speed() -> None:
    # Body velocity purely left (vy) with CCW rotation: the centre is at (-vy/omega, 0) in the body
    # frame (behind the robot). Half a turn about (-r, 0), r = 0.5, lands at (-2r, 0), heading pi.
    r = 0.5
    end = se2_exp(Pose2D(0.0, 0.0, 0.0), 0.0, math.pi * r, math.pi)
    assert close_pose(end, Pose2D(-2 * r, 0.0, math.pi), 1e-12)


@given(st.sampled_from([1e-12, 0.99999e-6, 1.00001e-6, 1e-4, 1e-3, -5e-5]))
def test_small_angles_match_the_stable_closed_form(t: float) -> None:
    # Reference: chord = [[sin t / t, -(1 - cos t) / t], [(1 - cos t) / t, sin t / t]] (dx, dy) with
    # 1 - cos t written as 2 sin^2(t/2), which has no cancellation at any t.
    dx, dy = 0.5, 0.2
    s, c = math.sin(t) / t, 2.0 * math.sin(t / 2) ** 2 / t
    got = se2_exp(Pose2D(0.0, 0.0, 0.0), dx, dy, t)
    assert abs(got.x_m - (s * dx - c * dy)) < 1e-15
    assert abs(got.y_m - (c * dx + s * dy)) < 1e-15
    back = se2_log(Pose2D(0.0, 0.0, 0.0), got)
    assert all(abs(u - v) < 1e-14 for u, v in zip(back, (dx, dy, t), strict=True))


@settings(max_examples=300)
@given(poses, poses)
def test_exp_of_log_round_trip(a: Pose2D, b: Pose2D) -> None:
    assert close_pose(se2_exp(a, *se2_log(a, b)), b, 1e-9)


@settings(max_examples=300)
@given(
    poses,
    st.floats(-20.0, 20.0, allow_nan=False),
    st.floats(-20.0, 20.0, allow_nan=False),
    st.floats(-3.1, 3.1, allow_nan=False),
)
def test_log_of_exp_round_trip(a: Pose2D, dx: float, dy: float, dtheta: float) -> None:
    got = se2_log(a, se2_exp(a, dx, dy, dtheta))
    assert all(abs(u - v) <= 1e-9 for u, v in zip(got, (dx, dy, dtheta), strict=True))


@given(poses, st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-3.0, 3.0))
def test_exp_keeps_distance_to_twist_centre(a: Pose2D, dx: float, dy: float, dt: float) -> None:
    # A constant twist with dtheta != 0 is a rotation about a fixed centre, at distance
    # |(dx, dy)| / |dtheta| from both poses: the exact arc, not a chord approximation.
    if abs(dt) < 1e-3:
        return
    cb = (-dy / dt, dx / dt)  # centre in a's body frame
    ch, sh = math.cos(a.heading_rad), math.sin(a.heading_rad)
    cx, cy = a.x_m + ch * cb[0] - sh * cb[1], a.y_m + sh * cb[0] + ch * cb[1]
    b = se2_exp(a, dx, dy, dt)
    r = math.hypot(dx, dy) / abs(dt)
    assert math.isclose(math.hypot(b.x_m - cx, b.y_m - cy), r, rel_tol=1e-9, abs_tol=1e-9)
