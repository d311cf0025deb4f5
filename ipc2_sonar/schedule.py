"""The firing schedule of the sonar ring, as a pure state machine driven by time.

Acoustics set the pace: a ping's echo from the farthest range it reports needs 2 r_max / c to
come back (the listening window, about 29 ms at 5 m), and two transducers that can hear each
other's ping must never listen at the same time or one reads the other's echo (crosstalk). So
transducers fire in groups of ones that cannot hear each other (opposite ones together), one
group per listening window, and neighbours are never in one group. A full cycle fires every
enabled group once; `period_s` > 0 stretches the cycle to that period (0: as fast as acoustics
allow). Disabled transducers are left out and groups left empty are skipped, so the cycle
shortens.

The schedule knows nothing of ticks or Zenoh: `step(t)` is called with the current time (any
tick, wall or virtual) and says which group's window has closed and which group fires now. A
window closes at the first `step` at or after its end, so on a 1 ms tick a 29.15 ms window
costs 30 ms: the quantisation is measured, not hidden (`acoustic_limit_hz` vs `rates_hz`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from omnilab.robot import Sonar


@dataclass(frozen=True)
class Firing:
    """One group's ping: when it fired and when its listening window ends."""

    ping_id: int  # increasing over the schedule's life, one per group firing
    cycle: int  # which cycle this firing belongs to
    group_index: int  # index in the configured group list
    sensors: tuple[int, ...]  # enabled transducers of the group that fired
    t_fire_s: float  # [s] on the caller's clock
    t_close_s: float  # [s] earliest time the window may be closed (t_fire + listen window)
    last_in_cycle: bool  # no further enabled group fires in this cycle


@dataclass(frozen=True)
class Step:
    """What `FiringSchedule.step` decided at one instant."""

    closed: Firing | None  # a window that ended: collect its echoes now
    fired: Firing | None  # a group to fire now


_NOTHING = Step(None, None)  # most ticks' answer, one shared record (it is frozen)


def ring_neighbours(angles_deg: Sequence[float]) -> frozenset[tuple[int, int]]:
    """Pairs (i < j) of transducers next to each other around the ring, by beam-axis angle.

    Next to each other means nothing points between them, so their cones are the closest of all
    and a slanted wall bounces one's ping into the other: they must never share a window.
    """
    n = len(angles_deg)
    if n < 2:
        return frozenset()
    order = sorted(range(n), key=lambda i: angles_deg[i] % 360.0)
    pairs: set[tuple[int, int]] = set()
    for k in range(n):
        a, b = order[k], order[(k + 1) % n]
        if a != b:
            pairs.add((min(a, b), max(a, b)))
    return frozenset(pairs)


def opposite_groups(angles_deg: Sequence[float]) -> tuple[tuple[int, ...], ...]:
    """Default groups when the robot description gives none: opposite transducers in pairs.

    Each transducer is paired with the one whose axis is closest to 180 deg away, if that one is
    at least 135 deg away (so not a neighbour on any ring of four or more); the rest fire alone.
    On the default ring this is the shipped order [[0, 4], [2, 6], [1, 5], [3, 7]].
    """
    n = len(angles_deg)
    left = sorted(range(n), key=lambda i: angles_deg[i] % 360.0)
    groups: list[tuple[int, ...]] = []
    while left:
        i = left.pop(0)
        best, best_sep = None, 0.0
        for j in left:
            sep = abs((angles_deg[j] - angles_deg[i] + 180.0) % 360.0 - 180.0)
            if sep >= 135.0 and sep > best_sep:
                best, best_sep = j, sep
        if best is None:
            groups.append((i,))
        else:
            left.remove(best)
            groups.append((i, best))
    # interleave: 0, 2, 4, ... then 1, 3, ... so the ring is swept in two half-turns
    return tuple(groups[0::2] + groups[1::2])


def check_groups(
    groups: Sequence[Sequence[int]], n_sensors: int, neighbours: frozenset[tuple[int, int]]
) -> str | None:
    """None when `groups` is a valid schedule, else what is wrong (for an error or a NAK)."""
    seen: set[int] = set()
    for g, group in enumerate(groups):
        for s in group:
            if not 0 <= s < n_sensors:
                return f"group {g}: no transducer {s} (there are {n_sensors})"
            if s in seen:
                return f"group {g}: transducer {s} fires twice in a cycle"
            seen.add(s)
        for a in group:
            for b in group:
                if a < b and (a, b) in neighbours:
                    return (
                        f"group {g}: transducers {a} and {b} are neighbours (would hear each other)"
                    )
    return None


