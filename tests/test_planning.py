"""Trapezoidal planning: limits, exact ends, triangular short moves, the paper's arcs, replanning.

Convention (REP-103): angles and sweeps counter-clockwise positive. PAPER.md section 6 uses
clockwise-positive V and lambda; each arc test writes the mapping next to the paper's formula.
"""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import Phase, assume, given, settings
from hypothesis import strategies as st

from missions.planning import (
    ArcPlan,
    Interpolator,
    LinePlan,
    MotionLimits,
    Plan,
    plan_arc,
    plan_line,
    plan_rotate,
    plan_wait,
    trapezoid,
    trapezoid_in,
)
from omnilab.geometry import Pose2D, se2_exp, wrap_angle
from omnilab.robot import Robot

# Slack on limits: relative 1e-9 (period counts are rounded with a 1e-9 slack) plus absolute 1e-9
# (an acceleration is a second difference of positions of metres over T^2 = 2.5e-5 s^2, so float
# rounding of the positions alone is ~1e-11).
TOL = 1e-9

coord = st.floats(-5.0, 5.0, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, st.floats(-math.pi, math.pi, allow_nan=False))
limits_st = st.builds(
    MotionLimits,
    st.floats(0.15, 1.0),
    st.floats(0.1, 2.0),
    st.floats(0.3, 3.0),
    st.floats(0.5, 6.0),
)
periods = st.sampled_from([0.01, 0.02, 0.005])
# Plans run thousands of periods per example: no shrinking, so a failure reports its first
# counter-example in seconds instead of minimising it for minutes.
FEW = settings(max_examples=40, deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate])


def within(value: float, limit: float) -> bool:
    return abs(value) <= limit * (1.0 + TOL) + TOL


# ------------------------------------------------------------------------------------------
# Trapezoid
# ------------------------------------------------------------------------------------------


def check_profile(p: object, v_max: float, a_max: float) -> None:
    """Mean velocity per period within v_max; change between periods (rest before and after)
    within a_max * T; whole periods; ends exactly on the target."""
    from missions.planning import Trapezoid

    assert isinstance(p, Trapezoid)
    n, t = p.n_periods, p.period_s
    assert p.position(0) == 0.0
    assert p.position(n) == p.distance
    velocities = [p.velocity(k) for k in range(-1, n + 1)]  # includes rest at -1 and n
    assert velocities[0] == 0.0 and velocities[-1] == 0.0
    for before, now in itertools.pairwise(velocities):
        assert within(now, v_max)
        assert within((now - before) / t, a_max)
    # Progress never goes backwards.
    sign = math.copysign(1.0, p.distance)
    assert all(sign * v >= -1e-12 for v in velocities)


def test_trapezoid_worked_example() -> None:
    # D = 1 m, v = 0.5 m/s, a = 0.5 m/s^2, T = 10 ms: ramp v/a = 1 s = 100 periods, cruise
    # D/v - v/a = 1 s = 100 periods, n = 300; v' = D / (T (100 + 100)) = 0.5 exactly.
    p = trapezoid(1.0, 0.5, 0.5, 0.01)
    assert (p.n_accel, p.n_cruise, p.n_periods) == (100, 100, 300)
    assert p.duration_s == pytest.approx(3.0)
    assert p.peak_velocity == pytest.approx(0.5)
    assert not p.is_triangular
    assert p.position(100) == pytest.approx(0.25)  # a t^2 / 2 = 0.5 * 1 / 2
    assert p.position(200) == pytest.approx(0.75)
    check_profile(p, 0.5, 0.5)


def test_trapezoid_quantisation_lowers_peak() -> None:
    # D = 1 m, v = 0.45, a = 0.5, T = 10 ms: ramp 0.9 s = 90 periods, cruise 1/0.45 - 0.9 =
    # 1.3222 s -> 133 periods; v' = 1 / (0.01 (90 + 133)) = 0.448430..., below 0.45.
    p = trapezoid(1.0, 0.45, 0.5, 0.01)
    assert (p.n_accel, p.n_cruise) == (90, 133)
    assert p.peak_velocity == pytest.approx(1.0 / 2.23)
    check_profile(p, 0.45, 0.5)


