"""Overload check of the joint axes (paper module g): which wheel, why, and a latched trip.

Design
------
* Pure and cheap (a few numpy comparisons): meant to run EVERY servo tick with the wheel state
  servo just produced, so `time_s` is resolved to one tick; the 200 ms report only reads the result.
* Three conditions per wheel, each with its own timer (robot.overload):
  following error |target - position| > following_error_limit_rad; motor current |i| >
  current_limit_a; stall: |i| >= stall_current_a while |wheel speed| < stall_speed_rad_s.
  Each `update(dt_s, ...)` says the wheels were in that state for `dt_s`; a condition that holds
  for a total of `time_s` without interruption trips. Dropping below resets that timer to zero.
* A non-finite measurement counts as above its limit: a broken sensor must not hide an overload.
* The trip is latched: `update` keeps returning the same `OverloadTrip` (wheel, reason, value,
  limit) until `reset()`, an explicit operator action. The caller turns it into the emergency stop
  (duties to zero, mission aborted, an event).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from omnilab.robot import Overload, Robot

REASONS = ("following_error", "current", "stall")
_EPS_S = 1e-9  # float sums of dt reach time_s a hair early or late; treat as reached


@dataclass(frozen=True)
class OverloadTrip:
    """Why the e-stop fired."""

    wheel: str
    wheel_index: int
    reason: str  # one of REASONS
    value: float  # the measurement that was above its limit (following error [rad], current [A])
    limit: float
    held_s: float  # how long it was above

    @property
    def message(self) -> str:
        what = {
            "following_error": f"following error {self.value:.3g} rad above {self.limit:.3g} rad",
            "current": f"motor current {self.value:.3g} A above {self.limit:.3g} A",
            "stall": f"stalled: current {self.value:.3g} A with the wheel not turning",
        }[self.reason]
        return f"overload on wheel {self.wheel}: {what} for {self.held_s:.3f} s"


class OverloadMonitor:
    """Per-wheel overload timers with a latched trip."""

    def __init__(self, config: Overload, wheel_names: Sequence[str]):
        self.config = config
        self.wheel_names = tuple(wheel_names)
        # timers[reason][wheel] [s]: lists of plain floats, updated every servo tick (numpy
        # element access costs more than the arithmetic at this size).
        self._timers_s = [[0.0] * len(self.wheel_names) for _ in REASONS]
        self._trip: OverloadTrip | None = None

    @classmethod
    def from_robot(cls, robot: Robot) -> OverloadMonitor:
        return cls(robot.overload, [w.name for w in robot.wheels.wheel])

    @property
    def tripped(self) -> OverloadTrip | None:
        return self._trip

    @property
    def timers_s(self) -> np.ndarray:
        """(reason, wheel) time each condition has held [s] (copy, for the report)."""
        return np.array(self._timers_s)

    def reset(self) -> None:
        """Clear the latch and every timer (operator's explicit reset)."""
        self._trip = None
        self._timers_s = [[0.0] * len(self.wheel_names) for _ in REASONS]

    def update(
        self,
        dt_s: float,
        following_error_rad: Sequence[float] | np.ndarray,
        current_a: Sequence[float] | np.ndarray,
        velocity_rad_s: Sequence[float] | np.ndarray,
    ) -> OverloadTrip | None:
        """The wheels were in this state for `dt_s`; return the (latched) trip, if any."""
        if self._trip is not None:
            return self._trip
        c = self.config
        limits = (c.following_error_limit_rad, c.current_limit_a, c.stall_current_a)
        err_timers, cur_timers, stall_timers = self._timers_s
        dt = max(dt_s, 0.0)
        trip_s = c.time_s - _EPS_S
        due = False  # some timer reached time_s: find which below, in the tie-breaking order
        # Plain floats: for three wheels a Python loop is several times cheaper than numpy calls.
        for w in range(len(self.wheel_names)):
            err = abs(float(following_error_rad[w]))
            cur = abs(float(current_a[w]))
            vel = abs(float(velocity_rad_s[w]))
            # `not (x <= limit)` is True for NaN: a broken measurement counts as above.
            t = err_timers[w] = err_timers[w] + dt if not err <= limits[0] else 0.0
            due = due or (t >= trip_s and t > 0.0)
            t = cur_timers[w] = cur_timers[w] + dt if not cur <= limits[1] else 0.0
            due = due or (t >= trip_s and t > 0.0)
            stalled = not cur < limits[2] and not vel >= c.stall_speed_rad_s
            t = stall_timers[w] = stall_timers[w] + dt if stalled else 0.0
            due = due or (t >= trip_s and t > 0.0)
        if not due:
            return None
        for r, timers in enumerate(self._timers_s):  # reason order, then wheel order, decides a tie
            for w, held_s in enumerate(timers):
                if held_s >= trip_s and held_s > 0.0:
                    values = (following_error_rad, current_a, current_a)[r]
                    self._trip = OverloadTrip(
                        wheel=self.wheel_names[w],
                        wheel_index=w,
                        reason=REASONS[r],
                        value=abs(float(values[w])),
                        limit=float(limits[r]),
                        held_s=held_s,
                    )
                    return self._trip
        return None
