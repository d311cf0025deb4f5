"""Motion planning (paper module d) and interpolation (paper module h).

Every motion is a trapezoidal profile of one progress variable (distance along a line, heading of
a rotation, swept angle of an arc), quantised to whole interpolation periods and ending exactly on
the target. A `Plan` turns progress into poses; the interpolator hands the servo, each period, the
constant body twist that carries the robot from one planned pose to the next (se2_log), so the
servo and odometer move along exactly the same poses the planner drew.

Convention (REP-103): world frame right-handed, angles and sweeps counter-clockwise positive.
The paper's section 6 uses clockwise-positive V and lambda; the mapping is written in `plan_arc`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from omnilab.geometry import Pose2D, Twist, se2_log, wrap_angle

DEFAULT_PERIOD_S = 0.010  # paper: kinematics interpolates every 10 ms

# Slack when turning a time into a period count: 0.3 / 0.5 / 0.01 is 59.999999999999993 in floating
# point and must count as 60 periods, not 61. The limits then hold to ~1e-11 relative.
_COUNT_SLACK = 1e-9


def _periods(time_s: float, period_s: float) -> int:
    """Whole periods needed to cover `time_s` (ceil, forgiving float noise)."""
    return max(0, math.ceil(time_s / period_s - _COUNT_SLACK))


@dataclass(frozen=True)
class MotionLimits:
    """Speed and acceleration bounds a plan respects, translation and rotation separately."""

    speed_m_s: float
    accel_m_s2: float
    turn_rate_rad_s: float
    turn_accel_rad_s2: float

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "accel_m_s2", "turn_rate_rad_s", "turn_accel_rad_s2"):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"MotionLimits.{name} must be positive and finite, got {value}")

    @staticmethod
    def defaults(robot: Any) -> MotionLimits:
        """The robot's default_* limits: what a task uses unless it says otherwise."""
        lim = robot.limits
        return MotionLimits(
            lim.default_speed_m_s,
            lim.default_accel_m_s2,
            math.radians(lim.default_turn_rate_deg_s),
            math.radians(lim.default_turn_accel_deg_s2),
        )

    @staticmethod
    def maxima(robot: Any) -> MotionLimits:
        """The robot's max_* limits: the ceiling no setting may exceed."""
        lim = robot.limits
        return MotionLimits(
            lim.max_speed_m_s,
            lim.max_accel_m_s2,
            math.radians(lim.max_turn_rate_deg_s),
            math.radians(lim.max_turn_accel_deg_s2),
        )


# --------------------------------------------------------------------------------------------
# Trapezoidal profile
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trapezoid:
    """A symmetric trapezoidal profile of a progress variable, in whole periods.

    Accelerate for `n_accel` periods, cruise for `n_cruise`, decelerate for `n_accel`. Period k
    runs from k*T to (k+1)*T; `position(k)` is the progress after k periods, `velocity(k)` the
    mean velocity during period k. Negative distances are the mirror image.
    """

    distance: float  # signed target [m or rad]
    period_s: float
    n_accel: int
    n_cruise: int
    peak_velocity: float  # signed [m/s or rad/s]

    @property
    def n_periods(self) -> int:
        return 2 * self.n_accel + self.n_cruise

    @property
    def duration_s(self) -> float:
        return self.n_periods * self.period_s

    @property
    def is_triangular(self) -> bool:
        """The move is too short to cruise: accelerate, then decelerate at once."""
        return self.n_accel > 0 and self.n_cruise == 0

    @property
    def acceleration(self) -> float:
        """Magnitude of the ramp acceleration [m/s^2 or rad/s^2]."""
        if self.n_accel == 0:
            return 0.0
        return abs(self.peak_velocity) / (self.n_accel * self.period_s)

    def position(self, k: int) -> float:
        """Progress after k periods; exactly 0 at k=0 and exactly `distance` at k=n."""
        n = self.n_periods
        if k <= 0 or n == 0:
            return 0.0
        if k >= n:
            return self.distance
        t = k * self.period_s
        t_acc = self.n_accel * self.period_s
        v = self.peak_velocity
        a = v / t_acc if self.n_accel else 0.0
        if k <= self.n_accel:
            return 0.5 * a * t * t
        if k <= self.n_accel + self.n_cruise:
            return 0.5 * v * t_acc + v * (t - t_acc)
        t_left = (n - k) * self.period_s  # mirror of the ramp up, measured back from the end
        return self.distance - 0.5 * a * t_left * t_left

    def velocity(self, k: int) -> float:
        """Mean velocity during period k (0 outside 0..n-1)."""
        if k < 0 or k >= self.n_periods:
            return 0.0
        return (self.position(k + 1) - self.position(k)) / self.period_s