def test_trapezoid_short_move_is_triangular() -> None:
    # D = 0.1 < v^2/a = 0.5: t_acc = sqrt(D/a) = 0.447 s -> 45 periods; v' = 0.1 / 0.45 = 0.2222,
    # a' = v' / 0.45 = 0.4938 <= 0.5.
    p = trapezoid(0.1, 0.5, 0.5, 0.01)
    assert p.is_triangular
    assert (p.n_accel, p.n_cruise, p.n_periods) == (45, 0, 90)
    assert p.peak_velocity == pytest.approx(0.1 / 0.45)
    check_profile(p, 0.5, 0.5)


def test_zero_distance_has_no_periods() -> None:
    p = trapezoid(0.0, 0.5, 0.5, 0.01)
    assert p.n_periods == 0 and p.position(0) == 0.0 and p.velocity(0) == 0.0


def test_negative_distance_is_mirrored() -> None:
    fwd, back = trapezoid(0.7, 0.4, 0.9, 0.01), trapezoid(-0.7, 0.4, 0.9, 0.01)
    assert back.n_periods == fwd.n_periods
    assert all(back.position(k) == -fwd.position(k) for k in range(fwd.n_periods + 1))


@settings(max_examples=150, deadline=None)
@given(
    st.one_of(st.floats(-5.0, 5.0, allow_nan=False), st.floats(-1e-6, 1e-6, allow_nan=False)),
    st.floats(0.1, 3.0),
    st.floats(0.05, 10.0),
    periods,
)
def test_trapezoid_respects_limits_and_ends_on_target(
    d: float, v: float, a: float, t: float
) -> None:
    p = trapezoid(d, v, a, t)
    check_profile(p, v, a)
    short = v * v / a  # below this distance the continuous profile cannot reach v
    if 0.0 < abs(d) < short * (1 - 1e-9):
        # Too short to reach v_max: accelerate then brake, peak below v_max.
        assert p.is_triangular and abs(p.peak_velocity) <= v
    if abs(d) > short * (1 + 1e-6):
        assert not p.is_triangular
    # Never much slower than the continuous profile: each of the three segments grows by < 1 period.
    continuous = (2 * math.sqrt(abs(d) / a)) if abs(d) < v * v / a else (abs(d) / v + v / a)
    assert p.duration_s <= continuous + 3 * t + 1e-9


@settings(max_examples=200, deadline=None)
@given(st.floats(-5.0, 5.0), st.floats(0.05, 2.0), st.floats(0.05, 5.0), st.integers(0, 400))
def test_stretched_trapezoid_fits_exact_count(d: float, v: float, a: float, extra: int) -> None:
    fastest = trapezoid(d, v, a, 0.01)
    n = fastest.n_periods + extra
    assume(n > 0)
    p = trapezoid_in(d, n, v, a, 0.01)
    assert p.n_periods == n
    check_profile(p, v, a)


def test_stretched_trapezoid_refuses_too_few_periods() -> None:
    with pytest.raises(ValueError, match="periods"):
        trapezoid_in(1.0, 10, 0.5, 0.5, 0.01)


# ------------------------------------------------------------------------------------------
# Plans: generic properties
# ------------------------------------------------------------------------------------------


