"""Planar rigid-body geometry (SE(2)) shared by every process.

Conventions (REP-103): world frame x, y with angles counter-clockwise positive; the body frame has
x forward and y left. A `Twist` is always a BODY-frame velocity, the quantity the paper's
kinematics (section 5) maps to wheel speeds.

`se2_exp` / `se2_log` integrate a constant body twist exactly along its arc. The whole motion
chain (interpolation, servo, odometer) moves in constant-twist steps, so using the exact exponential
everywhere means a planned circle stays a circle and the odometer does not drift the way Euler
integration does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Below this |dtheta| [rad] use the series (the closed forms divide by dtheta). The closed forms
# write 1 - cos t as 2 sin^2(t/2), so they do not cancel anywhere above it.
_SMALL_ANGLE_RAD = 1e-6


@dataclass(frozen=True)
class Pose2D:
    """A pose in the world frame."""

    x_m: float
    y_m: float
    heading_rad: float  # counter-clockwise from world x

    # Written out (the generated one's fields, order and defaults; tests/test_kernels.py holds
    # them equal): compiled, a frozen dataclass's generated __init__ stays interpreted, ~20
    # times the cost of this one, and the odometer makes a pose every millisecond.
    def __init__(self, x_m: float, y_m: float, heading_rad: float) -> None:
        object.__setattr__(self, "x_m", x_m)
        object.__setattr__(self, "y_m", y_m)
        object.__setattr__(self, "heading_rad", heading_rad)


@dataclass(frozen=True)
class Twist:
    """A body-frame velocity: what the wheels produce, independent of where the robot faces."""

    vx_m_s: float  # forward
    vy_m_s: float  # left
    omega_rad_s: float  # counter-clockwise yaw rate

    def __init__(self, vx_m_s: float, vy_m_s: float, omega_rad_s: float) -> None:  # as Pose2D's
        object.__setattr__(self, "vx_m_s", vx_m_s)
        object.__setattr__(self, "vy_m_s", vy_m_s)
        object.__setattr__(self, "omega_rad_s", omega_rad_s)

    @staticmethod
    def zero() -> Twist:
        return Twist(0.0, 0.0, 0.0)


def wrap_angle(a: float) -> float:
    """`a` mapped to (-pi, pi]; math.remainder is exact, so no drift when wrapping repeatedly."""
    r = math.remainder(a, 2.0 * math.pi)
    if r <= -math.pi:
        r += 2.0 * math.pi
    return r


def _arc_coefficients(dtheta_rad: float) -> tuple[float, float]:
    """(sin t / t, (1 - cos t) / t): the left Jacobian V(t) = [[s, -c], [c, s]] of SE(2)."""
    t = dtheta_rad
    if abs(t) < _SMALL_ANGLE_RAD:
        t2 = t * t
        return 1.0 - t2 / 6.0 + t2 * t2 / 120.0, t / 2.0 - t * t2 / 24.0
    return math.sin(t) / t, 2.0 * math.sin(0.5 * t) ** 2 / t


def se2_exp(pose: Pose2D, dx_m: float, dy_m: float, dtheta_rad: float) -> Pose2D:
    """The pose reached from `pose` under a constant body twist whose integral is (dx, dy, dtheta).

    The chord in the start body frame is V(dtheta) (dx, dy); it is rotated into the world frame.
    The returned heading is wrapped to (-pi, pi].
    """
    s, c = _arc_coefficients(dtheta_rad)
    bx = s * dx_m - c * dy_m
    by = c * dx_m + s * dy_m
    ch, sh = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
    return Pose2D(
        pose.x_m + ch * bx - sh * by,
        pose.y_m + sh * bx + ch * by,
        wrap_angle(pose.heading_rad + dtheta_rad),
    )


def se2_log(a: Pose2D, b: Pose2D) -> tuple[float, float, float]:
    """The body-frame constant-twist displacement (dx, dy, dtheta) taking `a` to `b`.

    dtheta is the short way round, in (-pi, pi]; se2_exp(a, *se2_log(a, b)) == b (heading wrapped).
    """
    dtheta = wrap_angle(b.heading_rad - a.heading_rad)
    ch, sh = math.cos(a.heading_rad), math.sin(a.heading_rad)
    wx, wy = b.x_m - a.x_m, b.y_m - a.y_m
    bx = ch * wx + sh * wy  # chord in a's body frame
    by = -sh * wx + ch * wy
    # V^-1 = [[h, t/2], [-t/2, h]] with h = (t/2) cot(t/2).
    half = 0.5 * dtheta
    if abs(dtheta) < _SMALL_ANGLE_RAD:
        t2 = dtheta * dtheta
        h = 1.0 - t2 / 12.0 - t2 * t2 / 720.0
    else:
        h = half * math.cos(half) / math.sin(half)
    return h * bx + half * by, -half * bx + h * by, dtheta


def distance(a: Pose2D, b: Pose2D) -> float:
    """Euclidean distance between the positions of two poses [m]."""
    return math.hypot(b.x_m - a.x_m, b.y_m - a.y_m)
