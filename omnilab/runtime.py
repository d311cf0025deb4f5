"""The runtime: clocks and a tick scheduler of periodic and event-triggered tasks.

Timing lives here and nowhere else. A task is a plain callable that does one period's work and
returns; it never sleeps. The scheduler runs tasks in priority order on a base tick with absolute
deadlines (deadline k = start + k * tick, so there is no drift), measures how late each tick
started and counts overruns. Event tasks are served at the next tick after their flag is set from
another thread (the serial line's receive interrupt sets one).

The same scheduler runs on a `WallClock` (real processes) or on a `VirtualClock` (deterministic,
as fast as the CPU allows): on the virtual clock `step()` never waits.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class Clock(Protocol):
    """Where time comes from and how to wait for it."""

    def now(self) -> float:
        """Seconds on this clock's monotonic time line."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Return at (or just after) `deadline`."""
        ...


class WallClock:
    """The monotonic wall clock. Sleeps until shortly before a deadline, then spins the rest.

    `spin_s` trades CPU for punctuality: with 0 the loop only sleeps (lateness p99 about 0.25 ms
    on this kind of machine); with 0.0002 the last 200 us are spun (p99 about 0.04 ms) at the cost
    of about a fifth of a core at 1 kHz. Pacing never spins a whole period.
    """

    def __init__(self, spin_s: float = 0.0):
        self.spin_s = max(0.0, spin_s)

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.monotonic() < deadline:
            pass


class VirtualClock:
    """A clock that only moves when told to: `sleep_until` jumps straight to the deadline."""

    def __init__(self, start: float = 0.0):
        self._t = start

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline: float) -> None:
        if deadline > self._t:
            self._t = deadline

    def advance(self, dt: float) -> None:
        self._t += dt


class EventFlag:
    """A flag set from any thread (an interrupt) and taken by the scheduler at its next tick.

    Setting it is one lock-free store; it never blocks the setter.
    """

    __slots__ = ("_set",)

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def take(self) -> bool:
        """Return whether the flag was set, clearing it."""
        if self._set:
            self._set = False
            return True
        return False

    @property
    def is_set(self) -> bool:
        return self._set


@dataclass(frozen=True)
class Tick:
    """What a task is told about the tick it runs in."""

    index: int  # base ticks since the scheduler started
    t: float  # the tick's deadline on the scheduler's clock [s]
    period_s: float  # the base tick [s]


TaskFn = Callable[[Tick], None]


@dataclass
class _Task:
    name: str
    fn: TaskFn
    priority: int
    every: int = 1  # base ticks between runs (periodic)
    offset: int = 0
    flag: EventFlag | None = None  # event-triggered when set
    runs: int = 0
    errors: int = 0
    worst_s: float = 0.0


@dataclass
class TickStats:
    """Lateness of tick starts past their deadline, and overruns."""

    ticks: int = 0
    overruns: int = 0  # ticks that ended after the next tick's deadline (missed deadlines)
    resyncs: int = 0  # times the schedule fell so far behind it restarted from now
    task_errors: int = 0
    lateness_s: np.ndarray = field(default_factory=lambda: np.zeros(4096))
    busy_s: np.ndarray = field(default_factory=lambda: np.zeros(4096))

    def record(self, lateness: float, busy: float) -> None:
        i = self.ticks % self.lateness_s.size
        self.lateness_s[i] = lateness
        self.busy_s[i] = busy
        self.ticks += 1

    def summary(self) -> dict[str, float]:
        """Recent lateness percentiles [s] and overrun counts, for the report."""
        n = min(self.ticks, self.lateness_s.size)
        if n == 0:
            return {
                "ticks": 0,
                "overruns": 0,
                "resyncs": 0,
                "late_p50_s": 0.0,
                "late_p99_s": 0.0,
                "late_max_s": 0.0,
                "busy_p99_s": 0.0,
                "task_errors": 0,
            }
        late = self.lateness_s[:n]
        p50, p99 = np.percentile(late, [50, 99])
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "resyncs": self.resyncs,
            "late_p50_s": float(p50),
            "late_p99_s": float(p99),
            "late_max_s": float(late.max()),
            "busy_p99_s": float(np.percentile(self.busy_s[:n], 99)),
            "task_errors": self.task_errors,
        }


