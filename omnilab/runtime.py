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

import bisect
import collections
import contextlib
import gc
import json
import math
import os
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from omnilab.errors import UsageError


class Clock(Protocol):
    """Where time comes from and how to wait for it."""

    def now(self) -> float:
        """Seconds on this clock's monotonic time line."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Return at (or just after) `deadline`."""
        ...

    def wait_until(self, deadline: float, alarm: threading.Event) -> bool:
        """Sleep until `deadline` (or a little before it: the caller's `sleep_until` takes it
        the rest of the way) or until `alarm` is set, whichever first; True if the alarm."""
        ...


# A sparse schedule's long waits end this long before the deadline, and a short nanosleep takes
# the tick to it. On this machine's VM a thread that sleeps for milliseconds wakes late: IPC-2's
# sparse scheduler, its one task due every 4 ms (`python -m bench.floor`, `sparse_wake`, 6 s
# windows alternated on a quiet machine), woke p50 120-125 us, p99 210-265 us late; waking
# 100 us early, p50 32-44 and p99 120-180 us (what is left of the wait's own Python path from
# cold caches can outlast 100 us); 200 us early, p50 40-43 and p99 70-96 us; 300, p99 86-106.
# The second wake costs next to nothing (the thread's CPU 0.021-0.035 core either way). A dense
# 1 kHz tick gains too little to pay for one more wake per tick (a bare loop: p99 127-130 ->
# 76-124 us, its CPU 0.034 -> 0.06 core), so only the sparse wait uses it.
SPARSE_PREWAKE_S = 200e-6


class WallClock:
    """The monotonic wall clock: sleeps until a deadline (an absolute-deadline nanosleep).

    The hosts only sleep: a tick thread under SCHED_FIFO (`Scheduler.run(realtime_priority=...)`)
    wakes within tens of microseconds, and one without it has its timer slack cut to 1 ns. `spin_s`
    (spin the last microseconds) is kept for benchmarks that compare: spinning 200 us of every
    1 ms tick costs a fifth of a core, which a 2-core machine shared with a console, a test suite
    and the user's own code cannot spare.
    """

    def __init__(self, spin_s: float = 0.0, prewake_s: float = SPARSE_PREWAKE_S):
        self.spin_s = max(0.0, spin_s)
        self.prewake_s = max(0.0, prewake_s)

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.monotonic() < deadline:
            pass

    def wait_until(self, deadline: float, alarm: threading.Event) -> bool:
        """Wait for `alarm` until `prewake_s` before `deadline`; the scheduler's `sleep_until`
        sleeps the rest (`SPARSE_PREWAKE_S`: a vCPU halted for milliseconds wakes late)."""
        remaining = deadline - self.prewake_s - time.monotonic()
        return remaining > 0 and alarm.wait(remaining)


class VirtualClock:
    """A clock that only moves when told to: `sleep_until` jumps straight to the deadline."""

    def __init__(self, start: float = 0.0):
        self._t = start

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline: float) -> None:
        if deadline > self._t:
            self._t = deadline

    def wait_until(self, deadline: float, alarm: threading.Event) -> bool:
        """No other thread runs on a virtual time line: nothing can ring while it jumps."""
        return False

    def advance(self, dt: float) -> None:
        self._t += dt


class EventFlag:
    """A flag set from any thread (an interrupt) and taken by the scheduler at its next tick.

    Setting it is one lock-free store; it never blocks the setter.
    """

    __slots__ = ("_set", "_waker")

    def __init__(self) -> None:
        self._set = False
        self._waker: threading.Event | None = None  # a sleeping sparse scheduler's alarm

    def set(self) -> None:
        self._set = True
        waker = self._waker
        if waker is not None:
            waker.set()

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

    # Written out, as omnilab.geometry's Pose2D (a record a tick; omnilab.kernels.RECORDS).
    def __init__(self, index: int, t: float, period_s: float) -> None:
        object.__setattr__(self, "index", index)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "period_s", period_s)


TaskFn = Callable[[Tick], None]


@dataclass
class _Task:
    name: str
    fn: TaskFn
    priority: int
    every: int = 1  # base ticks between runs (periodic)
    offset: int = 0
    flag: EventFlag | None = None  # event-triggered when set
    # Sparse schedulers only: the clock time from which the task next has work (-inf: every
    # tick it is due on, inf: none until an event or another task gives it some).
    next_due: Callable[[], float] | None = None
    runs: int = 0
    errors: int = 0
    worst_s: float = 0.0
    last_s: float = 0.0  # its wall time in the tick it last ran in
    last_tick: int = -1  # that tick's index


# Posted work runs in the tick thread's sleep, not across its wake: in one process the worker
# and the tick share the GIL, and a report's encoding on the worker (p50 0.9-1.0 ms from cold
# caches in IPC-1: the scheduler's summary 354 us, to_dict 124, JSON 341, the put 27) held it
# when the next tick woke, in 109 of IPC-1's 332 ticks that started more than 150 us late (of
# 29,000 in 30 s, idle) and 37 of IPC-2's 115 (its status, p50 0.7 ms). So a worker begins a
# stage of its work only while the tick thread sleeps with its next wake at least
# `OFFLOAD_GAP_S` away, and otherwise looks again `OFFLOAD_RETRY_S` after that wake; a stage
# that finds no such gap within `OFFLOAD_MAX_DEFER_S` runs anyway. Work that is a generator
# yields between its stages (IPC-1's report: summary, dict, JSON and put).
OFFLOAD_GAP_S = 500e-6  # a report's stage takes 100-600 us from cold caches
OFFLOAD_RETRY_S = 250e-6  # past the wake, the tick's own work (IPC-1's p50 ~100-200 us)
OFFLOAD_MAX_DEFER_S = 0.02