class RateMeter:
    """Achieved update rate of each sensor over its last few firings [Hz]."""

    def __init__(self, n_sensors: int, history: int = 8):
        self._times: list[deque[float]] = [deque(maxlen=history) for _ in range(n_sensors)]

    def record(self, sensor: int, t_s: float) -> None:
        self._times[sensor].append(t_s)

    def rates_hz(self, now_s: float | None = None) -> np.ndarray:
        """Firings per second; 0 for a sensor that fired fewer than twice or stopped firing.

        A sensor whose last firing is older than twice its own recent interval counts as stopped
        (its rate is then the decay 1 / time since last firing), so a disabled sensor reads ~0.
        """
        out = np.zeros(len(self._times))
        for i, times in enumerate(self._times):
            if len(times) < 2:
                continue
            span = times[-1] - times[0]
            if span <= 0:
                continue
            rate = (len(times) - 1) / span
            if now_s is not None:
                since = now_s - times[-1]
                if since > 2.0 / rate:
                    rate = 1.0 / since
            out[i] = rate
        return out


class FiringSchedule:
    """Which group fires when. Pure: time comes in through `step(t)`; no clock, no I/O."""

    def __init__(
        self,
        n_sensors: int,
        groups: Sequence[Sequence[int]],
        listen_window_s: float,
        *,
        period_s: float = 0.0,
        enabled: Sequence[bool] | None = None,
        neighbours: frozenset[tuple[int, int]] = frozenset(),
    ):
        if listen_window_s <= 0:
            raise ValueError("listen_window_s must be positive")
        self.n_sensors = n_sensors
        self.listen_window_s = listen_window_s
        self.neighbours = neighbours
        self._groups: tuple[tuple[int, ...], ...] = ()
        self._enabled = [True] * n_sensors
        self.period_s = 0.0
        self._pos = 0  # index into _groups of the next group to consider
        self._cycle = 0
        self._cycle_start: float | None = None
        self._open: Firing | None = None
        self._next_fire: float | None = None  # None: fire at the next step
        self._ping_id = 0
        self.meter = RateMeter(n_sensors)
        self.cycles_done = 0
        self.last_cycle_s = 0.0  # fire of the first group to close of the last, last cycle [s]
        self.set_groups(groups)
        self.set_period(period_s)
        if enabled is not None:
            self.set_enabled(enabled)

    @classmethod
    def from_sonar(cls, sonar: Sonar) -> FiringSchedule:
        """The schedule the robot description asks for (default groups: opposite pairs)."""
        angles = [t.angle_deg for t in sonar.transducer]
        groups = sonar.firing_groups or opposite_groups(angles)
        return cls(
            len(angles),
            groups,
            sonar.listen_window_s,
            period_s=sonar.scan_period_s,
            neighbours=ring_neighbours(angles),
        )

    # -- configuration (the robot description, then SENSOR_CTRL at run time) ----------------
    @property
    def groups(self) -> tuple[tuple[int, ...], ...]:
        return self._groups

    @property
    def enabled(self) -> tuple[bool, ...]:
        return tuple(self._enabled)

    def set_groups(self, groups: Sequence[Sequence[int]]) -> None:
        """Replace the firing order and groups; the next firing starts a new cycle.

        Raises ValueError naming the problem (an out-of-range index, a duplicate, neighbours
        together). Transducers in no group never fire.
        """
        problem = check_groups(groups, self.n_sensors, self.neighbours)
        if problem is not None:
            raise ValueError(problem)
        self._groups = tuple(tuple(int(s) for s in g) for g in groups if len(g) > 0)
        if self._pos > 0:
            self._cycle += 1
        self._pos = 0
        self._cycle_start = None

    def set_enabled(self, enabled: Sequence[bool]) -> None:
        """Which transducers fire; takes effect from the next group on."""
        if len(enabled) != self.n_sensors:
            raise ValueError(
                f"enable mask has {len(enabled)} entries, there are {self.n_sensors} sensors"
            )
        self._enabled = [bool(e) for e in enabled]

    def set_period(self, period_s: float) -> None:
        """Cycle period [s]; 0, or less than acoustics allow, means as fast as they allow."""
        if not math.isfinite(period_s) or period_s < 0:
            raise ValueError(f"period must be >= 0 s, got {period_s}")
        self.period_s = float(period_s)

    # -- derived figures ----------------------------------------------------------------------
    def active_groups(self) -> list[tuple[int, ...]]:
        """The groups as they fire now: disabled transducers removed, empty groups dropped."""
        out = []
        for g in self._groups:
            live = tuple(s for s in g if self._enabled[s])
            if live:
                out.append(live)
        return out

    def cycle_s(self) -> float:
        """The acoustic cycle: one listening window per active group, or the period if longer."""
        acoustic = len(self.active_groups()) * self.listen_window_s
        return max(acoustic, self.period_s) if acoustic > 0 else 0.0

    def acoustic_limit_hz(self) -> np.ndarray:
        """Per-sensor update rate the schedule allows, ignoring tick quantisation [Hz]."""
        cycle = self.cycle_s()
        out = np.zeros(self.n_sensors)
        if cycle > 0:
            for g in self.active_groups():
                for s in g:
                    out[s] = 1.0 / cycle
        return out

    def rates_hz(self, now_s: float | None = None) -> np.ndarray:
        """Per-sensor update rate achieved (measured from closed windows) [Hz]."""
        return self.meter.rates_hz(now_s)

    @property
    def listening(self) -> Firing | None:
        return self._open

    def next_event_s(self) -> float:
        """When `step` next has something to do: the open window's close, the next cycle's
        start, -inf for "now" (a group is ready to fire) or inf (nothing is enabled)."""
        if self._open is not None:
            return self._open.t_close_s
        if self._next_fire is not None:
            return self._next_fire
        if self._pos == 0 and self._next_live() is None:
            return math.inf
        return -math.inf

    # -- the state machine --------------------------------------------------------------------
    def _next_live(self) -> int | None:
        """Index of the next group (from _pos) with an enabled transducer, in this cycle."""
        for k in range(self._pos, len(self._groups)):
            if any(self._enabled[s] for s in self._groups[k]):
                return k
        return None

    def step(self, t: float) -> Step:
        """Advance to `t`: close the open window if it has ended, fire the next group if due."""
        closed: Firing | None = None
        if self._open is not None:
            if t + 1e-12 < self._open.t_close_s:
                return _NOTHING
            closed = self._open
            self._open = None
            for s in closed.sensors:
                self.meter.record(s, closed.t_fire_s)
            if closed.last_in_cycle:
                self._end_cycle(closed.t_close_s)
        if self._next_fire is not None and t + 1e-12 < self._next_fire:
            return _NOTHING if closed is None else Step(closed, None)
        k = self._next_live()
        if k is None:
            if self._pos > 0:  # the rest of this cycle is disabled: the cycle ends here
                self._end_cycle(t)
                if self._next_fire is not None and t + 1e-12 < self._next_fire:
                    return Step(closed, None)
                k = self._next_live()
            if k is None:  # nothing enabled at all
                return Step(closed, None)
        if self._cycle_start is None or self._pos == 0:
            self._cycle_start = t
        sensors = tuple(s for s in self._groups[k] if self._enabled[s])
        self._pos = k + 1
        self._ping_id += 1
        fired = Firing(
            ping_id=self._ping_id,
            cycle=self._cycle,
            group_index=k,
            sensors=sensors,
            t_fire_s=t,
            t_close_s=t + self.listen_window_s,
            last_in_cycle=self._next_live() is None,
        )
        self._open = fired
        self._next_fire = None
        return Step(closed, fired)

    def _end_cycle(self, t_end: float) -> None:
        start = self._cycle_start if self._cycle_start is not None else t_end
        self.last_cycle_s = t_end - start
        self.cycles_done += 1
        self._cycle += 1
        self._pos = 0
        self._next_fire = start + self.period_s if self.period_s > 0 else None
        self._cycle_start = None