class Scheduler:
    """Runs registered tasks, highest priority (lowest number) first, on a base tick.

    `timer` measures each task's cost (`task_stats` worst_s): the CPU's perf_counter by default;
    a virtual-clock run passes the virtual clock's `now` so its reports stay deterministic.
    """

    def __init__(
        self,
        clock: Clock,
        tick_s: float,
        *,
        max_catchup_ticks: int = 20,
        on_error: Callable[[str, BaseException], None] | None = None,
        timer: Callable[[], float] = time.perf_counter,
    ):
        if tick_s <= 0:
            raise ValueError("tick_s must be positive")
        self.clock = clock
        self.tick_s = tick_s
        self.max_catchup_ticks = max_catchup_ticks
        self.on_error = on_error
        self._timer = timer
        self.stats = TickStats()
        self._tasks: list[_Task] = []
        self._tick = 0
        self._start: float | None = None
        self._stop = threading.Event()

    # -- registration -------------------------------------------------------------------------
    def add_periodic(
        self, name: str, period_s: float, fn: TaskFn, *, priority: int, offset_ticks: int = 0
    ) -> None:
        every = round(period_s / self.tick_s)
        if every < 1 or abs(every * self.tick_s - period_s) > 1e-9 * max(1.0, period_s):
            raise ValueError(f"task {name}: period {period_s} s is not a whole number of ticks")
        self._add(_Task(name=name, fn=fn, priority=priority, every=every, offset=offset_ticks))

    def add_event(self, name: str, fn: TaskFn, *, priority: int) -> EventFlag:
        flag = EventFlag()
        self._add(_Task(name=name, fn=fn, priority=priority, flag=flag))
        return flag

    def _add(self, task: _Task) -> None:
        if any(t.name == task.name for t in self._tasks):
            raise ValueError(f"a task named {task.name!r} exists already")
        self._tasks.append(task)
        self._tasks.sort(key=lambda t: t.priority)

    @property
    def tick(self) -> int:
        """The index of the next tick to run."""
        return self._tick

    def task_stats(self) -> dict[str, dict[str, float]]:
        return {
            t.name: {"runs": t.runs, "errors": t.errors, "worst_s": t.worst_s} for t in self._tasks
        }

    # -- running ------------------------------------------------------------------------------
    def deadline(self, index: int) -> float:
        if self._start is None:
            self._start = self.clock.now()
        return self._start + index * self.tick_s

    def run_due(self) -> None:
        """Run every task due at the current tick, in priority order, and advance the tick."""
        self._run_tick(self._tick, self.deadline(self._tick))

    def _run_tick(self, index: int, deadline: float) -> None:
        # Runs once per tick per host, thousands of times a second on a virtual clock: locals,
        # no repeated attribute look-ups.
        tick = Tick(index=index, t=deadline, period_s=self.tick_s)
        timer = self._timer
        for task in self._tasks:
            flag = task.flag
            if flag is not None:
                if not flag.take():
                    continue
            elif task.every != 1 and (index - task.offset) % task.every != 0:
                continue
            started = timer()
            try:
                task.fn(tick)
            except Exception as exc:  # a task must never take the executive down
                task.errors += 1
                self.stats.task_errors += 1
                if self.on_error is not None:
                    self.on_error(task.name, exc)
            task.runs += 1
            spent = timer() - started
            if spent > task.worst_s:
                task.worst_s = spent
        self._tick = index + 1

    def step(self) -> None:
        """Wait for the next deadline, then run that tick's tasks."""
        clock, index = self.clock, self._tick
        deadline = self.deadline(index)
        clock.sleep_until(deadline)
        woke = clock.now()
        lateness = woke - deadline if woke > deadline else 0.0
        self._run_tick(index, deadline)
        done = clock.now()
        self.stats.record(lateness, done - woke)
        if done > deadline + self.tick_s:
            self.stats.overruns += 1
            behind = int((done - deadline) / self.tick_s)
            if behind > self.max_catchup_ticks:
                # Too far behind to catch up: restart the time line from now, keep tick indices.
                self._start = done - self._tick * self.tick_s
                self.stats.resyncs += 1

    def run(
        self,
        *,
        duration_s: float | None = None,
        until: Callable[[], bool] | None = None,
        max_ticks: int | None = None,
    ) -> None:
        """Step until stopped, `duration_s` of clock time passed, `until()` or `max_ticks`."""
        first = self._tick
        end = None if duration_s is None else self.deadline(self._tick) + duration_s
        while not self._stop.is_set():
            if max_ticks is not None and self._tick - first >= max_ticks:
                break
            if end is not None and self.deadline(self._tick) >= end - 1e-12:
                break
            if until is not None and until():
                break
            self.step()

    def stop(self) -> None:
        """Ask `run` to return after the current tick (safe from any thread or signal)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()


def try_realtime(priority: int = 50) -> str:
    """Ask Linux for SCHED_FIFO at `priority`; return a one-line message of what happened.

    Needs root, CAP_SYS_NICE or an rtprio limit; without them the loop runs normally.
    """
    if os.environ.get("OMNILAB_NO_REALTIME"):
        return "real-time scheduling disabled by OMNILAB_NO_REALTIME"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as exc:
        return f"running without real-time priority ({exc.__class__.__name__}: {exc})"
    return f"running with SCHED_FIFO priority {priority}"