class Offload:
    """Work a task hands out of its tick, run in order on one worker thread of normal priority.

    The 5 Hz reports are the hosts' rarest and largest work: on a VM whose idle vCPU halts, code
    that ran 200 ms ago runs from cold caches, several times its warm cost (docs/ARCHITECTURE.md,
    budget), and one report inside a tick made it overrun. A task keeps in its tick what must
    be one tick's state (the snapshot of the bases) and posts the rest (turning frozen records
    into JSON, publishing, recording) here. Posted work may also read what only grows or only
    summarises recent ticks (the scheduler's counters and percentiles): those mean the same a
    few ticks later. Until `start` (a virtual run, a test stepping the scheduler) `post` runs
    the work at once, in the tick, so a virtual run's bytes do not depend on a thread. The
    queue is bounded: a report that finds it full is dropped and counted, never waited for.

    The worker begins each stage of posted work only in a gap of the tick thread's sleep
    (`next_wake_s`, which the scheduler keeps: when it next wakes, -inf while a tick runs, inf
    while none is scheduled); work that returns a generator is run a stage per `next()`.
    """

    def __init__(
        self,
        *,
        max_queue: int = 16,
        on_error: Callable[[str, BaseException], None] | None = None,
        timer: Callable[[], float] = time.perf_counter,
        stats: TickStats | None = None,
    ):
        self.max_queue = max_queue
        self.on_error = on_error
        self._timer = timer
        self._stats = stats  # its errors count in the scheduler's task_errors
        self._worker: _OffloadWorker | None = None
        self.task = _Task(name="offload", fn=lambda _tick: None, priority=0)  # its counters
        self.dropped = 0
        self.abandoned = 0  # posts a worker that would not stop in time never ran
        # When the tick thread next wakes on `now`'s clock [s]; written by the scheduler only.
        self.next_wake_s = math.inf
        self.now: Callable[[], float] = time.monotonic
        self.sleep: Callable[[float], None] = time.sleep
        self.deferred = 0  # times a stage waited for a gap
        self.forced = 0  # stages that found no gap within OFFLOAD_MAX_DEFER_S and ran anyway
        self.trace: TickTrace | None = None  # each stage's span, on `now`'s clock, when set

    @property
    def threaded(self) -> bool:
        return self._worker is not None

    def post(self, name: str, work: Callable[[], object]) -> None:
        """Run `work()` off the tick (at once before `start`); `name` says whose it is. Work
        that returns a generator is run to its end, in the gaps between ticks once started."""
        worker = self._worker
        if worker is None:
            self._run(name, work)
        elif len(worker.queue) >= self.max_queue:
            self.dropped += 1
        else:
            worker.queue.append((name, work))
            worker.ring.set()

    def _run(self, name: str, work: Callable[[], object], *, in_gaps: bool = False) -> None:
        task, timer = self.task, self._timer
        trace = self.trace if in_gaps else None
        if in_gaps:
            self._await_gap()
        started = timer()
        began = self.now() if trace is not None else 0.0
        spent = 0.0  # the stages' own time, not the waits between them
        try:
            stages = work()
            if isinstance(stages, Iterator):  # a generator (compiled ones are no GeneratorType)
                for _stage in stages:
                    if in_gaps:
                        spent += timer() - started
                        if trace is not None:
                            trace.stage(name, began, self.now())
                        self._await_gap()
                        started = timer()
                        if trace is not None:
                            began = self.now()
        except Exception as exc:  # a report that fails must not take its host down
            task.errors += 1
            if self._stats is not None:
                self._stats.offload_errors += 1
            if self.on_error is not None:
                with contextlib.suppress(Exception):  # nor its error's report
                    self.on_error(name, exc)
        task.runs += 1
        spent += timer() - started
        if trace is not None:
            trace.stage(name, began, self.now())
        if spent > task.worst_s:
            task.worst_s = spent

    def _await_gap(self) -> None:
        """Return once the tick thread sleeps with its next wake `OFFLOAD_GAP_S` or more away,
        or after `OFFLOAD_MAX_DEFER_S` without such a gap."""
        now, sleep = self.now, self.sleep
        t = now()
        give_up = t + OFFLOAD_MAX_DEFER_S
        waited = False
        while True:
            left = self.next_wake_s - t
            if left >= OFFLOAD_GAP_S:
                break
            if t >= give_up:
                self.forced += 1
                break
            waited = True
            # Past the coming wake and the tick's own work; while a tick runs (left -inf),
            # the same short look again.
            sleep(max(0.0, min(left, OFFLOAD_GAP_S)) + OFFLOAD_RETRY_S)
            t = now()
        if waited:
            self.deferred += 1

    def _serve(self, worker: _OffloadWorker) -> None:
        queue, ring = worker.queue, worker.ring
        while True:
            ring.wait()
            ring.clear()
            while queue:
                try:
                    name, work = queue.popleft()
                except IndexError:  # abandoned by `stop` meanwhile
                    break
                self._run(name, work, in_gaps=True)
            if worker.closing:
                return

    def start(self) -> None:
        """Serve posts on a worker thread from now on (a real process, around `Scheduler.run`)."""
        if self._worker is None:
            worker = _OffloadWorker()
            worker.thread = threading.Thread(
                target=self._serve, args=(worker,), name="offload", daemon=True
            )
            self._worker = worker
            worker.thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Serve what is queued, end the worker, and run posts at once again. A worker that
        does not end within `timeout_s` (stuck in a send) is left to end by itself with what
        it was doing; what it had not begun is dropped (`abandoned`), never run here
        beside it, so nothing runs twice at once or after its publisher closed."""
        worker = self._worker
        if worker is None:
            return
        worker.closing = True
        worker.ring.set()
        assert worker.thread is not None
        worker.thread.join(timeout_s)
        if worker.thread.is_alive():
            self.abandoned += len(worker.queue)
            worker.queue.clear()
        self._worker = None


@dataclass
class _OffloadWorker:
    """One worker's queue and flags: a later `start` never revives an older worker."""

    queue: collections.deque[tuple[str, Callable[[], object]]] = field(
        default_factory=collections.deque
    )
    ring: threading.Event = field(default_factory=threading.Event)
    closing: bool = False
    thread: threading.Thread | None = None


