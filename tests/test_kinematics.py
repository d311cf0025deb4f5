"""Omni-wheel kinematics against PAPER.md section 5 and the Festo Robotino, and the odometer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ipc1_control.kinematics import Odometer, OmniKinematics, body_velocity, world_velocity
from omnilab.geometry import Pose2D, Twist, wrap_angle
from omnilab.robot import Robot

SQRT3_2 = math.sqrt(3.0) / 2.0
PAPER_MOUNT_DEG = (60.0, 180.0, 300.0)


def tangent_layout(mount_deg: tuple[float, ...], l_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Wheels at l (cos theta, sin theta) driving along the tangent (-sin theta, cos theta)."""
    th = np.radians(np.array(mount_deg))
    positions = l_m * np.column_stack((np.cos(th), np.sin(th)))
    directions = np.column_stack((-np.sin(th), np.cos(th)))
    return positions, directions


def paper_equations(l_m: float, r_m: float) -> np.ndarray:
    """PAPER.md section 5, as equations (NOT the printed matrix, whose last column is -l, +l, -l):
    R w1 = -(sqrt3/2) Vx + (1/2) Vy + l1 phi'
    R w2 =                 -    Vy + l2 phi'
    R w3 =  (sqrt3/2) Vx + (1/2) Vy + l3 phi'
    """
    return np.array([[-SQRT3_2, 0.5, l_m], [0.0, -1.0, l_m], [SQRT3_2, 0.5, l_m]]) / r_m


twists = st.builds(
    Twist,
    st.floats(-2.0, 2.0, allow_nan=False),
    st.floats(-2.0, 2.0, allow_nan=False),
    st.floats(-6.0, 6.0, allow_nan=False),
)


@pytest.mark.parametrize("l_m, r_m", [(0.20, 0.05), (0.132, 0.04), (1.0, 1.0)])
def test_matrix_from_geometry_equals_paper_equations(l_m: float, r_m: float) -> None:
    kin = OmniKinematics(*tangent_layout(PAPER_MOUNT_DEG, l_m), r_m)
    np.testing.assert_allclose(kin.matrix, paper_equations(l_m, r_m), atol=1e-12)


def test_paper_printed_matrix_is_the_sign_error() -> None:
    # The printed last column (-l, +l, -l) would make a pure rotation turn wheel 2 against wheels 1
    # and 3; the derived matrix turns all three the same way. Guard that we did not copy the print.
    kin = OmniKinematics(*tangent_layout(PAPER_MOUNT_DEG, 0.2), 0.05)
    printed_last_column = np.array([-0.2, 0.2, -0.2]) / 0.05
    assert not np.allclose(kin.matrix[:, 2], printed_last_column)


def test_default_robot_is_the_paper_layout(robot: Robot) -> None:
    # default.toml: wheels at 60/180/300 deg, l = 0.20 m, R = 0.05 m, tangent drive.
    kin = OmniKinematics.from_robot(robot)
    np.testing.assert_allclose(kin.matrix, paper_equations(0.20, 0.05), atol=1e-12)


def test_festo_robotino_constants() -> None:
    # Festo Robotino (published): L = 0.132 m wheel distance, R = 0.040 m, drive directions
    # (-sqrt3/2, 1/2), (0, -1), (sqrt3/2, 1/2), i.e. tangents at 60, 180, 300 deg. Each row of A is
    # [d_x, d_y, L] / R: the moment arm of a tangent drive is (r x d).z = L.
    length_m, radius_m = 0.132, 0.040
    directions = np.array([[-SQRT3_2, 0.5], [0.0, -1.0], [SQRT3_2, 0.5]])
    th = np.radians(np.array(PAPER_MOUNT_DEG))
    positions = length_m * np.column_stack((np.cos(th), np.sin(th)))
    kin = OmniKinematics(positions, directions, radius_m)
    for i, (dx, dy) in enumerate(directions):
        np.testing.assert_allclose(
            kin.matrix[i], np.array([dx, dy, length_m]) / radius_m, atol=1e-12
        )