def trapezoid(distance: float, v_max: float, a_max: float, period_s: float) -> Trapezoid:
    """The fastest quantised trapezoid covering `distance` within |v| <= v_max and |a| <= a_max.

    Continuous profile first (ramp v/a, cruise D/v - v/a; triangular with peak sqrt(D a) when D is
    below v^2/a), then each segment is rounded UP to whole periods and the peak velocity scaled
    down so the area is exactly D: v' = D / (T (n_acc + n_cruise)). Because the quantised segments
    are no shorter than the continuous ones, v' <= v_max and v'/(n_acc T) <= a_max.
    """
    _check_positive(v_max=v_max, a_max=a_max, period_s=period_s)
    d = abs(distance)
    if d == 0.0:
        return Trapezoid(distance, period_s, 0, 0, 0.0)
    if d >= v_max * v_max / a_max:
        n_acc = _periods(v_max / a_max, period_s)
        n_cruise = _periods(d / v_max - v_max / a_max, period_s)
    else:
        n_acc = _periods(math.sqrt(d / a_max), period_s)
        n_cruise = 0
    n_acc = max(n_acc, 1)
    return _shape(distance, period_s, n_acc, n_cruise)


def trapezoid_in(
    distance: float, n_periods: int, v_max: float, a_max: float, period_s: float
) -> Trapezoid:
    """A trapezoid covering `distance` in exactly `n_periods`, within the limits.

    Used to stretch the quicker of two synchronised profiles (translation and rotation of a goto).
    Among the ramp lengths that keep |v| <= v_max, take the longest (up to n/2): it needs the
    least acceleration. Raises ValueError if `n_periods` is shorter than the fastest profile.
    """
    _check_positive(v_max=v_max, a_max=a_max, period_s=period_s)
    fastest = trapezoid(distance, v_max, a_max, period_s)
    if n_periods < fastest.n_periods:
        raise ValueError(
            f"{distance} cannot be covered in {n_periods} periods (needs {fastest.n_periods})"
        )
    if distance == 0.0:
        return Trapezoid(0.0, period_s, 0, n_periods, 0.0)
    # v' = D / (T (n - n_acc)) <= v_max  <=>  n_acc <= n - D / (v_max T)
    n_acc = min(n_periods // 2, math.floor(n_periods - abs(distance) / (v_max * period_s) + 1e-9))
    # The fastest profile's ramp satisfies both limits at n >= its own n, and a longer ramp (up to
    # n/2) only lowers the acceleration, so n_acc >= fastest.n_accel always holds.
    n_acc = max(n_acc, fastest.n_accel)
    return _shape(distance, period_s, n_acc, n_periods - 2 * n_acc)


def _shape(distance: float, period_s: float, n_acc: int, n_cruise: int) -> Trapezoid:
    peak = distance / (period_s * (n_acc + n_cruise))
    return Trapezoid(distance, period_s, n_acc, n_cruise, peak)


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (value > 0.0 and math.isfinite(value)):
            raise ValueError(f"{name} must be positive and finite, got {value}")


# --------------------------------------------------------------------------------------------
# Plans
# --------------------------------------------------------------------------------------------


class Plan(ABC):
    """One planned motion: poses at whole periods from `start` (k=0) to `end` (k=n_periods).

    Concrete plans only say where the robot is after k periods; the per-period displacement and
    twist follow from consecutive poses, so every plan ends exactly where it says it does.
    """

    kind: str = "plan"

    def __init__(self, start: Pose2D, end: Pose2D, period_s: float, n_periods: int) -> None:
        self.start = start
        self.end = end
        self.period_s = period_s
        self.n_periods = n_periods

    @property
    def duration_s(self) -> float:
        return self.n_periods * self.period_s

    @property
    @abstractmethod
    def distance_m(self) -> float:
        """Path length [m]."""

    @property
    @abstractmethod
    def peak_speed_m_s(self) -> float:
        """Highest linear speed of the profile [m/s]."""

    @property
    @abstractmethod
    def peak_turn_rate_rad_s(self) -> float:
        """Highest |yaw rate| of the profile [rad/s]."""

    @abstractmethod
    def _pose(self, k: int) -> Pose2D:
        """The pose after k periods for 0 < k < n (the ends are handled by `pose_at`)."""

    @abstractmethod
    def replan(
        self, current: Pose2D, limits: MotionLimits | None = None, *, k: int | None = None
    ) -> Plan:
        """The rest of this motion planned afresh from `current`, starting at rest.

        `k` (periods already executed) resolves whole turns for rotations and arcs; without it the
        remaining turn is the one nearest to what the plan still had to do at its nearest pose.
        """

    def pose_at(self, k: int) -> Pose2D:
        """World pose after k periods; clamped to start / end outside 0..n; end exactly at n."""
        if k >= self.n_periods:
            return self.end
        if k <= 0:
            return self.start
        return self._pose(k)

    def displacement(self, k: int) -> tuple[float, float, float]:
        """Body-frame constant-twist displacement of period k (zeros outside the plan)."""
        if k < 0 or k >= self.n_periods:
            return (0.0, 0.0, 0.0)
        return se2_log(self.pose_at(k), self.pose_at(k + 1))

    def twist_at(self, k: int) -> Twist:
        """The constant body twist during period k."""
        dx, dy, dtheta = self.displacement(k)
        return Twist(dx / self.period_s, dy / self.period_s, dtheta / self.period_s)

    def summary(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "duration_s": self.duration_s,
            "distance_m": self.distance_m,
            "peak_speed_m_s": self.peak_speed_m_s,
            "peak_turn_rate_rad_s": self.peak_turn_rate_rad_s,
            "n_periods": self.n_periods,
        }

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.summary()}>"