# Upper edges of the lateness histogram's buckets [us]; the last bucket holds the rest. The
# targets (100 us on a quiet machine, 500 us beside a CPU-bound process, the 1 ms tick) are edges.
LATE_EDGES_US: tuple[float, ...] = (
    5, 10, 20, 30, 50, 75, 100, 150, 200, 300, 500, 750, 1000,
    1500, 2000, 3000, 5000, 10000, 20000, 50000, 100000,
)  # fmt: skip


class GcWatch:
    """How long the interpreter's cyclic garbage collector held the GIL, process-wide.

    A full (generation 2) collection walks every tracked object: 13 ms for a host's 36,000
    objects here on a quiet machine, several times that beside a busy one, and any thread that
    allocates can set one off while the tick thread waits for the GIL. `freeze_heap` moves what
    the host built at start-up out of the collector's sight, so a collection walks only what
    was made since; these counters show what is left.
    """

    def __init__(self) -> None:
        self.collections = 0
        self.full_collections = 0  # generation 2
        self.max_s = 0.0
        self.total_s = 0.0
        self._began = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._began = time.perf_counter()
            return
        took = time.perf_counter() - self._began
        self.collections += 1
        self.full_collections += info.get("generation") == 2
        self.total_s += took
        if took > self.max_s:
            self.max_s = took

    def summary(self) -> dict[str, Any]:
        return {
            "gc_collections": self.collections,
            "gc_full_collections": self.full_collections,
            "gc_max_s": self.max_s,
            "gc_total_s": self.total_s,
        }


GC_WATCH = GcWatch()


def freeze_heap() -> None:
    """Collect once, then freeze every surviving object (gc.freeze) and start `GC_WATCH`.

    Called by `Scheduler.run` for a real-time run, i.e. once a host is built and before its
    first tick: the long-lived part of the heap (modules, the robot, the world, Zenoh's
    objects) is never walked again, so later collections are short (`GC_WATCH`). Not for the
    virtual run or tests, whose heap is not one host's and would never be freed.
    """
    gc.collect()
    gc.freeze()
    if GC_WATCH not in gc.callbacks:
        gc.callbacks.append(GC_WATCH)


def linear_percentiles(values: np.ndarray, percents: Sequence[float]) -> list[float]:
    """`np.percentile(values, percents)` (its default, linear method), bit for bit, from one
    `np.partition`: np.percentile's own machinery cost ~40 us a call, and every host's 5 Hz
    report asks for three of them inside its tick (py-spy: most of IPC-2's status task)."""
    n = values.size
    spots = []
    for p in percents:
        at = (p / 100) * (n - 1)  # numpy's virtual index; gamma is its fraction
        lo = math.floor(at)
        spots.append((lo, min(lo + 1, n - 1), at - lo))
    part = np.partition(values, sorted({i for lo, hi, _ in spots for i in (lo, hi)}))
    out = []
    for lo, hi, gamma in spots:
        a, b = float(part[lo]), float(part[hi])
        diff = b - a  # numpy's _lerp: from the nearer end
        out.append(b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma)
    return out


