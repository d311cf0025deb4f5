"""The sonar filter, one per transducer: spikes rejected, a moving obstacle tracked, lost echoes
turned into "no valid reading" instead of a stale number.

IPC-2's extension point (`RangeFilter`, the `omnilab.sonar_filters` registry); the built-in
`kalman` is a constant-velocity Kalman filter with a gate, and a median vote on real steps, on
plain floats (`CvKalman`); `kalman-filterpy` is the same track with filterpy's KalmanFilter,
the reference the floats are tested against (imported only when chosen: it pulls in scipy).
The model, the gate, misses and the reasons: docs/IPC2.md, "The sonar filter".
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np

from omnilab.plugins import PluginRegistry
from omnilab.robot import Robot, SonarFilter
from omnilab.schema import load

ENTRY_POINT_GROUP = "omnilab.sonar_filters"
P = TypeVar("P")

GATE_SIGMAS = 3.0  # the gate never is narrower than 3 standard deviations of the innovation
INITIAL_RATE_STD_M_S = 1.0  # [m/s] prior on a new track's range rate: faster than the robot drives


@dataclass(frozen=True)
class Reading:
    """One sensor's latest output: what it heard and what the filter makes of it."""

    sensor: int
    t_s: float  # [s] time of the ping this reading belongs to
    raw_m: float | None  # [m] range from this ping's echo; None: no echo
    filtered_m: float | None  # [m] the filter's range; None when not valid
    valid: bool  # a usable range (the filter has a track and not too many misses)
    age_s: float  # [s] since the last echo the filter accepted (inf: never)
    misses: int  # consecutive pings without an accepted echo
    rate_m_s: float = 0.0  # [m/s] range rate (negative: coming closer)
    std_m: float = math.inf  # [m] standard deviation of filtered_m
    rejected: bool = False  # this ping's echo was judged a spike


@dataclass
class FilterStats:
    updates: int = 0
    spikes: int = 0
    steps: int = 0  # tracks restarted because the median agreed on a new range
    misses: int = 0
    invalidations: int = 0


class CvEstimator(Protocol):
    """The constant-velocity Kalman filter a track runs: range and range rate, range measured."""

    @property
    def range_m(self) -> float:
        """[m] the state's range."""
        ...

    @property
    def rate_m_s(self) -> float:
        """[m/s] its rate."""
        ...

    @property
    def range_var_m2(self) -> float:
        """[m^2] the range's variance, P[0, 0]."""
        ...

    @property
    def rate_var(self) -> float:
        """[m^2/s^2] the rate's variance, P[1, 1]."""
        ...

    def start(self, z_m: float, range_var_m2: float, rate_var: float) -> None:
        """A new track at range `z_m` [m], at rest, with these variances."""
        ...

    def predict(self, dt_s: float, accel_var: float) -> None:
        """`dt_s` [s] on with white-noise acceleration of variance `accel_var` [m^2/s^4]."""
        ...

    def update(self, z_m: float, meas_var_m2: float) -> None:
        """Fold in a range `z_m` [m] measured with variance `meas_var_m2` [m^2]."""
        ...