class LinePlan(Plan):
    """Straight line, turning by `turn_rad` on the way (goto X Y HEADING; 0 for a plain line).

    Translation and rotation are two trapezoids with the same period count: the slower sets it
    and the other is stretched (`trapezoid_in`). Between two planned poses the servo follows a
    constant twist, i.e. a tiny arc when both move: its speed exceeds the chord speed by a factor
    of about 1 + dtheta^2 / 24 per period (2e-5 at 120 deg/s); the profiles themselves hold.
    """

    def __init__(
        self,
        start: Pose2D,
        goal_xy: tuple[float, float],
        end_heading_rad: float,
        turn_rad: float,
        limits: MotionLimits,
        period_s: float,
        kind: str = "line",
    ) -> None:
        self.kind = kind
        self.goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
        self.turn_rad = float(turn_rad)
        self.limits = limits
        dx, dy = self.goal_xy[0] - start.x_m, self.goal_xy[1] - start.y_m
        length = math.hypot(dx, dy)
        self.direction = (dx / length, dy / length) if length > 0.0 else (0.0, 0.0)
        v, a = limits.speed_m_s, limits.accel_m_s2
        w, dw = limits.turn_rate_rad_s, limits.turn_accel_rad_s2
        move = trapezoid(length, v, a, period_s)
        spin = trapezoid(self.turn_rad, w, dw, period_s)
        n = max(move.n_periods, spin.n_periods)
        self.translation = move if move.n_periods == n else trapezoid_in(length, n, v, a, period_s)
        self.rotation = spin if spin.n_periods == n else trapezoid_in(turn_rad, n, w, dw, period_s)
        end = Pose2D(self.goal_xy[0], self.goal_xy[1], wrap_angle(end_heading_rad))
        super().__init__(start, end, period_s, n)

    @property
    def distance_m(self) -> float:
        return abs(self.translation.distance)

    @property
    def peak_speed_m_s(self) -> float:
        return abs(self.translation.peak_velocity)

    @property
    def peak_turn_rate_rad_s(self) -> float:
        return abs(self.rotation.peak_velocity)

    def _pose(self, k: int) -> Pose2D:
        s = self.translation.position(k)
        return Pose2D(
            self.start.x_m + self.direction[0] * s,
            self.start.y_m + self.direction[1] * s,
            wrap_angle(self.start.heading_rad + self.rotation.position(k)),
        )

    def replan(
        self, current: Pose2D, limits: MotionLimits | None = None, *, k: int | None = None
    ) -> Plan:
        expected = self.turn_rad - self.rotation.position(k or 0)
        turn = _nearest_turn(wrap_angle(self.end.heading_rad - current.heading_rad), expected)
        return LinePlan(
            current,
            self.goal_xy,
            self.end.heading_rad,
            turn,
            limits or self.limits,
            self.period_s,
            self.kind,
        )