@dataclass
class TickStats:
    """Lateness of tick starts past their deadline, and overruns.

    Two views: the last 4096 ticks (percentiles for the report) and, since the start, a
    histogram of lateness on fixed edges plus totals, so that a benchmark can take two reports
    and get the lateness of the whole window between them, not only of its last seconds.
    """

    ticks: int = 0
    overruns: int = 0  # ticks that ended after the next tick's deadline, plus ticks skipped
    resyncs: int = 0  # times the schedule fell so far behind it restarted from now
    skipped_ticks: int = 0  # ticks never run because of a resync (counted in overruns too)
    task_errors: int = 0
    offload_errors: int = 0  # posted work that raised (written by the offload's thread only)
    # Each overrunning tick blamed on the longest task in it, or on its late start: "catch-up"
    # when the tick before ran into it, "wake" when not (the machine, not the host's own work).
    # Ticks given up by a resync are counted in `overruns` but not blamed.
    overrun_blame: dict[str, int] = field(default_factory=dict)
    late_max_s_total: float = 0.0
    realtime: str = "not asked"  # how the tick thread is scheduled (Scheduler.run)
    gc: GcWatch | None = None  # a real-time run's collector counters (the process's own)
    lateness_s: np.ndarray = field(default_factory=lambda: np.zeros(4096))
    busy_s: np.ndarray = field(default_factory=lambda: np.zeros(4096))
    late_hist: list[int] = field(default_factory=lambda: [0] * (len(LATE_EDGES_US) + 1))

    def record(self, lateness: float, busy: float) -> None:
        i = self.ticks % self.lateness_s.size
        self.lateness_s[i] = lateness
        self.busy_s[i] = busy
        self.ticks += 1
        if lateness > 0.0:
            self.late_hist[bisect.bisect_left(LATE_EDGES_US, lateness * 1e6)] += 1
            if lateness > self.late_max_s_total:
                self.late_max_s_total = lateness
        else:  # on time (a virtual clock's every tick): the first bin, as bisect would say
            self.late_hist[0] += 1

    def counters(self) -> dict[str, Any]:
        """The counts as one tick left them: taken on the tick thread, they agree with each
        other (every overrun blamed or skipped) when `summary` runs later on another thread."""
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "resyncs": self.resyncs,
            "skipped_ticks": self.skipped_ticks,
            "task_errors": self.task_errors + self.offload_errors,
            "overrun_blame": dict(self.overrun_blame),
            "late_max_s_total": self.late_max_s_total,
            "late_hist": list(self.late_hist),
        }

    def summary(self, counters: dict[str, Any] | None = None) -> dict[str, Any]:
        """Recent lateness percentiles [s], overrun counts and the whole-run histogram; the
        counts from `counters` (a `counters()` of the tick thread) when given, else read now."""
        c = self.counters() if counters is None else counters
        n = min(c["ticks"], self.lateness_s.size)
        whole: dict[str, Any] = {
            "realtime": self.realtime,
            **(self.gc.summary() if self.gc is not None else {}),
            "skipped_ticks": c["skipped_ticks"],
            "overrun_blame": c["overrun_blame"],
            "late_max_s_total": c["late_max_s_total"],
            "late_hist_edges_us": list(LATE_EDGES_US),
            "late_hist": c["late_hist"],
        }
        counts = {"overruns": c["overruns"], "resyncs": c["resyncs"]}
        if n == 0:
            return {
                "ticks": 0,
                **counts,
                "late_p50_s": 0.0,
                "late_p99_s": 0.0,
                "late_max_s": 0.0,
                "busy_p99_s": 0.0,
                "task_errors": c["task_errors"],
                **whole,
            }
        late = self.lateness_s[:n]
        p50, p99 = linear_percentiles(late, (50.0, 99.0))
        return {
            "ticks": c["ticks"],
            **counts,
            "late_p50_s": float(p50),
            "late_p99_s": float(p99),
            "late_max_s": float(late.max()),
            "busy_p99_s": linear_percentiles(self.busy_s[:n], (99.0,))[0],
            "task_errors": c["task_errors"],
            **whole,
        }


TICK_TRACE_ENV = "OMNILAB_TICK_TRACE"  # a folder: real hosts write their tick traces there
TRACE_TICKS = 1 << 17  # the last 131,072 ticks (2.2 min at 1 kHz; 11-13 MB for 10-16 tasks)
TRACE_JOBS = 1 << 15  # the last 32,768 offload stages (IPC-1: 15 a second) [stages]


class TickTrace:
    """Every tick as the tick thread saw it (deadline, lateness, busy time, which tasks ran and
    each one's time) and every offload stage's span on the same clock, the latest `ticks` and
    `jobs` of each, for the first `width` tasks (64 at most: a bit each).

    The report's percentiles say how late ticks were, not what the late ones had in common: a
    task in them, a tick index, a report being encoded on the worker at the deadline. A host
    keeps this only when asked (`OMNILAB_TICK_TRACE`, `Scheduler.run(trace_as=)`); it costs a
    few array writes a tick, and `python -m bench.ticktrace` reads what `save` wrote.
    """

    def __init__(self, ticks: int = TRACE_TICKS, jobs: int = TRACE_JOBS, width: int = 16) -> None:
        self.count = 0  # ticks recorded since the start (the ring holds the last `ticks`)
        self.width = min(64, width)
        self.deadline_s = np.zeros(ticks)  # on the scheduler's clock [s]
        self.late_s = np.zeros(ticks)  # [s]
        self.busy_s = np.zeros(ticks)  # the tick's tasks, wake to done [s]
        self.ran = np.zeros(ticks, dtype=np.uint64)  # bit i: the scheduler's task i ran
        # Task i's time in the tick [s], where bit i of `ran` is set (elsewhere stale).
        self.task_s = np.zeros((ticks, self.width), dtype=np.float32)
        # (the task's name, its start and end on the scheduler's clock [s])
        self.stages: collections.deque[tuple[str, float, float]] = collections.deque(maxlen=jobs)

    def tick(
        self, deadline: float, late: float, busy: float, ran: int, spent: Sequence[float] = ()
    ) -> None:
        """One tick: `ran` a bit per task, `spent` each task's time by bit [s] (0 if it did
        not run)."""
        i = self.count % self.deadline_s.size
        self.deadline_s[i] = deadline
        self.late_s[i] = late
        self.busy_s[i] = busy
        self.ran[i] = ran
        if spent:
            self.task_s[i, : len(spent)] = spent
        self.count += 1

    def stage(self, name: str, start: float, end: float) -> None:
        """One stage of offloaded work (called on the worker thread: a deque append)."""
        self.stages.append((name, start, end))

    def save(self, path: Path, task_names: Sequence[str], **meta: object) -> Path:
        """Write the rings in time order as an .npz file with the task names (bit order) and
        `meta` (JSON); returns the path."""
        n = min(self.count, self.deadline_s.size)
        order = (np.arange(n) + (self.count - n)) % self.deadline_s.size
        # One C call under the GIL: a worker that would not stop cannot append in between.
        stages = list(self.stages)
        names = sorted({s[0] for s in stages})
        path.parent.mkdir(parents=True, exist_ok=True)
        # Written aside and renamed: a host killed while writing leaves no truncated file.
        part = path.with_name(path.name + ".part")
        with part.open("wb") as out:
            np.savez(
                out,
                deadline_s=self.deadline_s[order],
                late_s=self.late_s[order],
                busy_s=self.busy_s[order],
                ran=self.ran[order],
                task_s=self.task_s[order],
                task_names=np.array(list(task_names), dtype=str),
                stage_names=np.array(names, dtype=str),
                stage_name=np.array([names.index(s[0]) for s in stages], dtype=np.int32),
                stage_start_s=np.array([s[1] for s in stages], dtype=float),
                stage_end_s=np.array([s[2] for s in stages], dtype=float),
                meta=np.array(json.dumps({"ticks_total": self.count, **meta})),
            )
        os.replace(part, path)
        return path


