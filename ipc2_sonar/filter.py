"""The sonar filter, one per transducer: spikes rejected, a moving obstacle tracked, lost echoes
turned into "no valid reading" instead of a stale number.

IPC-2's extension point (`RangeFilter`, the `omnilab.sonar_filters` registry); the built-in
`kalman` is a constant-velocity Kalman filter with a gate, and a median vote on real steps.
filterpy is imported when the first track is built, not with this module: it pulls in scipy.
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


def _kalman_filter() -> Any:
    """filterpy's KalmanFilter class (the module docstring says why it is imported late)."""
    from filterpy.kalman import KalmanFilter

    return KalmanFilter


@functools.lru_cache(maxsize=64)
def _process_noise(dt: float, var: float) -> np.ndarray:
    """filterpy's Q_discrete_white_noise(dim=2, dt, var), kept per (dt, var): a sensor's steps
    are its firing period, a handful of distinct floats a run, and each call of filterpy's
    builds it through scipy's block_diag (half a track's update, py-spy on IPC-2). Read-only,
    since every track with that step shares it."""
    from filterpy.common import Q_discrete_white_noise

    q: np.ndarray = Q_discrete_white_noise(dim=2, dt=dt, var=var)
    q.flags.writeable = False
    return q


class SonarTrack:
    """The filter of one transducer."""

    def __init__(self, sensor: int, params: SonarFilter):
        self.sensor = sensor
        self.params = params
        self.kf = _kalman_filter()(dim_x=2, dim_z=1)
        self.kf.H = np.array([[1.0, 0.0]])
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
        self.kf.x = np.array([[z], [0.0]])
        self.kf.P = np.diag([self.params.measurement_std_m**2, INITIAL_RATE_STD_M_S**2])
        self.kf.R = np.array([[self.params.measurement_std_m**2]])
        self._t = t
        self._active = True

    def _predict(self, t: float) -> None:
        assert self._t is not None
        dt = max(0.0, t - self._t)
        if dt > 0:
            self.kf.F = np.array([[1.0, dt], [0.0, 1.0]])
            self.kf.Q = _process_noise(dt, self.params.process_accel_std_m_s2**2)
            self.kf.predict()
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
                self.kf.R = np.array([[p.measurement_std_m**2]])
                predicted = float(self.kf.x[0, 0])
                s_var = float(self.kf.P[0, 0]) + p.measurement_std_m**2
                gate = max(p.gate_m, GATE_SIGMAS * math.sqrt(s_var))
                if abs(raw_m - predicted) <= gate:
                    # z as a (1, 1) column: filterpy 2.0 mis-shapes x from a bare scalar
                    self.kf.update(np.array([[raw_m]]))
                    accepted = True
                else:
                    median = float(np.median(self._raw))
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
            r = max(0.0, float(self.kf.x[0, 0]))
            reading = Reading(
                sensor=self.sensor,
                t_s=t,
                raw_m=raw_m,
                filtered_m=r,
                valid=True,
                age_s=age,
                misses=self.misses,
                rate_m_s=float(self.kf.x[1, 0]),
                std_m=math.sqrt(max(0.0, float(self.kf.P[0, 0]))),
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


FILTERS: PluginRegistry[FilterFactory] = PluginRegistry(
    ENTRY_POINT_GROUP, "sonar filter", "sonar.filter.model", {"kalman": _kalman}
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