class RotatePlan(Plan):
    """Rotation in place by a signed angle (may exceed a full turn)."""

    kind = "rotate"

    def __init__(
        self, start: Pose2D, delta_rad: float, limits: MotionLimits, period_s: float
    ) -> None:
        self.delta_rad = float(delta_rad)
        self.limits = limits
        self.rotation = trapezoid(
            self.delta_rad, limits.turn_rate_rad_s, limits.turn_accel_rad_s2, period_s
        )
        end = Pose2D(start.x_m, start.y_m, wrap_angle(start.heading_rad + self.delta_rad))
        super().__init__(start, end, period_s, self.rotation.n_periods)

    @property
    def distance_m(self) -> float:
        return 0.0

    @property
    def peak_speed_m_s(self) -> float:
        return 0.0

    @property
    def peak_turn_rate_rad_s(self) -> float:
        return abs(self.rotation.peak_velocity)

    def _pose(self, k: int) -> Pose2D:
        return Pose2D(
            self.start.x_m,
            self.start.y_m,
            wrap_angle(self.start.heading_rad + self.rotation.position(k)),
        )

    def replan(
        self, current: Pose2D, limits: MotionLimits | None = None, *, k: int | None = None
    ) -> Plan:
        if k is None:
            k = self._nearest_k(current)
        expected = self.delta_rad - self.rotation.position(k)
        remaining = _nearest_turn(wrap_angle(self.end.heading_rad - current.heading_rad), expected)
        # Slip may have moved the robot a little: a displaced rotation goes back to the same spot
        # while it turns (a goto), so the remainder ends on the same pose.
        lim = limits or self.limits
        if (current.x_m, current.y_m) != (self.end.x_m, self.end.y_m):
            xy = (self.end.x_m, self.end.y_m)
            return LinePlan(
                current, xy, self.end.heading_rad, remaining, lim, self.period_s, "rotate"
            )
        return RotatePlan(current, remaining, lim, self.period_s)

    def _nearest_k(self, current: Pose2D) -> int:
        return min(
            range(self.n_periods + 1),
            key=lambda j: abs(wrap_angle(self.pose_at(j).heading_rad - current.heading_rad)),
        )