def check_plan(plan: Plan, limits: MotionLimits, *, twist_excess: float = 0.0) -> None:
    """Whole periods, exact ends, summed constant twists reach the end, every limit respected.

    Speeds and accelerations are measured on the planned poses: chord length per period for the
    translation (an arc's chord is never longer than r dtheta, so this is the profile's speed or
    less) and heading change per period for the rotation, with rest before and after.
    """
    n, t = plan.n_periods, plan.period_s
    assert isinstance(n, int) and n >= 0
    assert plan.duration_s == pytest.approx(n * t)
    assert plan.pose_at(0) == plan.start
    assert plan.pose_at(n) == plan.end
    pose = plan.start
    for k in range(n):
        pose = se2_exp(pose, *plan.displacement(k))
    assert close(pose, plan.end, 1e-9)
    assert plan.displacement(n) == (0.0, 0.0, 0.0)

    poses = [plan.pose_at(k) for k in range(n + 1)]
    speed = [0.0] + [math.dist(_xy(a), _xy(b)) / t for a, b in itertools.pairwise(poses)]
    rate = [0.0] + [
        wrap_angle(b.heading_rad - a.heading_rad) / t for a, b in itertools.pairwise(poses)
    ]
    speed.append(0.0)
    rate.append(0.0)
    for k in range(1, len(speed)):
        assert within(speed[k], limits.speed_m_s), f"speed {speed[k]} in period {k - 1}"
        assert within((speed[k] - speed[k - 1]) / t, limits.accel_m_s2), f"accel at {k - 1}"
        assert within(rate[k], limits.turn_rate_rad_s), f"turn rate {rate[k]} in period {k - 1}"
        assert within((rate[k] - rate[k - 1]) / t, limits.turn_accel_rad_s2), f"turn acc {k - 1}"
    # The twist the servo receives: exact for pure lines, rotations and arcs; a goto's constant
    # twist bulges by x / sin x with x = dtheta / 2 over the chord (<= 1 + dtheta^2 / 20 here).
    for k in range(n):
        tw = plan.twist_at(k)
        bulge = 1.0 + twist_excess * (tw.omega_rad_s * t) ** 2
        assert within(math.hypot(tw.vx_m_s, tw.vy_m_s), limits.speed_m_s * bulge)
        assert within(tw.omega_rad_s, limits.turn_rate_rad_s)


def _xy(p: Pose2D) -> tuple[float, float]:
    return (p.x_m, p.y_m)


def close(a: Pose2D, b: Pose2D, tol: float) -> bool:
    return (
        abs(a.x_m - b.x_m) <= tol
        and abs(a.y_m - b.y_m) <= tol
        and abs(wrap_angle(a.heading_rad - b.heading_rad)) <= tol
    )


def perturbed(p: Pose2D) -> Pose2D:
    """A few millimetres and a few milliradians off, as wheel slip would leave it."""
    return Pose2D(p.x_m + 0.003, p.y_m - 0.002, wrap_angle(p.heading_rad + 0.004))


def test_limits_from_robot(robot: Robot) -> None:
    # default.toml: default 0.3 m/s, 0.5 m/s^2, 45 deg/s = pi/4 rad/s, 90 deg/s^2 = pi/2 rad/s^2;
    # max 0.8 m/s, 1.0 m/s^2, 120 deg/s, 360 deg/s^2.
    d = MotionLimits.defaults(robot)
    assert d == MotionLimits(0.3, 0.5, math.pi / 4, math.pi / 2)
    m = MotionLimits.maxima(robot)
    assert m.speed_m_s == 0.8 and m.accel_m_s2 == 1.0
    assert m.turn_rate_rad_s == pytest.approx(2 * math.pi / 3)
    assert m.turn_accel_rad_s2 == pytest.approx(2 * math.pi)
    with pytest.raises(ValueError, match="speed_m_s"):
        MotionLimits(0.0, 1.0, 1.0, 1.0)


@FEW
@given(poses, coord, coord, limits_st, periods)
def test_line(start: Pose2D, gx: float, gy: float, limits: MotionLimits, t: float) -> None:
    plan = plan_line(start, (gx, gy), limits, t)
    check_plan(plan, limits)
    assert plan.kind == "line"
    assert plan.end == Pose2D(gx, gy, wrap_angle(start.heading_rad))
    assert plan.distance_m == pytest.approx(math.hypot(gx - start.x_m, gy - start.y_m))
    # Every pose lies on the segment start -> goal, heading unchanged.
    for k in range(0, plan.n_periods + 1, 7):
        p = plan.pose_at(k)
        cross = (gx - start.x_m) * (p.y_m - start.y_m) - (gy - start.y_m) * (p.x_m - start.x_m)
        assert abs(cross) < 1e-9
        assert abs(wrap_angle(p.heading_rad - start.heading_rad)) < 1e-12


def test_short_line_is_triangular_and_named_in_summary() -> None:
    # 5 cm at 0.3 m/s, 0.5 m/s^2: v^2/a = 0.18 m > 0.05 m, so no cruise.
    limits = MotionLimits(0.3, 0.5, 1.0, 2.0)
    plan = plan_line(Pose2D(0.0, 0.0, 0.0), (0.05, 0.0), limits)
    assert isinstance(plan, LinePlan) and plan.translation.is_triangular
    s = plan.summary()
    assert s["kind"] == "line" and s["n_periods"] == plan.n_periods
    assert s["peak_speed_m_s"] < 0.3 and s["distance_m"] == pytest.approx(0.05)


