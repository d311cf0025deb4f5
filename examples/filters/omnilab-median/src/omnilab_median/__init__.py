"""A median-only sonar filter: each sensor reports the median of its last `window` echoes.

No model of motion, so no lag from one and no overshoot: a step in range is taken once half the
window has seen it, and a single spike never shows (window >= 3). What it gives up is the
Kalman filter's smoothing of noise and its range rate. Lost echoes count as misses; beyond the
robot's `sonar.filter.max_misses` the sensor reports no valid reading and the window empties.

Chosen in the robot file:

    [sonar.filter]
    model = "median"
    params = { window = 5 }
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ipc2_sonar.filter import FilterContext, Reading, load_filter_params
from omnilab.robot import SonarFilter
from omnilab.schema import spec


@dataclass(frozen=True, kw_only=True)
class MedianParams:
    """`[sonar.filter] params` of the `median` model."""

    window: int = spec(5, min=1, max=31)  # echoes the median is taken over


class MedianFilter:
    """One sensor's median of its last `window` accepted echoes."""

    def __init__(
        self, settings: SonarFilter, params: Mapping[str, Any], context: FilterContext
    ) -> None:
        self.params = load_filter_params(MedianParams, params, context)
        self.sensor = context.sensor
        self.max_misses = settings.max_misses
        self._raw: deque[float] = deque(maxlen=self.params.window)
        self._t_accepted: float | None = None
        self.misses = 0
        self.last = Reading(self.sensor, 0.0, None, None, False, math.inf, 0)

    def update(self, t: float, raw_m: float | None) -> Reading:
        if raw_m is not None and math.isfinite(raw_m):
            self._raw.append(raw_m)
            self._t_accepted = t
            self.misses = 0
        else:
            raw_m = None
            self.misses += 1
            if self.misses > self.max_misses:
                self._raw.clear()
        age = math.inf if self._t_accepted is None else t - self._t_accepted
        median = statistics.median(self._raw) if self._raw else None
        self.last = Reading(
            sensor=self.sensor,
            t_s=t,
            raw_m=raw_m,
            filtered_m=median,
            valid=median is not None,
            age_s=age,
            misses=self.misses,
        )
        return self.last

    def reset(self, t: float) -> Reading:
        self._raw.clear()
        self._t_accepted = None
        self.misses = 0
        self.last = Reading(self.sensor, t, None, None, False, math.inf, 0)
        return self.last

    def set_params(self, settings: SonarFilter) -> None:
        """A SENSOR_CTRL's settings: the miss limit applies; the window is this model's own."""
        self.max_misses = settings.max_misses

    def state(self) -> dict[str, Any]:
        r = self.last
        return {
            "raw_m": r.raw_m,
            "filtered_m": r.filtered_m,
            "valid": r.valid,
            "age_s": None if math.isinf(r.age_s) else r.age_s,
            "misses": r.misses,
            "window": len(self._raw),
        }