class CvKalman:
    """The constant-velocity Kalman filter on plain floats: the `kalman` model's estimator.

    filterpy's KalmanFilter with F = [[1, dt], [0, 1]], Q = Q_discrete_white_noise(2, dt, var)
    = var [[dt^4/4, dt^3/2], [dt^3/2, dt^2]], H = [1, 0] and its Joseph-form update, written
    out for these 2 x 2 matrices: the same arithmetic in the same order but for numpy's
    matrix products (the tests hold it to `FilterpyCv` within 1e-12). IPC-2 runs a filter update
    per echo inside its tick, from cold caches after each sparse sleep: filterpy's numpy took
    50 us warm and 330 us at p90 in the process per update (two a window), this a few us.
    """

    __slots__ = ("cov", "range_m", "range_var_m2", "rate_m_s", "rate_var")

    def __init__(self) -> None:
        self.range_m = 0.0
        self.rate_m_s = 0.0
        self.range_var_m2 = 1.0  # P00
        self.cov = 0.0  # P01 = P10 [m^2/s]
        self.rate_var = 1.0  # P11

    def start(self, z_m: float, range_var_m2: float, rate_var: float) -> None:
        self.range_m, self.rate_m_s = z_m, 0.0
        self.range_var_m2, self.cov, self.rate_var = range_var_m2, 0.0, rate_var

    def predict(self, dt_s: float, accel_var: float) -> None:
        p00, p01, p11 = self.range_var_m2, self.cov, self.rate_var
        dt2 = dt_s * dt_s
        self.range_m += dt_s * self.rate_m_s
        # F P F^T + Q
        self.range_var_m2 = (
            (p00 + dt_s * p01) + dt_s * (p01 + dt_s * p11) + accel_var * (dt2 * dt2 / 4)
        )
        self.cov = (p01 + dt_s * p11) + accel_var * (dt2 * dt_s / 2)
        self.rate_var = p11 + accel_var * dt2

    def update(self, z_m: float, meas_var_m2: float) -> None:
        p00, p01, p11 = self.range_var_m2, self.cov, self.rate_var
        y = z_m - self.range_m
        s = p00 + meas_var_m2
        k0, k1 = p00 / s, p01 / s
        self.range_m += k0 * y
        self.rate_m_s += k1 * y
        # Joseph form: (I - K H) P (I - K H)^T + K R K^T, as filterpy computes it
        a = 1.0 - k0
        self.range_var_m2 = a * p00 * a + k0 * meas_var_m2 * k0
        self.cov = a * (p01 - k1 * p00) + k0 * meas_var_m2 * k1
        self.rate_var = (k1 * p00 - p01) * k1 + (p11 - k1 * p01) + k1 * meas_var_m2 * k1


def median_of(values: Sequence[float] | deque[float]) -> float:
    """The median of a few floats, as `np.median` gives it (the middle one, or the mean of the
    two middle ones, `(a + b) / 2` as numpy's mean of two computes it). np.median's first call
    in a process imports numpy internals for ~11 ms, which it did inside IPC-2's sonar task
    (an 18.7 ms tick at the first spike of a square), and costs ~120 us a call after that."""
    ordered = sorted(values)
    n = len(ordered)
    if n == 0:
        return math.nan  # np.median of nothing (which warns)
    mid = n // 2
    return ordered[mid] if n % 2 else (ordered[mid - 1] + ordered[mid]) / 2


@functools.lru_cache(maxsize=64)
def _process_noise(dt: float, var: float) -> np.ndarray:
    """filterpy's Q_discrete_white_noise(dim=2, dt, var), kept per (dt, var): a sensor's steps
    are its firing period, a handful of distinct floats a run, and each call of filterpy's
    builds it through scipy's `block_diag`. Read-only, since every track with that step
    shares it."""
    from filterpy.common import Q_discrete_white_noise

    q: np.ndarray = Q_discrete_white_noise(dim=2, dt=dt, var=var)
    q.flags.writeable = False
    return q


class FilterpyCv:
    """The same model through filterpy's KalmanFilter: the reference `CvKalman` is tested
    against, and the `kalman-filterpy` model. filterpy is imported when the first is built:
    it pulls in scipy (a second of IPC-2's start-up)."""

    def __init__(self) -> None:
        from filterpy.kalman import KalmanFilter

        self.kf = KalmanFilter(dim_x=2, dim_z=1)
        self.kf.H = np.array([[1.0, 0.0]])

    @property
    def range_m(self) -> float:
        return float(self.kf.x[0, 0])

    @property
    def rate_m_s(self) -> float:
        return float(self.kf.x[1, 0])

    @property
    def range_var_m2(self) -> float:
        return float(self.kf.P[0, 0])

    @property
    def rate_var(self) -> float:
        return float(self.kf.P[1, 1])

    def start(self, z_m: float, range_var_m2: float, rate_var: float) -> None:
        self.kf.x = np.array([[z_m], [0.0]])
        self.kf.P = np.diag([range_var_m2, rate_var])

    def predict(self, dt_s: float, accel_var: float) -> None:
        self.kf.F = np.array([[1.0, dt_s], [0.0, 1.0]])
        self.kf.Q = _process_noise(dt_s, accel_var)
        self.kf.predict()

    def update(self, z_m: float, meas_var_m2: float) -> None:
        self.kf.R = np.array([[meas_var_m2]])
        # z as a (1, 1) column: filterpy 2.0 mis-shapes x from a bare scalar
        self.kf.update(np.array([[z_m]]))