class Scheduler:
    """Runs registered tasks, highest priority (lowest number) first, on a base tick.

    `timer` measures each task's cost (`task_stats` worst_s): the CPU's perf_counter by default;
    a virtual-clock run passes the virtual clock's `now` so its reports stay deterministic.

    `sparse=True` is for a host with nothing to do on most ticks (IPC-2 fires a group every
    ~30 ms): ticks with no task due are not run at all. The scheduler sleeps until the first tick
    at which a periodic task is due or a task's `next_due()` time falls, or until an event flag is
    set, and then runs that tick of the same grid, so every task sees the tick times it would
    have seen on a dense schedule.
    """

    def __init__(
        self,
        clock: Clock,
        tick_s: float,
        *,
        max_catchup_ticks: int = 20,
        on_error: Callable[[str, BaseException], None] | None = None,
        timer: Callable[[], float] = time.perf_counter,
        sparse: bool = False,
        phase_s: float | None = None,
    ):
        if tick_s <= 0:
            raise ValueError("tick_s must be positive")
        if phase_s is not None and not 0.0 <= phase_s < tick_s:
            raise ValueError("phase_s must be in [0, tick_s)")
        self.clock = clock
        self.tick_s = tick_s
        # Where in each tick the deadlines fall on the clock (its time modulo tick_s), so that
        # hosts sharing a machine's clock wake in turn, not together; None: where it started.
        self.phase_s = phase_s
        self.max_catchup_ticks = max_catchup_ticks
        self.on_error = on_error
        self._timer = timer
        self.sparse = sparse
        self._waker = threading.Event() if sparse else None
        self.stats = TickStats()
        self._tasks: list[_Task] = []
        self._tick = 0
        self._start: float | None = None
        # A plain flag, not an Event: `stop` is called from signal handlers (see there).
        self._stop_asked = False
        self._run_thread: int | None = None  # threading.get_ident() of the thread in run()
        self._last_done = -math.inf  # when the last tick's tasks ended (overrun blame)
        self._mark_gaps = False  # keep `offload.next_wake_s` (a threaded run on a WallClock)
        self.offload = Offload(
            on_error=on_error, timer=timer, stats=self.stats
        )  # run(offload_thread=)
        self.trace: TickTrace | None = None  # every tick, when set (run(trace_as=))

    # -- registration -------------------------------------------------------------------------
    def add_periodic(
        self,
        name: str,
        period_s: float,
        fn: TaskFn,
        *,
        priority: int,
        offset_ticks: int = 0,
        next_due: Callable[[], float] | None = None,
    ) -> None:
        """A task every `period_s`; on a sparse scheduler `next_due` says when it has work."""
        every = round(period_s / self.tick_s)
        if every < 1 or abs(every * self.tick_s - period_s) > 1e-9 * max(1.0, period_s):
            raise ValueError(f"task {name}: period {period_s} s is not a whole number of ticks")
        self._add(
            _Task(
                name=name,
                fn=fn,
                priority=priority,
                every=every,
                offset=offset_ticks,
                next_due=next_due if self.sparse else None,
            )
        )

    def add_event(self, name: str, fn: TaskFn, *, priority: int) -> EventFlag:
        flag = EventFlag()
        flag._waker = self._waker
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

    def summary(self, counters: dict[str, Any] | None = None) -> dict[str, Any]:
        """What a host's report says of its scheduler: `TickStats.summary()` and the task table.
        Fit to run off the tick (percentiles of recent ticks, counters that only grow)."""
        return {**self.stats.summary(counters), "tasks": self.task_stats()}

    def task_stats(self) -> dict[str, dict[str, float]]:
        """Each task's runs, errors and worst wall time, and the offload worker's while it runs."""
        tasks = list(self._tasks)
        if self.offload.threaded:  # inline, its time is inside the posting task's own
            tasks.append(self.offload.task)
        out: dict[str, dict[str, float]] = {
            t.name: {"runs": t.runs, "errors": t.errors, "worst_s": t.worst_s} for t in tasks
        }
        if "offload" in out:
            out["offload"]["dropped"] = self.offload.dropped
            out["offload"]["abandoned"] = self.offload.abandoned
            out["offload"]["deferred"] = self.offload.deferred
            out["offload"]["forced"] = self.offload.forced
        return out

    # -- running ------------------------------------------------------------------------------
    def deadline(self, index: int) -> float:
        if self._start is None:
            self._start = self._on_phase(self.clock.now())
        return self._start + index * self.tick_s

    def _on_phase(self, start: float) -> float:
        """The time line's start moved on to the next instant of the clock at `phase_s`."""
        phase = self.phase_s
        if phase is None:
            return start
        return phase + math.ceil((start - phase) / self.tick_s - 1e-9) * self.tick_s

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
            elif task.next_due is not None and task.next_due() > deadline + 1e-9:
                continue  # sparse: nothing for it to do yet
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
            task.last_s = spent
            task.last_tick = index
            if spent > task.worst_s:
                task.worst_s = spent
        self._tick = index + 1

    def _blame(self, index: int, lateness: float, *, catching_up: bool) -> None:
        """Count an overrun against the longest task of tick `index`, or its late start: the
        previous tick's overrun ("catch-up") or the wake itself ("wake")."""
        culprit, longest = ("catch-up" if catching_up else "wake"), lateness
        for task in self._tasks:
            if task.last_tick == index and task.last_s > longest:
                culprit, longest = task.name, task.last_s
        blame = self.stats.overrun_blame
        blame[culprit] = blame.get(culprit, 0) + 1

    def _trace_tick(
        self, trace: TickTrace, index: int, deadline: float, late: float, busy: float
    ) -> None:
        """Tick `index` into `trace`: bit i and its time for each task i (priority order) that
        ran in it."""
        mask = 0
        spent = [0.0] * min(len(self._tasks), trace.width)
        for i in range(len(spent)):
            task = self._tasks[i]
            if task.last_tick == index:
                mask |= 1 << i
                spent[i] = task.last_s
        trace.tick(deadline, late, busy, mask, spent)

    def _next_index(self, index: int) -> int:
        """Sparse: the first tick from `index` on at which some task is due (events aside)."""
        if self._start is None:
            return index
        best = index + max(1, round(1.0 / self.tick_s))  # wake at least once a second
        start, tick_s = self._start, self.tick_s
        for task in self._tasks:
            if task.flag is not None:
                if task.flag.is_set:
                    return index
                continue
            if task.next_due is not None:
                due = task.next_due()
                if due == math.inf:
                    continue
                ahead = (due - start) / tick_s - index  # ticks from `index` (-inf: due now)
                k = index if ahead <= 1e-6 else index + math.ceil(ahead - 1e-6)
            else:
                k = index
            if task.every != 1:  # the first run of its own grid at or after k
                k += (task.offset - k) % task.every
            if k < best:
                best = k
                if k == index:
                    return index
        return best

    def _sleep_sparse(self, index: int, limit: int | None = None) -> int:
        """Sleep until the next tick with work, or an event flag; return the tick to run."""
        waker, clock = self._waker, self.clock
        assert waker is not None  # sparse schedulers have one
        waker.clear()  # before looking at the flags: one set after the look wakes the wait
        target = self._next_index(index)
        if limit is not None:
            target = min(target, limit)
        if self._mark_gaps:
            self.offload.next_wake_s = self.deadline(target)
        if not clock.wait_until(self.deadline(target), waker):
            return target
        # An interrupt came first: serve it at the next tick of the grid, as a dense schedule.
        early = math.ceil((clock.now() - self.deadline(0)) / self.tick_s - 1e-9)
        return min(max(index, early), target)

    def step(self, *, before: int | None = None) -> None:
        """Wait for the next deadline, then run that tick's tasks.

        `before`: a sparse schedule whose next work falls at or after this tick index returns
        with the tick set there instead (the end of a `run(duration_s=...)`).
        """
        clock, index = self.clock, self._tick
        if self._waker is not None:
            index = self._sleep_sparse(index, before)
            if before is not None and index >= before:
                self._tick = before
                return
        deadline = self.deadline(index)
        mark_gaps = self._mark_gaps
        if mark_gaps:
            self.offload.next_wake_s = deadline
        clock.sleep_until(deadline)
        if mark_gaps:
            self.offload.next_wake_s = -math.inf  # the tick runs: no gap for the worker
        woke = clock.now()
        lateness = woke - deadline if woke > deadline else 0.0
        self._run_tick(index, deadline)
        done = clock.now()
        self.stats.record(lateness, done - woke)
        trace = self.trace
        if trace is not None:
            self._trace_tick(trace, index, deadline, lateness, done - woke)
        if done > deadline + self.tick_s:
            self.stats.overruns += 1
            self._blame(index, lateness, catching_up=self._last_done > deadline)
            behind = int((done - deadline) / self.tick_s)
            if behind > self.max_catchup_ticks:
                # Too far behind to catch up: restart the time line from now, keep tick indices.
                # The deadlines given up are missed too: count them as overruns. `behind`
                # deadlines have passed by now; the next tick runs now, on the new time line,
                # in the place of the last of them: behind - 1 are never run, so that ticks run
                # plus ticks skipped is the deadlines a window held.
                self._start = self._on_phase(done - self._tick * self.tick_s)
                self.stats.resyncs += 1
                self.stats.skipped_ticks += behind - 1
                self.stats.overruns += behind - 1
        self._last_done = done

    def run(
        self,
        *,
        duration_s: float | None = None,
        until: Callable[[], bool] | None = None,
        max_ticks: int | None = None,
        realtime_priority: int | None = None,
        offload_thread: bool = False,
        trace_as: str | None = None,
    ) -> None:
        """Step until stopped, `duration_s` of clock time passed, `until()` or `max_ticks`.

        With `realtime_priority` the calling thread (the tick thread, and only it) asks for
        SCHED_FIFO for the run (`realtime_thread`) and gives it back at the end. With
        `offload_thread` what tasks post to `offload` runs on its worker thread (started before
        the tick thread takes real-time priority, so it never has it) until the run ends.
        With `trace_as` (the host's name) and `OMNILAB_TICK_TRACE` naming a folder, every tick
        and offload stage is traced (`TickTrace`) and written there as NAME-PID.npz at the end.
        """
        restore = None
        self._run_thread = threading.get_ident()
        folder = os.environ.get(TICK_TRACE_ENV, "") if trace_as is not None else ""
        if folder:
            self.trace = self.offload.trace = TickTrace(width=len(self._tasks))
        try:
            if offload_thread:
                self.offload.start()
                # The worker keeps to the gaps between ticks on the wall clock it shares.
                self._mark_gaps = isinstance(self.clock, WallClock)
                self.offload.now = self.clock.now
            if realtime_priority is not None:
                freeze_heap()
                self.stats.gc = GC_WATCH
                restore, self.stats.realtime = enter_realtime(realtime_priority)
            first = self._tick
            end = None if duration_s is None else self.deadline(self._tick) + duration_s
            end_index = (
                None if duration_s is None else first + math.ceil(duration_s / self.tick_s - 1e-9)
            )
            while not self._stop_asked:
                if max_ticks is not None and self._tick - first >= max_ticks:
                    break
                if end is not None and self.deadline(self._tick) >= end - 1e-12:
                    break
                if until is not None and until():
                    break
                self.step(before=end_index)
        finally:
            if restore is not None:
                restore()
            self._mark_gaps = False
            self.offload.next_wake_s = math.inf  # no tick to keep clear of any more
            self.offload.stop()
            if folder and self.trace is not None:
                self._save_trace(Path(folder) / f"{trace_as}-{os.getpid()}.npz", str(trace_as))

    def _save_trace(self, path: Path, host: str) -> None:
        trace = self.trace
        assert trace is not None
        try:
            trace.save(path, [t.name for t in self._tasks], host=host, tick_s=self.tick_s)
        except Exception as exc:  # the run is over: a trace that cannot be written is only lost
            print(f"omnilab: tick trace not written to {path}: {exc}", file=sys.stderr)

    def stop(self) -> None:
        """Ask `run` to return after the current tick: safe from any thread and from a signal
        handler.

        Python runs a signal handler on the main thread between two bytecodes, which may be
        inside the sparse sleep's `Event.wait` on the same thread while it holds the event's
        lock: an `Event.set` there waits for that lock forever (`omnilab up --no-console` hung
        so on SIGTERM). So the request is a plain flag, and only another thread rings the waker
        to end a sparse sleep at once; the loop's own thread (a task, or a signal on the main
        thread) is awake already, or wakes at its next due tick (at most a second).
        """
        self._stop_asked = True
        # Before `run` (a signal during start-up, on the main thread) there is no sleep to end,
        # and a second signal inside the first one's `Event.set` would wait for its lock forever
        # (a SIGTERM'd IPC-2 hung so while importing scipy).
        running = self._run_thread is not None
        if self._waker is not None and running and threading.get_ident() != self._run_thread:
            self._waker.set()

    @property
    def stopping(self) -> bool:
        return self._stop_asked