class ArcPlan(Plan):
    """An arc about a fixed centre, heading fixed (translation only) or turning with the sweep.

    General form, so a replan from a slightly displaced pose still ends exactly on the same pose:
    the radius blends linearly (in swept angle) from the start radius to the end radius, and the
    heading picks up any residual linearly too. A fresh plan has equal radii: an exact circle.
    """

    kind = "arc"

    def __init__(
        self,
        start: Pose2D,
        center: tuple[float, float],
        sweep_rad: float,
        end: Pose2D | None,
        rotate: bool,
        limits: MotionLimits,
        period_s: float,
    ) -> None:
        self.center = (float(center[0]), float(center[1]))
        self.sweep_rad = float(sweep_rad)
        self.rotate = rotate
        self.limits = limits
        cx, cy = self.center
        self.start_radius_m = math.hypot(start.x_m - cx, start.y_m - cy)
        if self.start_radius_m == 0.0:
            raise ValueError("arc centre coincides with the start point (radius 0)")
        self.start_angle_rad = math.atan2(start.y_m - cy, start.x_m - cx)
        natural_heading = start.heading_rad + (self.sweep_rad if rotate else 0.0)
        if end is None:
            end_angle = self.start_angle_rad + self.sweep_rad
            r = self.start_radius_m
            end = Pose2D(
                cx + r * math.cos(end_angle),
                cy + r * math.sin(end_angle),
                wrap_angle(natural_heading),
            )
        self.end_radius_m = math.hypot(end.x_m - cx, end.y_m - cy)
        self.heading_residual_rad = wrap_angle(end.heading_rad - natural_heading)

        # Progress theta: path speed = |theta'| sqrt(rho^2 + (drho/dtheta)^2) <= |theta'| r_eff.
        sweep = abs(self.sweep_rad)
        drho = (self.end_radius_m - self.start_radius_m) / sweep if sweep > 0.0 else 0.0
        self._r_eff = math.hypot(max(self.start_radius_m, self.end_radius_m), drho)
        v_max = limits.speed_m_s / self._r_eff
        a_max = limits.accel_m_s2 / self._r_eff
        # Heading rate = theta' (1 + residual / sweep) when rotating, residual / sweep otherwise.
        self._turn_gain = (1.0 if rotate else 0.0) + (
            abs(self.heading_residual_rad) / sweep if sweep > 0.0 else 0.0
        )
        if self._turn_gain > 0.0:
            v_max = min(v_max, limits.turn_rate_rad_s / self._turn_gain)
            a_max = min(a_max, limits.turn_accel_rad_s2 / self._turn_gain)
        self.progress = trapezoid(self.sweep_rad, v_max, a_max, period_s)
        super().__init__(start, end, period_s, self.progress.n_periods)

    @property
    def radius_m(self) -> float:
        return self.start_radius_m

    @property
    def distance_m(self) -> float:
        # Exact for a circle; mean radius times sweep for the (millimetre) blended remainder.
        return 0.5 * (self.start_radius_m + self.end_radius_m) * abs(self.sweep_rad)

    @property
    def peak_speed_m_s(self) -> float:
        return abs(self.progress.peak_velocity) * self._r_eff

    @property
    def peak_turn_rate_rad_s(self) -> float:
        return abs(self.progress.peak_velocity) * self._turn_gain

    def _pose(self, k: int) -> Pose2D:
        theta = self.progress.position(k)
        f = theta / self.sweep_rad  # fraction swept, 0..1
        rho = self.start_radius_m + (self.end_radius_m - self.start_radius_m) * f
        angle = self.start_angle_rad + theta
        heading = self.start.heading_rad + (theta if self.rotate else 0.0)
        heading += self.heading_residual_rad * f
        return Pose2D(
            self.center[0] + rho * math.cos(angle),
            self.center[1] + rho * math.sin(angle),
            wrap_angle(heading),
        )

    def replan(
        self, current: Pose2D, limits: MotionLimits | None = None, *, k: int | None = None
    ) -> Plan:
        if k is None:
            k = self._nearest_k(current)
        expected = self.sweep_rad - self.progress.position(k)
        cx, cy = self.center
        end_angle = math.atan2(self.end.y_m - cy, self.end.x_m - cx)
        here = math.atan2(current.y_m - cy, current.x_m - cx)
        remaining = _nearest_turn(wrap_angle(end_angle - here), expected)
        lim = limits or self.limits
        if remaining == 0.0 or math.hypot(current.x_m - cx, current.y_m - cy) == 0.0:
            xy = (self.end.x_m, self.end.y_m)
            turn = wrap_angle(self.end.heading_rad - current.heading_rad)
            return LinePlan(current, xy, self.end.heading_rad, turn, lim, self.period_s, "arc")
        return ArcPlan(current, self.center, remaining, self.end, self.rotate, lim, self.period_s)

    def _nearest_k(self, current: Pose2D) -> int:
        def gap(j: int) -> float:
            p = self.pose_at(j)
            return math.hypot(p.x_m - current.x_m, p.y_m - current.y_m)

        return min(range(self.n_periods + 1), key=gap)


class WaitPlan(Plan):
    """Stand still for whole periods (the `wait` task)."""

    kind = "wait"

    def __init__(self, start: Pose2D, seconds: float, period_s: float) -> None:
        self.seconds = seconds
        super().__init__(start, start, period_s, _periods(max(0.0, seconds), period_s))

    @property
    def distance_m(self) -> float:
        return 0.0

    @property
    def peak_speed_m_s(self) -> float:
        return 0.0

    @property
    def peak_turn_rate_rad_s(self) -> float:
        return 0.0

    def _pose(self, k: int) -> Pose2D:
        return self.start

    def replan(
        self, current: Pose2D, limits: MotionLimits | None = None, *, k: int | None = None
    ) -> Plan:
        left = self.seconds - (k or 0) * self.period_s
        return WaitPlan(current, max(0.0, left), self.period_s)


def _nearest_turn(wrapped: float, expected: float) -> float:
    """wrapped + 2 pi m, with m chosen so the result is nearest to `expected`."""
    return wrapped + 2.0 * math.pi * round((expected - wrapped) / (2.0 * math.pi))


# --------------------------------------------------------------------------------------------
# Planners
# --------------------------------------------------------------------------------------------