class SonarTrack:
    """The filter of one transducer."""

    def __init__(
        self, sensor: int, params: SonarFilter, estimator: Callable[[], CvEstimator] = CvKalman
    ):
        self.sensor = sensor
        self.params = params
        self.estimator = estimator()
        self._raw: deque[float] = deque(maxlen=params.median_window)
        self._active = False
        self._t: float | None = None  # time of the filter state
        self._t_accepted: float | None = None
        self.misses = 0
        self.stats = FilterStats()
        self.last: Reading = Reading(
            sensor=sensor,
            t_s=0.0,
            raw_m=None,
            filtered_m=None,
            valid=False,
            age_s=math.inf,
            misses=0,
        )

    def set_params(self, params: SonarFilter) -> None:
        """New settings (SENSOR_CTRL); the track keeps its state, the median its last readings."""
        self.params = params
        self._raw = deque(self._raw, maxlen=params.median_window)

    @property
    def active(self) -> bool:
        return self._active

    def reset(self, t: float) -> Reading:
        """Forget the track (the sensor was switched off): it reports no valid reading."""
        self._active = False
        self._raw.clear()
        self._t_accepted = None
        self.misses = 0
        self.last = Reading(
            sensor=self.sensor,
            t_s=t,
            raw_m=None,
            filtered_m=None,
            valid=False,
            age_s=math.inf,
            misses=0,
        )
        return self.last

    def _start(self, z: float, t: float) -> None:
        self.estimator.start(z, self.params.measurement_std_m**2, INITIAL_RATE_STD_M_S**2)
        self._t = t
        self._active = True

    def _predict(self, t: float) -> None:
        assert self._t is not None
        dt = max(0.0, t - self._t)
        if dt > 0:
            self.estimator.predict(dt, self.params.process_accel_std_m_s2**2)
        self._t = t

    def update(self, t: float, raw_m: float | None) -> Reading:
        """Feed this ping's result (range or None for no echo) taken at time `t` [s]."""
        p = self.params
        rejected = False
        accepted = False
        if raw_m is not None and not math.isfinite(raw_m):
            raw_m = None
        if raw_m is not None:
            self._raw.append(raw_m)
        if self._active:
            self._predict(t)
        if raw_m is not None:
            if not self._active:
                self._start(raw_m, t)
                accepted = True
            else:
                predicted = self.estimator.range_m
                s_var = self.estimator.range_var_m2 + p.measurement_std_m**2
                gate = max(p.gate_m, GATE_SIGMAS * math.sqrt(s_var))
                if abs(raw_m - predicted) <= gate:
                    self.estimator.update(raw_m, p.measurement_std_m**2)
                    accepted = True
                else:
                    median = median_of(self._raw)
                    if len(self._raw) >= 2 and abs(median - predicted) > gate:
                        self._start(raw_m, t)  # most recent echoes agree: the scene changed
                        self.stats.steps += 1
                        accepted = True
                    else:
                        rejected = True
                        self.stats.spikes += 1
        if accepted:
            self.misses = 0
            self._t_accepted = t
            self.stats.updates += 1
        else:
            self.misses += 1
            self.stats.misses += 1
            if self._active and self.misses > p.max_misses:
                self._active = False  # drop the track: report nothing rather than a stale range
                self._raw.clear()
                self.stats.invalidations += 1
        age = math.inf if self._t_accepted is None else t - self._t_accepted
        if self._active:
            r = max(0.0, self.estimator.range_m)
            reading = Reading(
                sensor=self.sensor,
                t_s=t,
                raw_m=raw_m,
                filtered_m=r,
                valid=True,
                age_s=age,
                misses=self.misses,
                rate_m_s=self.estimator.rate_m_s,
                std_m=math.sqrt(max(0.0, self.estimator.range_var_m2)),
                rejected=rejected,
            )
        else:
            reading = Reading(
                sensor=self.sensor,
                t_s=t,
                raw_m=raw_m,
                filtered_m=None,
                valid=False,
                age_s=age,
                misses=self.misses,
                rejected=rejected,
            )
        self.last = reading
        return reading

    def state(self) -> dict[str, float | int | bool | None]:
        """For the status key: the track and its counters."""
        r = self.last
        return {
            "raw_m": r.raw_m,
            "filtered_m": r.filtered_m,
            "valid": r.valid,
            "age_s": None if math.isinf(r.age_s) else r.age_s,
            "misses": r.misses,
            "rate_m_s": r.rate_m_s,
            "std_m": None if math.isinf(r.std_m) else r.std_m,
            "updates": self.stats.updates,
            "spikes": self.stats.spikes,
            "steps": self.stats.steps,
            "invalidations": self.stats.invalidations,
        }