# -- real-time scheduling of the tick thread ------------------------------------------------------

_PR_SET_TIMERSLACK = 29  # linux/prctl.h
REALTIME_SWITCH_INTERVAL_S = 0.0002  # how long another thread may keep the GIL from the tick


def _set_timer_slack(ns: int) -> bool:
    """Cut this thread's timer slack (default 50 us: every sleep may end that much late)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(_PR_SET_TIMERSLACK, ns, 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


OTHER_THREADS_NICE = -20  # the host's normal threads while its tick thread is real-time

# The CPU wake latency a real-time host asks of the kernel for as long as its tick runs (Linux
# PM QoS: an open /dev/cpu_dma_latency holding a 32-bit value, dropped when it is closed or the
# process ends; cyclictest does the same). On this machine's KVM an idle vCPU halts, and the
# hypervisor wakes it late: an empty 1 kHz FIFO tick, 6 s windows alternated, p99 120-510 us
# free, 47-95 us with 0 held; the platform, bench.platform --quick alternated, quiet: world
# p99 150 -> 75-100 us, IPC-2 150-200 -> 100-150, IPC-1 100-150 -> 50-100, each host's CPU the
# same (an idle CPU polling is the kernel's idle, not a process's time). The price is power: a
# CPU that may not sleep deeply draws more, which a laptop on battery may not want, so
# OMNILAB_CPU_WAKE_LATENCY_US sets the value (microseconds; 0 polls, a few tens still let a
# laptop's shallow sleep states in) or "off" (no request).
CPU_WAKE_LATENCY_ENV = "OMNILAB_CPU_WAKE_LATENCY_US"
CPU_WAKE_LATENCY_US = 0
PM_QOS_DEVICE = "/dev/cpu_dma_latency"
_MAX_WAKE_LATENCY_US = 2_000_000_000  # the kernel's PM_QOS_DEFAULT_VALUE: no constraint


def cpu_wake_latency_request(environ: Mapping[str, str] | None = None) -> int | None:
    """The wake latency [us] to hold, from `CPU_WAKE_LATENCY_ENV` (None: "off"); a value that
    is neither raises UsageError naming the variable."""
    raw = (os.environ if environ is None else environ).get(CPU_WAKE_LATENCY_ENV)
    if raw is None or raw.strip() == "":
        return CPU_WAKE_LATENCY_US
    text = raw.strip().lower()
    if text == "off":
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= _MAX_WAKE_LATENCY_US:
        raise UsageError(
            f"{CPU_WAKE_LATENCY_ENV}={raw!r}: expected 'off' or a whole number of microseconds "
            f"from 0 to {_MAX_WAKE_LATENCY_US}"
        )
    return value


def hold_cpu_wake_latency(
    environ: Mapping[str, str] | None = None, device: str = PM_QOS_DEVICE
) -> tuple[Callable[[], None], str]:
    """Ask the kernel to keep every CPU within the requested wake latency until the returned
    release is called (or the process ends); a few words on what happened. Never raises: a
    host that cannot have it ticks on without it, and says why."""
    try:
        value = cpu_wake_latency_request(environ)
    except UsageError as exc:
        return _nothing, f"no CPU wake latency held ({exc})"
    if value is None:
        return _nothing, f"no CPU wake latency held ({CPU_WAKE_LATENCY_ENV}=off)"
    try:
        fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        return _nothing, f"no CPU wake latency held ({device}: {exc.strerror or exc})"
    try:
        os.write(fd, struct.pack("=i", value))
    except OSError as exc:
        os.close(fd)
        return _nothing, f"no CPU wake latency held ({device}: {exc.strerror or exc})"

    def release() -> None:
        with contextlib.suppress(OSError):
            os.close(fd)

    return release, f"CPU wake latency held at {value} us"


def _nothing() -> None:
    return None


def _raise_other_threads(nice: int) -> tuple[Callable[[], None], str]:
    """Set every other thread of this process, and through inheritance the threads they start
    later, to `nice`; returns how to undo it and a few words on what happened.

    Linux keeps a nice value per thread (setpriority with a thread id acts on that thread
    only); a thread that cannot be raised (no CAP_SYS_NICE, a thread gone meanwhile) is left
    as it was.
    """
    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return _nothing, "other threads left at their priority (no /proc/self/task)"
    old: dict[int, int] = {}
    refused = 0
    for tid in tids:
        if tid == me:
            continue
        try:
            was = os.getpriority(os.PRIO_PROCESS, tid)
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:
            refused += 1
            continue
        old[tid] = was

    def undo() -> None:
        for tid, was in old.items():
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, tid, was)

    said = f"its {len(old)} other threads at nice {nice}"
    return undo, said + (f" ({refused} refused)" if refused else "")


def enter_realtime(priority: int) -> tuple[Callable[[], None], str]:
    """SCHED_FIFO at `priority` for the calling thread only; returns how to undo it.

    Only the tick thread asks: Zenoh's threads and any thread started later by the tick thread
    (SCHED_RESET_ON_FORK) stay at normal priority, so a real-time thread never spins the CPU
    away from them; the interpreter's switch interval is cut to `REALTIME_SWITCH_INTERVAL_S` so
    that a thread holding the GIL hands it over soon. Handing it over needs a CPU, though: a
    normal thread that holds the GIL when the tick wakes and is preempted by a CPU-bound
    neighbour keeps the tick waiting for that neighbour's time slice (beside two busy
    processes the world missed ticks by 50-100 ms, 95 times in 40 s). So the process's other
    threads get the highest normal weight, nice `OTHER_THREADS_NICE` (`_raise_other_threads`):
    still not real-time, but first in line for a CPU among normal threads, and the kernel is
    asked to keep idle CPUs quick to wake (`hold_cpu_wake_latency`). Without root,
    CAP_SYS_NICE or an rtprio limit (or with OMNILAB_NO_REALTIME set) the thread runs at normal
    priority with a 1 ns timer slack. The message says which happened.
    """
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(min(old_interval, REALTIME_SWITCH_INTERVAL_S))
    _set_timer_slack(1)
    policy = None
    undo_nice: Callable[[], None] = _nothing
    release_wake: Callable[[], None] = _nothing
    if os.environ.get("OMNILAB_NO_REALTIME"):
        status = "real-time scheduling disabled by OMNILAB_NO_REALTIME (timer slack 1 ns)"
    else:
        try:
            policy = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(
                0,
                os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0),
                os.sched_param(priority),
            )
            status = f"tick thread at SCHED_FIFO priority {priority}"
            undo_nice, raised = _raise_other_threads(OTHER_THREADS_NICE)
            status += f", {raised}"
            release_wake, held = hold_cpu_wake_latency()
            status += f", {held}"
        except (AttributeError, PermissionError, OSError) as exc:
            policy = None
            status = (
                f"tick thread without real-time priority ({exc.__class__.__name__}: {exc}; "
                "timer slack 1 ns)"
            )

    def restore() -> None:
        sys.setswitchinterval(old_interval)
        release_wake()
        undo_nice()
        if policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy[0], policy[1])

    return restore, status


def try_realtime(priority: int = 50) -> str:
    """Whether real-time scheduling can be had, without taking it (the tick thread takes it
    in `Scheduler.run(realtime_priority=...)`); a one-line message for the host's log."""
    if os.environ.get("OMNILAB_NO_REALTIME"):
        return "real-time scheduling disabled by OMNILAB_NO_REALTIME"
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    except (AttributeError, OSError) as exc:
        return f"no SCHED_FIFO here ({exc})"
    if not lo <= priority <= hi:
        return f"SCHED_FIFO priority {priority} outside {lo}..{hi}"
    return f"the tick thread will ask for SCHED_FIFO priority {priority}"


def wait_for_stop(duration_s: float | None = None, poll_s: float = 0.2) -> None:
    """Block the main thread until SIGINT or SIGTERM (or `duration_s`), then give the signals'
    handlers back: the whole life of a process whose work runs in callbacks (the viewers'
    servers). The handler only sets a flag that the main thread polls between sleeps: an
    `Event.set` in a handler can wait forever for the lock of the very `Event.wait` it
    interrupted (see `Scheduler.stop`)."""
    import signal

    stopped = [False]

    def stop(_sig: int, _frame: Any) -> None:
        stopped[0] = True

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stopped[0]:
            left = poll_s if deadline is None else min(poll_s, deadline - time.monotonic())
            if left <= 0:
                return
            time.sleep(left)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