@FEW
@given(poses, coord, coord, st.floats(-10.0, 10.0), limits_st, periods)
def test_goto_with_heading(
    start: Pose2D, gx: float, gy: float, heading: float, limits: MotionLimits, t: float
) -> None:
    plan = plan_line(start, (gx, gy), limits, t, heading_rad=heading)
    assert isinstance(plan, LinePlan)
    check_plan(plan, limits, twist_excess=1.0 / 20.0)
    assert plan.end == Pose2D(gx, gy, wrap_angle(heading))
    # Both profiles end together; the slower one sets the count.
    turn = wrap_angle(heading - start.heading_rad)  # the short way round
    move = trapezoid(
        math.hypot(gx - start.x_m, gy - start.y_m), limits.speed_m_s, limits.accel_m_s2, t
    )
    spin = trapezoid(turn, limits.turn_rate_rad_s, limits.turn_accel_rad_s2, t)
    assert plan.n_periods == max(move.n_periods, spin.n_periods)
    assert plan.translation.n_periods == plan.rotation.n_periods == plan.n_periods
    assert plan.rotation.distance == pytest.approx(turn)


@FEW
@given(poses, st.floats(-4 * math.pi, 4 * math.pi), limits_st, periods)
def test_rotate(start: Pose2D, delta: float, limits: MotionLimits, t: float) -> None:
    plan = plan_rotate(start, delta, limits, t)
    check_plan(plan, limits)
    assert plan.kind == "rotate" and plan.distance_m == 0.0
    assert all(_xy(plan.pose_at(k)) == _xy(start) for k in range(plan.n_periods + 1))
    # Summed heading increments give the full signed turn, not just its wrapped value.
    total = sum(plan.displacement(k)[2] for k in range(plan.n_periods))
    assert total == pytest.approx(delta, abs=1e-9)


def test_wait_whole_periods() -> None:
    # 1.234 s at 10 ms -> ceil(123.4) = 124 periods, all standing still.
    plan = plan_wait(Pose2D(1.0, 2.0, 0.5), 1.234, 0.01)
    assert plan.n_periods == 124 and plan.end == plan.start
    assert all(plan.displacement(k) == (0.0, 0.0, 0.0) for k in range(124))
    assert plan_wait(Pose2D(0.0, 0.0, 0.0), 0.0).n_periods == 0


# ------------------------------------------------------------------------------------------
# Arcs against PAPER.md section 6
# ------------------------------------------------------------------------------------------

arc_offsets = st.tuples(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8)).filter(
    lambda o: math.hypot(*o) > 0.05
)
sweeps = st.floats(-2 * math.pi, 2 * math.pi).filter(lambda s: abs(s) > 1e-3)


def to_world(start: Pose2D, bx: float, by: float) -> tuple[float, float]:
    """A point given in the start body frame (paper: body = world at t = 0) in the world frame."""
    c, s = math.cos(start.heading_rad), math.sin(start.heading_rad)
    return (start.x_m + c * bx - s * by, start.y_m + s * bx + c * by)


def check_arc_geometry(
    plan: ArcPlan, start: Pose2D, offset: tuple[float, float], sweep: float
) -> None:
    cx, cy = start.x_m + offset[0], start.y_m + offset[1]
    r = math.hypot(*offset)
    assert plan.center == pytest.approx((cx, cy))
    assert plan.radius_m == pytest.approx(r)
    assert plan.distance_m == pytest.approx(r * abs(sweep))
    # Every pose on the circle; the swept angle, summed period by period, is the sweep.
    swept = 0.0
    prev = math.atan2(start.y_m - cy, start.x_m - cx)
    for k in range(plan.n_periods + 1):
        p = plan.pose_at(k)
        assert math.hypot(p.x_m - cx, p.y_m - cy) == pytest.approx(r, abs=1e-9)
        here = math.atan2(p.y_m - cy, p.x_m - cx)
        swept += wrap_angle(here - prev)
        prev = here
    assert swept == pytest.approx(sweep, abs=1e-9)


