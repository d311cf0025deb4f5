"""Omni-wheel kinematics (paper section 5) and the odometer (paper module i).

The matrix A (q' = A p', wheel speeds from the body twist) is derived from the wheel geometry,
not copied from the paper. Wheel i sits at r_i in the body frame and its rim pushes along the unit
vector d_i; the rim speed equals the body velocity at the wheel projected on d_i:

    R w_i = d_i . (v + omega x r_i) = d_ix Vx + d_iy Vy + (r_ix d_iy - r_iy d_ix) phi'

For the paper's layout (mount angle theta_i = 60, 180, 300 deg, distance l_i, tangent drive
d_i = (-sin theta_i, cos theta_i)) the last term is +l_i phi', which gives exactly the paper's
equations R w1 = -(sqrt3/2) Vx + (1/2) Vy + l1 phi', R w2 = -Vy + l2 phi',
R w3 = (sqrt3/2) Vx + (1/2) Vy + l3 phi'.
NOTE: the matrix the paper PRINTS has -l1, +l2, -l3 in its last column. That contradicts its own
equations (a pure rotation must turn all three wheels the same way) and is a sign error; the tests
check A against the equations, never against the printed matrix.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from omnilab.geometry import Pose2D, Twist, se2_exp


def world_velocity(twist: Twist, heading_rad: float) -> tuple[float, float, float]:
    """x' = T p': body twist -> world (vx, vy, omega); T rotates by the heading (paper sec. 5)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return (
        c * twist.vx_m_s - s * twist.vy_m_s,
        s * twist.vx_m_s + c * twist.vy_m_s,
        twist.omega_rad_s,
    )


def body_velocity(
    vx_world_m_s: float, vy_world_m_s: float, omega_rad_s: float, heading_rad: float
) -> Twist:
    """p' = T^-1 x': world velocity -> body twist (T is a rotation, so T^-1 = T^T)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return Twist(
        c * vx_world_m_s + s * vy_world_m_s,
        -s * vx_world_m_s + c * vy_world_m_s,
        omega_rad_s,
    )


class OmniKinematics:
    """Inverse and forward kinematics of an n-wheel omnidirectional base (n >= 3)."""

    def __init__(
        self, wheel_positions_m: np.ndarray, wheel_directions: np.ndarray, wheel_radius_m: float
    ) -> None:
        r = np.asarray(wheel_positions_m, dtype=float)
        d = np.asarray(wheel_directions, dtype=float)
        if r.ndim != 2 or r.shape[1] != 2 or d.shape != r.shape:
            raise ValueError(f"wheel positions {r.shape} and directions {d.shape} must be (n, 2)")
        if r.shape[0] < 3:
            raise ValueError(f"a holonomic base needs at least 3 wheels, got {r.shape[0]}")
        if not wheel_radius_m > 0.0:
            raise ValueError(f"wheel radius must be positive, got {wheel_radius_m}")
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.wheel_positions_m = r
        self.wheel_directions = d
        self.wheel_radius_m = float(wheel_radius_m)
        moment_arm_m = r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]  # (r_i x d_i).z = l_i for tangents
        self.matrix: np.ndarray = np.column_stack((d[:, 0], d[:, 1], moment_arm_m)) / wheel_radius_m
        if np.linalg.matrix_rank(self.matrix) < 3:
            raise ValueError("wheel layout cannot produce every body twist (A has rank < 3)")
        # Least squares for n > 3 (the twist that best explains all wheels); exact for n = 3.
        self.pseudo_inverse: np.ndarray = np.linalg.pinv(self.matrix)
        # The same rows as plain floats: the odometer applies them every 1 ms tick, and for three
        # wheels Python arithmetic is several times cheaper than a numpy matrix product.
        self._pinv_rows: tuple[tuple[float, ...], ...] = tuple(
            tuple(row) for row in self.pseudo_inverse.tolist()
        )

    @staticmethod
    def from_robot(robot: Any) -> OmniKinematics:
        """Kinematics of the robot description (omnilab.robot.Robot)."""
        return OmniKinematics(
            robot.wheel_positions_m, robot.wheel_directions, robot.wheels.radius_m
        )

    @property
    def wheel_count(self) -> int:
        return int(self.matrix.shape[0])

    def inverse(self, twist: Twist) -> np.ndarray:
        """Wheel speeds [rad/s] for a body twist: q' = A p'."""
        return self.matrix @ np.array([twist.vx_m_s, twist.vy_m_s, twist.omega_rad_s])

    def inverse_displacement(self, dx_m: float, dy_m: float, dtheta_rad: float) -> np.ndarray:
        """Wheel angle increments [rad] for a constant-twist body displacement over one period."""
        return self.matrix @ np.array([dx_m, dy_m, dtheta_rad])

    def forward(self, wheel_speeds_rad_s: Sequence[float] | np.ndarray) -> Twist:
        """Body twist from wheel speeds [rad/s] (least squares when n > 3)."""
        vx, vy, omega = self.pseudo_inverse @ np.asarray(wheel_speeds_rad_s, dtype=float)
        return Twist(float(vx), float(vy), float(omega))

    def forward_displacement(self, wheel_increments_rad: np.ndarray) -> tuple[float, float, float]:
        """Body displacement (dx, dy, dtheta) from wheel angle increments [rad]."""
        w = wheel_increments_rad  # the servo's tuple as it is (checked first: the usual case)
        if not isinstance(w, tuple):
            w = w.tolist() if isinstance(w, np.ndarray) else [float(v) for v in w]
        rx, ry, rt = self._pinv_rows
        # Sums in wheel order, as sum() adds floats on Python 3.11, written out: compiled, a
        # loop of float products, not a generic call of operator.mul per element.
        dx = dy = dtheta = 0.0
        for k in range(len(w)):
            v = w[k]
            dx += rx[k] * v
            dy += ry[k] * v
            dtheta += rt[k] * v
        return dx, dy, dtheta

    # The world/body rotation T of section 5, here too for callers that hold only the kinematics.
    world_velocity = staticmethod(world_velocity)
    body_velocity = staticmethod(body_velocity)


class Odometer:
    """Dead reckoning from wheel increments: forward kinematics integrated along the arc.

    Each update treats the increments of one servo tick as a constant body twist and moves the pose
    with se2_exp, so a constant twist traces the exact circle however large the steps.
    """

    def __init__(self, kinematics: OmniKinematics, pose: Pose2D | None = None) -> None:
        self.kinematics = kinematics
        self.pose = pose if pose is not None else Pose2D(0.0, 0.0, 0.0)
        self.distance_m = 0.0  # path length travelled
        self.rotation_rad = 0.0  # total |heading change|

    def set_pose(self, pose: Pose2D) -> None:
        """Set the pose (menu 'set pose'); distances travelled are kept."""
        self.pose = pose

    def update(self, wheel_increments_rad: np.ndarray) -> Pose2D:
        """Advance by one set of wheel angle increments [rad]; returns the new pose."""
        dx, dy, dtheta = self.kinematics.forward_displacement(wheel_increments_rad)
        self.pose = se2_exp(self.pose, dx, dy, dtheta)
        # A constant twist moves at constant speed, so its path length is |(dx, dy)| exactly.
        self.distance_m += math.hypot(dx, dy)
        self.rotation_rad += abs(dtheta)
        return self.pose