# -- the extension point ------------------------------------------------------------------------


@dataclass(frozen=True)
class FilterContext:
    """What a filter may know about the transducer it serves (fixed for the run)."""

    robot: Robot
    sensor: int  # index into robot.sonar.transducer


class RangeFilter(Protocol):
    """One transducer's filter on IPC-2: echoes in, readings out. Never raises, never blocks;
    built as ``factory(settings, params, context)`` with the robot's ``[sonar.filter]`` table,
    its ``params`` table and a `FilterContext`."""

    last: Reading  # the latest reading (what the next scan sends)

    def update(self, t: float, raw_m: float | None) -> Reading:
        """This ping's range [m] (None: no echo) taken at time `t` [s]."""
        ...

    def reset(self, t: float) -> Reading:
        """The sensor was switched off: forget everything, report no valid reading."""
        ...

    def set_params(self, settings: SonarFilter) -> None:
        """A SENSOR_CTRL changed the settings (gate, median window, miss limit)."""
        ...

    def state(self) -> dict[str, Any]:
        """JSON-ready figures for IPC-2's status."""
        ...


FilterFactory = Callable[[SonarFilter, Mapping[str, Any], FilterContext], RangeFilter]


def load_filter_params(cls: type[P], params: Mapping[str, Any], context: FilterContext) -> P:
    """Validate a model's params table into its frozen dataclass; errors name
    sonar.filter.params.<key>, like every other key of the robot file."""
    return load(cls, params, source=context.robot.source, key="sonar.filter.params")


@dataclass(frozen=True, kw_only=True)
class KalmanParams:
    """``[sonar.filter] params`` of the ``kalman`` model: none (its settings are the table's)."""


def _kalman(settings: SonarFilter, params: Mapping[str, Any], context: FilterContext) -> SonarTrack:
    load_filter_params(KalmanParams, params, context)  # an unknown key is an error
    return SonarTrack(context.sensor, settings)


def _kalman_filterpy(
    settings: SonarFilter, params: Mapping[str, Any], context: FilterContext
) -> SonarTrack:
    """The `kalman` model with filterpy's KalmanFilter inside: the reference, selectable."""
    load_filter_params(KalmanParams, params, context)
    return SonarTrack(context.sensor, settings, FilterpyCv)


FILTERS: PluginRegistry[FilterFactory] = PluginRegistry(
    ENTRY_POINT_GROUP,
    "sonar filter",
    "sonar.filter.model",
    {"kalman": _kalman, "kalman-filterpy": _kalman_filterpy},
)


def make_filters(robot: Robot) -> list[RangeFilter]:
    """One filter per transducer, as the robot description selects. Raises ConfigError."""
    settings = robot.sonar.filter
    return [
        FILTERS.make(
            settings.model,
            settings,
            settings.params,
            FilterContext(robot, i),
            source=robot.source,
            params_key="sonar.filter.params",
            methods=("update", "reset", "set_params", "state"),
            signature="update(t, raw_m), reset(t), set_params(settings) and state()",
        )
        for i in range(len(robot.sonar.transducer))
    ]


class SonarFilterBank:
    """One filter per transducer, sharing the robot's filter settings."""

    def __init__(self, filters: Sequence[RangeFilter], params: SonarFilter):
        self.params = params
        self.tracks = list(filters)

    @classmethod
    def from_robot(cls, robot: Robot) -> SonarFilterBank:
        return cls(make_filters(robot), robot.sonar.filter)

    def update(self, sensor: int, t: float, raw_m: float | None) -> Reading:
        return self.tracks[sensor].update(t, raw_m)

    def set_params(self, params: SonarFilter) -> None:
        self.params = params
        for track in self.tracks:
            track.set_params(params)

    def latest(self) -> list[Reading]:
        return [t.last for t in self.tracks]