def tangent(start_angle: float, sweep: float) -> tuple[float, float]:
    """Unit direction of travel at polar angle `start_angle` about the centre, CCW if sweep > 0."""
    s = math.copysign(1.0, sweep)
    return (-s * math.sin(start_angle), s * math.cos(start_angle))


def rotated(v: tuple[float, float], a: float) -> tuple[float, float]:
    return (math.cos(a) * v[0] - math.sin(a) * v[1], math.sin(a) * v[0] + math.cos(a) * v[1])


def unit(v: tuple[float, float]) -> tuple[float, float]:
    n = math.hypot(*v)
    return (v[0] / n, v[1] / n)


@FEW
@given(poses, arc_offsets, sweeps, limits_st, periods)
def test_translation_arc_matches_paper(
    start: Pose2D, offset: tuple[float, float], sweep: float, limits: MotionLimits, t: float
) -> None:
    plan = plan_arc(start, offset, sweep, limits, t, rotate=False)
    assert isinstance(plan, ArcPlan)
    check_plan(plan, limits)
    check_arc_geometry(plan, start, offset, sweep)
    # Paper, body frame = world frame at t = 0, V > 0 clockwise:
    #   X(t) = r (cos a - cos(Vt/r - a)),  Y(t) = r (sin(Vt/r - a) + sin a),
    #   centre (r cos a, r sin a)
    # with a the direction of the centre from the start. Mapping to REP-103: the paper's swept
    # angle Vt/r is clockwise, ours theta is counter-clockwise, so Vt/r = -theta(k).
    body_offset = rotated(offset, -start.heading_rad)
    r = math.hypot(*body_offset)
    a = math.atan2(body_offset[1], body_offset[0]) % (2 * math.pi)  # paper: alpha in [0, 2 pi)
    assert to_world(start, r * math.cos(a), r * math.sin(a)) == pytest.approx(plan.center)
    for k in range(plan.n_periods + 1):
        psi = -plan.progress.position(k)  # Vt/r
        x = r * (math.cos(a) - math.cos(psi - a))
        y = r * (math.sin(psi - a) + math.sin(a))
        p = plan.pose_at(k)
        wx, wy = to_world(start, x, y)
        assert abs(p.x_m - wx) < 1e-9 and abs(p.y_m - wy) < 1e-9
        assert abs(wrap_angle(p.heading_rad - start.heading_rad)) < 1e-12  # phi' = 0
    # Start / end tangent: the paper's velocity direction (vx, vy) = sign(V) (sin(Vt/r - a),
    # cos(Vt/r - a)) with sign(V) = -sign(theta). A chord over a period points along the tangent at
    # the period's middle, i.e. the start tangent turned by half the first step.
    sign_v = -math.copysign(1.0, sweep)
    psi_end = -sweep
    start_dir = rotated((sign_v * math.sin(-a), sign_v * math.cos(-a)), start.heading_rad)
    end_dir = rotated(
        (sign_v * math.sin(psi_end - a), sign_v * math.cos(psi_end - a)), start.heading_rad
    )
    n = plan.n_periods
    first = rotated(_chord(plan, 0), -plan.progress.position(1) / 2)
    last = rotated(_chord(plan, n - 1), (sweep - plan.progress.position(n - 1)) / 2)
    assert unit(first) == pytest.approx(start_dir, abs=1e-9)
    assert unit(last) == pytest.approx(end_dir, abs=1e-9)
    beta0 = math.atan2(-offset[1], -offset[0])  # start seen from the centre
    assert start_dir == pytest.approx(tangent(beta0, sweep), abs=1e-9)


def _chord(plan: Plan, k: int) -> tuple[float, float]:
    a, b = plan.pose_at(k), plan.pose_at(k + 1)
    return (b.x_m - a.x_m, b.y_m - a.y_m)