def plan_line(
    start: Pose2D,
    goal_xy: tuple[float, float],
    limits: MotionLimits,
    period_s: float = DEFAULT_PERIOD_S,
    heading_rad: float | None = None,
) -> Plan:
    """Straight line to `goal_xy`; with `heading_rad`, turn to it on the way (goto X Y HEADING)."""
    _check_positive(period_s=period_s)
    if heading_rad is None:
        return LinePlan(start, goal_xy, start.heading_rad, 0.0, limits, period_s)
    turn = wrap_angle(heading_rad - start.heading_rad)
    return LinePlan(start, goal_xy, heading_rad, turn, limits, period_s)


def plan_rotate(
    start: Pose2D, delta_rad: float, limits: MotionLimits, period_s: float = DEFAULT_PERIOD_S
) -> Plan:
    """Rotation in place by `delta_rad` (signed, counter-clockwise positive, any size)."""
    _check_positive(period_s=period_s)
    return RotatePlan(start, delta_rad, limits, period_s)


def plan_arc(
    start: Pose2D,
    center_offset_m: tuple[float, float],
    sweep_rad: float,
    limits: MotionLimits,
    period_s: float = DEFAULT_PERIOD_S,
    rotate: bool = False,
) -> Plan:
    """Arc about centre = start + offset (world frame), sweeping `sweep_rad` (CCW positive).

    rotate=False: the paper's translation-only arc (phi' = 0): heading constant, the body-frame
    velocity direction turns. rotate=True: the paper's arc with self-rotation: heading turns with
    the sweep, so the body-frame velocity direction is constant (only its size follows the profile).

    Progress is the swept angle theta, planned as a trapezoid; V = theta' r is kept within
    speed_m_s and its tangential rate within accel_m_s2 (and theta' = phi' within the turn limits
    when rotate=True). Centripetal acceleration V^2 / r is not limited here.

    Mapping to the paper's section 6 (clockwise-positive V and lambda, body = world at t = 0):
    - translation arc: V t / r = -theta(t); alpha = direction of the centre from the start in the
      start body frame; X = r (cos alpha - cos(theta + alpha)),
      Y = r (sin alpha - sin(theta + alpha)).
    - rotation arc: lambda t = -theta(t) (lambda = -omega), Vx / lambda = -c_y and
      Vy / lambda = c_x with (c_x, c_y) the centre in the start body frame. The paper's printed
      centre (-r Vy / V, r Vx / V) matches its own X(t), Y(t) only with V = -lambda r = omega r,
      i.e. V counter-clockwise positive: the convention used here throughout.
    """
    _check_positive(period_s=period_s)
    center = (start.x_m + center_offset_m[0], start.y_m + center_offset_m[1])
    return ArcPlan(start, center, sweep_rad, None, rotate, limits, period_s)


def plan_wait(start: Pose2D, seconds: float, period_s: float = DEFAULT_PERIOD_S) -> Plan:
    """Stay at `start` for `seconds`, rounded up to whole periods."""
    _check_positive(period_s=period_s)
    return WaitPlan(start, seconds, period_s)


# --------------------------------------------------------------------------------------------
# Interpolator (paper h)
# --------------------------------------------------------------------------------------------


class Interpolator:
    """Walks the active plan one period at a time, handing out body displacements for servo."""

    def __init__(self, plan: Plan | None = None) -> None:
        self.plan: Plan | None = plan
        self.k = 0

    def start(self, plan: Plan | None) -> None:
        """Make `plan` the active plan, from its first period (None: idle)."""
        self.plan = plan
        self.k = 0

    @property
    def done(self) -> bool:
        return self.plan is None or self.k >= self.plan.n_periods

    @property
    def pose_expected(self) -> Pose2D | None:
        """Where the plan says the robot is now (after k periods)."""
        return None if self.plan is None else self.plan.pose_at(self.k)

    def next_displacement(self) -> tuple[float, float, float]:
        """The body displacement of the next period; zeros once done."""
        if self.plan is None or self.done:
            return (0.0, 0.0, 0.0)
        d = self.plan.displacement(self.k)
        self.k += 1
        return d

    def replan(self, current: Pose2D, limits: MotionLimits | None = None) -> None:
        """Replace the active plan by its remainder from `current` (after a pause)."""
        if self.plan is not None:
            self.start(self.plan.replan(current, limits, k=self.k))