@given(st.floats(-10.0, 10.0, allow_nan=False))
def test_pure_rotation_turns_all_wheels_equally(omega: float) -> None:
    # Only the l_i phi' term is left: w_i = l phi' / R for every wheel.
    l_m, r_m = 0.2, 0.05
    kin = OmniKinematics(*tangent_layout(PAPER_MOUNT_DEG, l_m), r_m)
    np.testing.assert_allclose(
        kin.inverse(Twist(0.0, 0.0, omega)), [l_m * omega / r_m] * 3, atol=1e-12
    )


def test_pure_forward_motion_on_the_paper_robot() -> None:
    # Vx = 1 m/s, R = 0.05: w = (-sqrt3/2, 0, sqrt3/2) / 0.05 rad/s from the equations.
    kin = OmniKinematics(*tangent_layout(PAPER_MOUNT_DEG, 0.2), 0.05)
    np.testing.assert_allclose(
        kin.inverse(Twist(1.0, 0.0, 0.0)), [-SQRT3_2 / 0.05, 0.0, SQRT3_2 / 0.05], atol=1e-12
    )


LAYOUTS = {
    "paper": (tangent_layout(PAPER_MOUNT_DEG, 0.2), 0.05),
    "four": (tangent_layout((45.0, 135.0, 225.0, 315.0), 0.18), 0.04),
    # Unequal distances and a non-tangent drive on wheel 2 (still full rank).
    "odd": (
        (
            np.array([[0.1, 0.17], [-0.22, 0.0], [0.09, -0.15]]),
            np.array([[-1.0, 0.4], [0.3, -1.0], [1.0, 0.5]]),
        ),
        0.03,
    ),
}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@settings(max_examples=60)
@given(twist=twists)
def test_forward_inverts_inverse(layout: str, twist: Twist) -> None:
    (positions, directions), radius = LAYOUTS[layout]
    kin = OmniKinematics(positions, directions, radius)
    back = kin.forward(kin.inverse(twist))
    assert math.isclose(back.vx_m_s, twist.vx_m_s, abs_tol=1e-9)
    assert math.isclose(back.vy_m_s, twist.vy_m_s, abs_tol=1e-9)
    assert math.isclose(back.omega_rad_s, twist.omega_rad_s, abs_tol=1e-9)
    dx, dy, dth = kin.forward_displacement(kin.inverse_displacement(0.01, -0.02, 0.03))
    assert np.allclose((dx, dy, dth), (0.01, -0.02, 0.03), atol=1e-12)


@settings(max_examples=60)
@given(twist=twists, slip=st.floats(-5.0, 5.0, allow_nan=False))
def test_four_wheels_least_squares_ignores_inconsistent_part(twist: Twist, slip: float) -> None:
    # With 4 wheels the speeds live in R^4 but only a 3-D subspace (range of A) is a rigid motion.
    # A disagreement orthogonal to that subspace (one wheel slipping against the others) must not
    # move the least-squares estimate: lstsq projects it away.
    (positions, directions), radius = LAYOUTS["four"]
    kin = OmniKinematics(positions, directions, radius)
    null = np.linalg.svd(kin.matrix.T)[2][-1]  # unit vector with A^T n = 0
    back = kin.forward(kin.inverse(twist) + slip * null)
    assert np.allclose(
        (back.vx_m_s, back.vy_m_s, back.omega_rad_s),
        (twist.vx_m_s, twist.vy_m_s, twist.omega_rad_s),
        atol=1e-9,
    )


def test_rank_deficient_layout_is_refused() -> None:
    # Three wheels all driving along x cannot move the body sideways.
    positions = np.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]])
    with pytest.raises(ValueError, match="rank"):
        OmniKinematics(positions, np.array([[1.0, 0.0]] * 3), 0.05)