@FEW
@given(poses, arc_offsets, sweeps, limits_st, periods)
def test_rotating_arc_matches_paper(
    start: Pose2D, offset: tuple[float, float], sweep: float, limits: MotionLimits, t: float
) -> None:
    plan = plan_arc(start, offset, sweep, limits, t, rotate=True)
    assert isinstance(plan, ArcPlan)
    check_plan(plan, limits)
    check_arc_geometry(plan, start, offset, sweep)
    # Paper (lambda = phi' > 0 clockwise, Vx, Vy constant in the body frame):
    #   X = (Vx sin(l t) + Vy (1 - cos(l t))) / l,  Y = (Vy sin(l t) - Vx (1 - cos(l t))) / l
    #   centre (-r Vy / V, r Vx / V), |V| = |l| r.
    # Mapping: l t = -theta(k) (clockwise vs CCW); pick omega = sign(theta) (any scale: only
    # Vx / l, Vy / l enter), so l = -omega; a CCW turn about the body-frame centre c moves the
    # start point with body velocity omega x (-c) = omega (c_y, -c_x). V = omega r (CCW positive)
    # makes the printed centre hold.
    c_x, c_y = rotated(offset, -start.heading_rad)
    r = math.hypot(c_x, c_y)
    omega = math.copysign(1.0, sweep)
    lam = -omega
    vx, vy = omega * c_y, -omega * c_x
    v = omega * r
    assert math.hypot(vx, vy) == pytest.approx(abs(lam) * r)
    assert to_world(start, -r * vy / v, r * vx / v) == pytest.approx(plan.center)
    for k in range(plan.n_periods + 1):
        lt = -plan.progress.position(k)
        x = (vx * math.sin(lt) + vy * (1 - math.cos(lt))) / lam
        y = (vy * math.sin(lt) - vx * (1 - math.cos(lt))) / lam
        p = plan.pose_at(k)
        wx, wy = to_world(start, x, y)
        assert abs(p.x_m - wx) < 1e-9 and abs(p.y_m - wy) < 1e-9
        # The body turns with the sweep: heading = start - l t.
        assert abs(wrap_angle(p.heading_rad - (start.heading_rad - lt))) < 1e-9
    # Body-frame velocity direction is constant: every period's twist points along (vx, vy).
    for k in range(0, plan.n_periods, 5):
        tw = plan.twist_at(k)
        assert unit((tw.vx_m_s, tw.vy_m_s)) == pytest.approx(unit((vx, vy)), abs=1e-9)

    # Start and end tangents: the paper's world velocity (V1, V2) at l t = 0 and at the end. A
    # constant twist whose pose change is a rotation about the centre follows that circle
    # exactly, so its world velocity at the start (end) of a period is the tangent there.
    def world_dir(k: int, at: Pose2D) -> tuple[float, float]:
        tw = plan.twist_at(k)
        return unit(rotated((tw.vx_m_s, tw.vy_m_s), at.heading_rad))

    lt_end = -sweep
    v1, v2 = (
        vx * math.cos(lt_end) + vy * math.sin(lt_end),
        vy * math.cos(lt_end) - vx * math.sin(lt_end),
    )
    start_dir = unit(rotated((vx, vy), start.heading_rad))
    assert world_dir(0, plan.pose_at(0)) == pytest.approx(start_dir, abs=1e-9)
    assert world_dir(plan.n_periods - 1, plan.end) == pytest.approx(
        unit(rotated((v1, v2), start.heading_rad)), abs=1e-9
    )
    assert start_dir == pytest.approx(tangent(math.atan2(-offset[1], -offset[0]), sweep), abs=1e-9)


def test_arc_speed_and_turn_limits() -> None:
    # r = 0.5 m, limits 0.3 m/s and 0.5 m/s^2 -> theta' <= 0.6 rad/s, theta'' <= 1 rad/s^2. With
    # rotation also theta' = phi' <= 0.4 rad/s and theta'' <= 0.3 rad/s^2: the turn limits rule.
    limits = MotionLimits(0.3, 0.5, 0.4, 0.3)
    start = Pose2D(0.0, 0.0, 0.0)
    still = plan_arc(start, (0.0, 0.5), math.pi, limits)
    turning = plan_arc(start, (0.0, 0.5), math.pi, limits, rotate=True)
    assert isinstance(still, ArcPlan) and isinstance(turning, ArcPlan)
    assert still.progress == trapezoid(math.pi, 0.6, 1.0, 0.01)
    assert turning.progress == trapezoid(math.pi, 0.4, 0.3, 0.01)
    assert turning.peak_turn_rate_rad_s <= 0.4 and still.peak_turn_rate_rad_s == 0.0
    # Quarter turn CCW about (0, 0.5) from the origin ends at (0.5, 0.5); a half turn at (0, 1).
    quarter = plan_arc(start, (0.0, 0.5), math.pi / 2, limits)
    assert quarter.end.x_m == pytest.approx(0.5) and quarter.end.y_m == pytest.approx(0.5)
    assert still.end.x_m == pytest.approx(0.0, abs=1e-12) and still.end.y_m == pytest.approx(1.0)
    assert turning.end.heading_rad == pytest.approx(math.pi)