@given(twist=twists, heading=st.floats(-7.0, 7.0, allow_nan=False))
def test_world_velocity_is_paper_T(twist: Twist, heading: float) -> None:
    # x' = T p' with T = [[cos a, -sin a, 0], [sin a, cos a, 0], [0, 0, 1]] (PAPER.md section 5).
    c, s = math.cos(heading), math.sin(heading)
    t_matrix = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p = np.array([twist.vx_m_s, twist.vy_m_s, twist.omega_rad_s])
    world = world_velocity(twist, heading)
    np.testing.assert_allclose(world, t_matrix @ p, atol=1e-12)
    back = body_velocity(*world, heading)
    np.testing.assert_allclose((back.vx_m_s, back.vy_m_s, back.omega_rad_s), p, atol=1e-12)


def expected_arc_pose(start: Pose2D, twist: Twist, t_s: float) -> Pose2D:
    """Constant body twist with omega != 0: a circle about the centre c = start + T(a) (-vy/w, vx/w)
    of radius |v|/|w|; after t the pose is the start rotated by w t about c."""
    w = twist.omega_rad_s
    ch, sh = math.cos(start.heading_rad), math.sin(start.heading_rad)
    cbx, cby = -twist.vy_m_s / w, twist.vx_m_s / w
    cx, cy = start.x_m + ch * cbx - sh * cby, start.y_m + sh * cbx + ch * cby
    rx, ry = start.x_m - cx, start.y_m - cy
    c, s = math.cos(w * t_s), math.sin(w * t_s)
    return Pose2D(cx + c * rx - s * ry, cy + s * rx + c * ry, start.heading_rad + w * t_s)


@pytest.mark.parametrize("steps", [1, 10, 5000])
@pytest.mark.parametrize(
    "twist", [Twist(0.3, 0.1, 0.5), Twist(-0.2, 0.25, -1.3), Twist(0.0, 0.4, 2.0)]
)
def test_odometer_follows_the_exact_circle(twist: Twist, steps: int) -> None:
    kin = OmniKinematics(*tangent_layout(PAPER_MOUNT_DEG, 0.2), 0.05)
    start = Pose2D(1.0, -2.0, 0.7)
    duration_s = 4.0  # more than a full turn for the fastest twist: the circle closes on itself
    odo = Odometer(kin, start)
    increments = kin.inverse(twist) * (duration_s / steps)  # wheel angles per step [rad]
    for _ in range(steps):
        pose = odo.update(increments)
    want = expected_arc_pose(start, twist, duration_s)
    assert math.isclose(pose.x_m, want.x_m, abs_tol=1e-9)
    assert math.isclose(pose.y_m, want.y_m, abs_tol=1e-9)
    assert abs(wrap_angle(pose.heading_rad - want.heading_rad)) < 1e-9
    # Path length of a constant twist is speed times time.
    speed = math.hypot(twist.vx_m_s, twist.vy_m_s)
    assert math.isclose(odo.distance_m, speed * duration_s, rel_tol=1e-9)
    assert math.isclose(odo.rotation_rad, abs(twist.omega_rad_s) * duration_s, rel_tol=1e-9)


def test_odometer_straight_line_and_set_pose() -> None:
    # Facing +y (heading pi/2), 1 m forward in the body frame is +1 m in world y.
    kin = OmniKinematics(*tangent_layout(PAPER_MOUNT_DEG, 0.2), 0.05)
    odo = Odometer(kin)
    odo.set_pose(Pose2D(0.5, 0.5, math.pi / 2))
    pose = odo.update(kin.inverse_displacement(1.0, 0.0, 0.0))
    assert math.isclose(pose.x_m, 0.5, abs_tol=1e-12)
    assert math.isclose(pose.y_m, 1.5, abs_tol=1e-12)
    assert math.isclose(odo.distance_m, 1.0)