# ------------------------------------------------------------------------------------------
# Replanning from the middle of a path
# ------------------------------------------------------------------------------------------

LIMITS = MotionLimits(0.3, 0.5, math.pi / 4, math.pi / 2)
START = Pose2D(0.2, -0.1, 0.3)

PLANS = {
    "line": lambda: plan_line(START, (1.5, 0.8), LIMITS),
    "goto": lambda: plan_line(START, (-0.4, 1.1), LIMITS, heading_rad=-2.5),
    "rotate": lambda: plan_rotate(START, 1.7, LIMITS),
    "rotate_3pi": lambda: plan_rotate(START, -3 * math.pi, LIMITS),
    "arc": lambda: plan_arc(START, (0.3, 0.4), 2.5, LIMITS),
    "arc_rotate": lambda: plan_arc(START, (-0.5, 0.1), -4.0, LIMITS, rotate=True),
    "circle": lambda: plan_arc(START, (0.0, 0.6), 2 * math.pi, LIMITS),
}


@pytest.mark.parametrize("name", sorted(PLANS))
def test_replan_from_mid_path_reaches_same_end(name: str) -> None:
    plan = PLANS[name]()
    half = plan.n_periods // 2
    here = perturbed(plan.pose_at(half))
    rest = plan.replan(here, k=half)
    assert rest.kind == plan.kind
    assert rest.start == here and rest.end == plan.end
    check_plan(rest, LIMITS, twist_excess=1.0 / 20.0)
    # It still has about half of the motion to do (not a shortcut across a whole turn).
    assert rest.duration_s > 0.3 * plan.duration_s
    assert rest.duration_s < 0.9 * plan.duration_s


def test_replan_arc_stays_near_the_circle() -> None:
    plan = PLANS["arc"]()
    assert isinstance(plan, ArcPlan)
    half = plan.n_periods // 2
    rest = plan.replan(perturbed(plan.pose_at(half)))  # no k: found from the nearest pose
    assert isinstance(rest, ArcPlan) and rest.center == plan.center
    r = plan.radius_m
    for k in range(rest.n_periods + 1):
        p = rest.pose_at(k)
        assert abs(math.hypot(p.x_m - plan.center[0], p.y_m - plan.center[1]) - r) < 0.004


def test_interpolator_replans_the_remainder_of_a_multi_turn() -> None:
    # Rotating -3 pi, paused at half-way (-1.5 pi done): the remainder is -1.5 pi, not the short
    # way (+0.5 pi). The interpolator knows how many periods ran and passes that on.
    plan = plan_rotate(START, -3 * math.pi, LIMITS)
    interp = Interpolator(plan)
    for _ in range(plan.n_periods // 2):
        interp.next_displacement()
    interp.replan(perturbed(interp.pose_expected or START))
    assert interp.plan is not None and interp.k == 0
    turned = 0.0
    while not interp.done:
        turned += interp.next_displacement()[2]
    assert turned == pytest.approx(-1.5 * math.pi - 0.004, abs=1e-9)


def test_interpolator_walks_the_plan_then_idles() -> None:
    plan = plan_arc(START, (0.3, 0.4), 1.0, LIMITS, rotate=True)
    interp = Interpolator()
    assert interp.done and interp.next_displacement() == (0.0, 0.0, 0.0)
    interp.start(plan)
    pose = START
    while not interp.done:
        assert interp.pose_expected == plan.pose_at(interp.k)
        pose = se2_exp(pose, *interp.next_displacement())
    assert interp.k == plan.n_periods
    assert close(pose, plan.end, 1e-9)
    assert interp.next_displacement() == (0.0, 0.0, 0.0)
