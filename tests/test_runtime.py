"""The runtime scheduler: priority order, periods, event tasks, absolute deadlines, and that
wall-clock pacing sleeps rather than spins."""

from __future__ import annotations

import math
import re
import resource
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from omnilab.runtime import (
    OFFLOAD_GAP_S,
    OFFLOAD_MAX_DEFER_S,
    OFFLOAD_RETRY_S,
    TICK_TRACE_ENV,
    Offload,
    Scheduler,
    Tick,
    TickTrace,
    VirtualClock,
    WallClock,
    linear_percentiles,
)


def test_tasks_run_in_priority_order_at_their_periods():
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    log: list[tuple[int, str]] = []
    # Registered out of order on purpose: priority, not registration, decides.
    sched.add_periodic("report", 0.200, lambda t: log.append((t.index, "report")), priority=30)
    sched.add_periodic("servo", 0.001, lambda t: log.append((t.index, "servo")), priority=10)
    sched.add_periodic("kinematics", 0.010, lambda t: log.append((t.index, "kin")), priority=5)
    sched.run(max_ticks=401)
    servo = [i for i, name in log if name == "servo"]
    kin = [i for i, name in log if name == "kin"]
    report = [i for i, name in log if name == "report"]
    assert servo == list(range(401))
    assert kin == list(range(0, 401, 10))  # every 10th tick
    assert report == [0, 200, 400]  # every 200th tick
    # Within tick 200 the kinematics (priority 5) runs before servo (10) before report (30).
    assert [name for i, name in log if i == 200] == ["kin", "servo", "report"]


def test_offset_spreads_tasks_over_ticks():
    sched = Scheduler(VirtualClock(), 0.001)
    seen: list[int] = []
    sched.add_periodic("x", 0.010, lambda t: seen.append(t.index), priority=1, offset_ticks=3)
    sched.run(max_ticks=30)
    assert seen == [3, 13, 23]


def test_periods_must_be_whole_ticks_and_names_unique():
    sched = Scheduler(VirtualClock(), 0.001)
    with pytest.raises(ValueError, match="not a whole number of ticks"):
        sched.add_periodic("bad", 0.0015, lambda t: None, priority=1)
    sched.add_periodic("a", 0.001, lambda t: None, priority=1)
    with pytest.raises(ValueError, match="exists already"):
        sched.add_periodic("a", 0.002, lambda t: None, priority=1)


def test_event_task_runs_once_at_the_next_tick_after_its_flag():
    sched = Scheduler(VirtualClock(), 0.001)
    served: list[int] = []
    flag = sched.add_event("rx", lambda t: served.append(t.index), priority=1)
    sched.run(max_ticks=5)
    assert served == []
    flag.set()
    flag.set()  # two interrupts before the tick: one service drains both
    sched.run(max_ticks=3)
    assert served == [5]


def test_event_flag_set_from_another_thread_is_served():
    sched = Scheduler(WallClock(), 0.001)
    served = threading.Event()
    flag = sched.add_event("rx", lambda t: served.set(), priority=1)
    setter = threading.Timer(0.02, flag.set)
    setter.start()
    try:
        sched.run(until=served.is_set, duration_s=2.0)
    finally:
        setter.cancel()
    assert served.is_set()


def test_virtual_clock_deadlines_are_absolute_and_deterministic():
    clock = VirtualClock(start=100.0)
    sched = Scheduler(clock, 0.001)
    times: list[float] = []
    sched.add_periodic("t", 0.001, lambda t: times.append(t.t), priority=1)
    sched.run(duration_s=1.0)
    # Deadline k is start + k * tick exactly: no accumulated drift from summing periods.
    assert len(times) == 1000
    assert times == [100.0 + k * 0.001 for k in range(1000)]
    assert clock.now() == pytest.approx(100.999)


def test_virtual_run_is_much_faster_than_real_time():
    sched = Scheduler(VirtualClock(), 0.001)
    sched.add_periodic("t", 0.001, lambda t: None, priority=1)
    started = time.perf_counter()
    sched.run(duration_s=10.0)  # ten simulated seconds
    assert time.perf_counter() - started < 10.0 / 2  # at least twice real time, far more in fact


def test_wall_clock_ticks_keep_absolute_deadlines_and_sleep_rather_than_spin():
    sched = Scheduler(WallClock(spin_s=0.0), 0.001)
    ticks: list[Tick] = []
    sched.add_periodic("t", 0.001, ticks.append, priority=1)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    wall0 = time.monotonic()
    sched.run(duration_s=0.5)
    wall = time.monotonic() - wall0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    assert len(ticks) == 500
    start = ticks[0].t
    assert all(t.t == pytest.approx(start + t.index * 0.001, abs=1e-12) for t in ticks)
    assert wall >= 0.499  # it cannot finish before the last deadline
    # Sleeping pacing: far from a whole core (spinning would make cpu close to wall).
    assert cpu < 0.6 * wall, f"pacing used {cpu:.3f} s of CPU in {wall:.3f} s"
    summary = sched.stats.summary()
    assert summary["ticks"] == 500


def test_a_failing_task_is_counted_and_the_others_keep_running():
    errors: list[str] = []
    sched = Scheduler(VirtualClock(), 0.001, on_error=lambda name, exc: errors.append(name))
    ran: list[int] = []

    def broken(tick: Tick) -> None:
        raise RuntimeError("boom")

    sched.add_periodic("broken", 0.001, broken, priority=1)
    sched.add_periodic("fine", 0.001, lambda t: ran.append(t.index), priority=2)
    sched.run(max_ticks=3)
    assert ran == [0, 1, 2]
    assert errors == ["broken"] * 3
    assert sched.stats.task_errors == 3
    assert sched.task_stats()["broken"]["errors"] == 3


def test_overruns_are_counted_when_work_exceeds_the_tick():
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    # A task that takes 2.5 ticks of (virtual) time on tick 3 only.
    sched.add_periodic(
        "slow", 0.001, lambda t: clock.advance(0.0025) if t.index == 3 else None, priority=1
    )
    sched.run(max_ticks=10)
    # Tick 3 runs 3.0 -> 5.5 ms, past tick 4's deadline (4 ms): a miss. Tick 4 then starts late
    # at 5.5 ms and ends past its next deadline (5 ms): a second miss. Tick 5 ends at 5.5 < 6 ms.
    assert sched.stats.overruns == 2
    assert sched.stats.resyncs == 0


def test_each_overrun_is_blamed_on_its_longest_task_or_its_late_start():
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001, timer=clock.now)  # task costs on the virtual clock
    # Tick 3: "slow" takes 2.5 ticks, "quick" 0.1. Tick 7 starts 1.2 ms late (a late wake: what
    # a stolen vCPU does), then runs 0.1 ms of "quick".
    sched.add_periodic(
        "slow", 0.001, lambda t: clock.advance(0.0025) if t.index == 3 else None, priority=1
    )
    sched.add_periodic(
        "quick", 0.001, lambda t: clock.advance(0.0001) if t.index in (3, 7) else None, priority=2
    )
    sched.run(max_ticks=7)
    clock.advance(0.0022)  # from tick 6's deadline (6 ms) to 8.2 ms: 1.2 ms past tick 7's
    sched.step()
    # Tick 3 ends at 3 + 2.5 + 0.1 = 5.6 ms, after tick 4's deadline: the slow task's. Tick 4
    # starts at 5.6 ms because tick 3 ran into it, and ends after 5 ms: a catch-up. Tick 5 ends
    # at 5.6 < 6 ms. Tick 7 starts 8.2 - 7 = 1.2 ms late, longer than its 0.1 ms "quick", and
    # the tick before it ended on time: the wake's.
    assert sched.stats.overruns == 3
    assert sched.stats.overrun_blame == {"slow": 1, "catch-up": 1, "wake": 1}
    assert sched.stats.summary()["overrun_blame"] == {"slow": 1, "catch-up": 1, "wake": 1}


def test_offload_runs_at_once_until_started_then_in_order_on_its_thread():
    sched = Scheduler(WallClock(), 0.001)
    sched.offload.max_queue = 64  # a slow worker on a loaded machine must not drop any here
    ran: list[tuple[str, str]] = []

    def work(tag: str) -> None:
        ran.append((tag, threading.current_thread().name))

    sched.offload.post("report", lambda: work("before"))
    assert ran == [("before", threading.current_thread().name)]  # inline: the tick's thread
    assert "offload" not in sched.task_stats()  # inline, its time is the posting task's

    def post(tick: Tick) -> None:
        sched.offload.post("r", lambda: work(str(tick.index)))
        if tick.index == 0:
            assert "offload" in sched.task_stats()  # while it runs on its thread

    sched.add_periodic("post", 0.001, post, priority=1)
    sched.run(max_ticks=20, offload_thread=True)
    assert sched.stats.task_errors == 0  # the assertion inside the task held
    # run() ends by serving what was queued: every tick's post ran, in order, on the worker.
    assert [tag for tag, _ in ran[1:]] == [str(i) for i in range(20)]
    assert {thread for _, thread in ran[1:]} == {"offload"}
    assert not sched.offload.threaded  # after the run: inline again
    task = sched.offload.task
    assert task.runs == 21 and task.errors == 0 and sched.offload.dropped == 0


def test_offload_queue_is_bounded_and_a_failing_post_is_counted_and_survived():
    errors: list[str] = []

    def on_error(name: str, exc: BaseException) -> None:
        errors.append(name)
        raise OSError("the log is gone")  # a failing error report must not end the worker

    sched = Scheduler(WallClock(), 0.001, on_error=on_error)
    gate = threading.Event()
    sched.offload.max_queue = 3
    sched.offload.start()
    try:
        sched.offload.post("bad", lambda: 1 / 0)  # raises on the worker
        sched.offload.post("block", lambda: gate.wait(5.0))  # then holds the worker
        deadline = time.monotonic() + 5.0
        while sched.offload._worker.queue and time.monotonic() < deadline:  # type: ignore[union-attr]
            time.sleep(0.001)  # until the worker took both
        for _ in range(5):  # 3 fit in the queue, 2 are dropped, never waited for
            sched.offload.post("report", lambda: None)
        assert sched.offload.dropped == 2
        gate.set()
    finally:
        sched.offload.stop()
    assert errors == ["bad"]
    task = sched.offload.task
    assert task.runs == 5 and task.errors == 1 and sched.offload.abandoned == 0
    assert sched.stats.summary()["task_errors"] == 1  # counted with the tasks' errors


def test_offload_stop_leaves_a_stuck_worker_and_never_runs_its_queue_beside_it():
    sched = Scheduler(WallClock(), 0.001)
    gate = threading.Event()
    ran: list[str] = []
    sched.offload.start()
    sched.offload.post("stuck", lambda: gate.wait(5.0))  # a send that hangs
    sched.offload.post("after", lambda: ran.append("after"))
    time.sleep(0.05)
    sched.offload.stop(timeout_s=0.1)
    # The worker did not end in time: what it had not begun is dropped and counted, not run
    # here beside it (it might still be using a publisher the host is about to close).
    assert sched.offload.abandoned == 1 and ran == []
    assert not sched.offload.threaded
    sched.offload.post("inline", lambda: ran.append("inline"))  # inline again, at once
    assert ran == ["inline"]
    gate.set()


class TickModel:
    """A 1 kHz tick thread as the worker sees it: each tick runs `busy_s` from its deadline,
    then sleeps; `sleep` moves a fake clock on and keeps `offload.next_wake_s` as the
    scheduler would (-inf while a tick runs, else the next deadline)."""

    def __init__(self, offload: Offload, t_s: float, busy_s: float = 150e-6):
        self.offload, self.t, self.busy_s = offload, t_s, busy_s
        self.sleeps: list[float] = []
        offload.now = lambda: self.t
        offload.sleep = self.sleep
        self._mark()

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt
        self._mark()

    def _mark(self) -> None:
        into = self.t % 0.001
        self.offload.next_wake_s = -math.inf if into < self.busy_s else self.t - into + 0.001


def test_offload_stage_begins_only_in_a_gap_of_the_ticks_sleep() -> None:
    """A stage starts only while the tick thread sleeps with its next wake OFFLOAD_GAP_S
    (500 us) or more away: in the worker's GIL the tick would wait for the stage."""
    offload = Offload()
    model = TickModel(offload, t_s=0.0001)  # posted inside tick 0 (it runs 0-150 us)
    offload._await_gap()
    # The tick runs: look again in OFFLOAD_RETRY_S (250 us); at 350 us the next wake (1 ms)
    # is 650 us away: the stage begins then.
    assert model.sleeps == [pytest.approx(OFFLOAD_RETRY_S)]
    assert model.t == pytest.approx(0.00035)
    model.t, model.sleeps = 0.0006, []
    model._mark()
    offload._await_gap()
    # At 600 us the wake is 400 us away: sleep past it (400 + 250 us, to 1.25 ms, tick 1 ended
    # at 1.15 ms) and begin with 750 us to the next wake.
    assert model.sleeps == [pytest.approx(0.0004 + OFFLOAD_RETRY_S)]
    assert model.t == pytest.approx(0.00125)
    assert offload.deferred == 2 and offload.forced == 0
    model.t, model.sleeps = 0.0002, []  # a gap at once: no wait, not counted
    model._mark()
    offload._await_gap()
    assert model.sleeps == [] and offload.deferred == 2


def test_offload_stage_that_finds_no_gap_runs_after_the_longest_deferral() -> None:
    offload = Offload()
    model = TickModel(offload, t_s=0.0, busy_s=0.001)  # ticks that never sleep
    offload._await_gap()
    assert model.t >= OFFLOAD_MAX_DEFER_S
    assert model.t < OFFLOAD_MAX_DEFER_S + OFFLOAD_RETRY_S + 1e-9  # one look past it at most
    assert offload.forced == 1


def test_offload_runs_a_generators_stages_each_in_a_gap_and_inline_all_at_once() -> None:
    log: list[str] = []
    model: TickModel | None = None
    began: list[float] = []

    def stage(name: str) -> None:
        log.append(name)
        if model is not None:
            began.append(model.t)
            model.t += 300e-6  # each stage takes 300 us

    def report() -> Iterator[None]:
        stage("summary")
        yield
        stage("dict")
        yield
        stage("json")

    inline = Offload()
    inline.post("report", report)  # before start (a virtual run): every stage now, in order
    assert log == ["summary", "dict", "json"] and inline.task.runs == 1
    log.clear()
    offload = Offload()
    model = TickModel(offload, t_s=0.0001)  # posted inside tick 0 (it runs 0-150 us)
    offload._run("report", report, in_gaps=True)
    assert log == ["summary", "dict", "json"] and offload.task.runs == 1
    # 350 us: 650 to the wake, the summary (to 650 us); 350 us to the wake: past it, the dict at
    # 1.25 ms (to 1.55), 450 to the wake: past it again, the JSON at 2.25 ms.
    assert began == [pytest.approx(x) for x in (0.00035, 0.00125, 0.00225)]
    assert all(0.001 - (t % 0.001) >= OFFLOAD_GAP_S for t in began)


def test_scheduler_tells_its_worker_when_the_tick_thread_next_wakes() -> None:
    sched = Scheduler(WallClock(), 0.001)
    seen: list[float] = []
    sched.add_periodic("look", 0.001, lambda t: seen.append(sched.offload.next_wake_s), priority=1)
    workers: list[int] = []  # the thread each post ran on

    def look_from_worker() -> None:
        workers.append(threading.get_ident())

    sched.add_periodic(
        "post", 0.01, lambda t: sched.offload.post("look", look_from_worker), priority=2
    )
    sched.run(duration_s=0.1, offload_thread=True)
    assert seen and all(w == -math.inf for w in seen)  # inside a tick: no gap
    # Every post ran, on the worker, not the tick thread (each in its gap: the deciding itself
    # is held to the gaps of a modelled tick above; a real machine may preempt the worker).
    assert len(workers) == 10 and threading.get_ident() not in workers
    assert sched.offload.next_wake_s == math.inf  # the run is over: nothing to keep clear of
    virtual = Scheduler(VirtualClock(), 0.001)  # no worker: never marked
    virtual.add_periodic(
        "look", 0.001, lambda t: seen.append(virtual.offload.next_wake_s), priority=1
    )
    seen.clear()
    virtual.run(duration_s=0.01)
    assert seen == [math.inf] * 10


def test_a_traced_run_writes_every_tick_and_each_offload_stage_on_one_clock(
    tmp_path, monkeypatch
) -> None:
    # A real run on the wall clock with OMNILAB_TICK_TRACE set: 0.1 s of a 1 ms tick is 100
    # ticks; "servo" runs in each, "kinematics" (every 10th tick) in ticks 0, 10, ..., 90, so
    # the trace's task bits say so tick by tick, and kinematics' time (it works 200 us) in each
    # of its ticks; the report posted at tick 50 is a generator of two stages, each traced once,
    # after that tick's deadline, on the deadlines' clock.
    monkeypatch.setenv(TICK_TRACE_ENV, str(tmp_path / "traces"))
    # Late ticks catch up, never resync: the 100 ticks stay 100 on a loaded machine too.
    sched = Scheduler(WallClock(), 0.001, max_catchup_ticks=10**6)
    sched.add_periodic("servo", 0.001, lambda t: None, priority=2)

    def kinematics(_tick: Tick) -> None:
        end = time.perf_counter() + 200e-6
        while time.perf_counter() < end:
            pass

    sched.add_periodic("kinematics", 0.01, kinematics, priority=1)

    def report() -> Iterator[None]:
        yield  # the summary; then the JSON
        return

    sched.add_periodic(
        "report", 0.1, lambda t: sched.offload.post("report", report), priority=3, offset_ticks=50
    )
    sched.run(duration_s=0.1, offload_thread=True, trace_as="host")
    (written,) = (tmp_path / "traces").glob("host-*.npz")
    with np.load(written) as trace:
        names = list(trace["task_names"])
        ran = trace["ran"]
        task_s = trace["task_s"]
        deadline = trace["deadline_s"]
        stages = trace["stage_start_s"], trace["stage_end_s"]
        stage_names = list(trace["stage_names"][trace["stage_name"]])
    assert names == ["kinematics", "servo", "report"]  # priority order: bit 0, 1, 2
    assert ran.size == 100 and np.allclose(np.diff(deadline), 0.001)
    kin, servo, rep = (ran >> np.uint64(b) & np.uint64(1) for b in (0, 1, 2))
    assert servo.all() and list(np.flatnonzero(kin)) == list(range(0, 100, 10))
    assert np.all(task_s[kin == 1, 0] >= 200e-6) and np.median(task_s[:, 1]) < 200e-6
    assert list(np.flatnonzero(rep)) == [50]
    assert stage_names == ["report", "report"]
    assert np.all(stages[0] >= deadline[50]) and np.all(stages[1] >= stages[0])


def test_the_trace_ring_keeps_the_latest_ticks_in_time_order(tmp_path) -> None:
    trace = TickTrace(ticks=16, jobs=4)
    for k in range(40):  # the ring wraps twice and a half
        trace.tick(deadline=k * 0.001, late=k * 1e-6, busy=0.0, ran=k % 3)
    for k in range(6):
        trace.stage("report", k * 0.01, k * 0.01 + 0.0005)
    path = trace.save(tmp_path / "t.npz", ["a", "b"], host="test")
    with np.load(path) as saved:
        assert list(np.rint(saved["deadline_s"] * 1000)) == list(range(24, 40))
        assert list(saved["ran"]) == [k % 3 for k in range(24, 40)]
        assert list(np.rint(saved["stage_start_s"] * 100)) == [2, 3, 4, 5]  # the last 4
        assert '"ticks_total": 40' in str(saved["meta"])


def test_an_untraced_run_keeps_no_trace_even_with_the_folder_set(tmp_path, monkeypatch) -> None:
    # Virtual runs and tests step schedulers without trace_as: the variable must not reach them.
    monkeypatch.setenv(TICK_TRACE_ENV, str(tmp_path))
    sched = Scheduler(VirtualClock(), 0.001)
    sched.add_periodic("servo", 0.001, lambda t: None, priority=1)
    sched.run(duration_s=0.01)
    assert sched.trace is None and list(tmp_path.iterdir()) == []


def test_far_behind_schedule_resyncs_instead_of_bursting():
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001, max_catchup_ticks=20)
    sched.add_periodic(
        "stall", 0.001, lambda t: clock.advance(0.5) if t.index == 2 else None, priority=1
    )
    sched.run(max_ticks=6)
    assert sched.stats.resyncs == 1
    # After the resync the next deadlines are one tick apart from the stall's end.
    assert sched.deadline(sched.tick) == pytest.approx(clock.now() + 0.0, abs=0.0011)


def test_stop_from_another_thread_ends_run():
    sched = Scheduler(WallClock(), 0.001)
    sched.add_periodic("t", 0.001, lambda t: None, priority=1)
    threading.Timer(0.05, sched.stop).start()
    started = time.monotonic()
    sched.run(duration_s=10.0)
    assert time.monotonic() - started < 5.0


def test_whole_run_histogram_counts_every_tick_in_its_lateness_bucket():
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    # Tick 3 takes 2.5 ms: tick 4 (deadline 4 ms) starts at 5.5 ms, 1.5 ms late; tick 5
    # (deadline 5 ms) starts at 5.5 ms too, 0.5 ms late; every other tick starts on time.
    sched.add_periodic(
        "slow", 0.001, lambda t: clock.advance(0.0025) if t.index == 3 else None, priority=1
    )
    sched.run(max_ticks=10)
    s = sched.stats.summary()
    edges, hist = s["late_hist_edges_us"], s["late_hist"]
    assert len(hist) == len(edges) + 1 and sum(hist) == 10
    assert hist[0] == 8  # on time: the first bucket (<= 5 us)
    assert hist[edges.index(1500)] == 1  # 1500 us: the bucket with upper edge 1500 us
    assert hist[edges.index(500)] == 1  # 500 us
    assert s["late_max_s_total"] == pytest.approx(0.0015)


def test_a_resync_counts_the_ticks_it_gives_up_as_overruns():
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001, max_catchup_ticks=20)
    sched.add_periodic(
        "stall", 0.001, lambda t: clock.advance(0.5) if t.index == 2 else None, priority=1
    )
    sched.run(max_ticks=6)
    # Tick 2 ends at 2 ms + 500 ms: the deadlines of ticks 3..502 have passed, beyond the 20
    # it may catch up, so the time line restarts: tick 3 runs at once, at 502 ms, in the place
    # of the last of them, and the other 499 are never run: 499 missed deadlines, plus tick
    # 2's own overrun. So the ticks run and skipped add up to the deadlines of the span.
    assert sched.stats.skipped_ticks == 499
    assert sched.stats.overruns == 500
    assert sched.deadline(3) == pytest.approx(0.502)
    wall = Scheduler(clock, 0.001, max_catchup_ticks=20)  # a duration-bound run: 30 ms held
    wall.add_periodic(
        "stall", 0.001, lambda t: clock.advance(0.0297) if t.index == 100 else None, priority=1
    )
    wall.run(duration_s=1.0)
    # 1000 deadlines in the second; tick 100 ends 29.7 ms past its deadline (behind 29): 28
    # are given up, and the run, which ends at the second's end, runs 972 ticks.
    assert wall.stats.skipped_ticks == 28
    assert wall.stats.ticks + wall.stats.skipped_ticks == 1000


def test_sparse_schedule_runs_only_ticks_with_work_on_the_same_grid():
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001, sparse=True)
    due = {"t": 0.0125}  # the next piece of work: 12.5 ms -> first grid tick at or after: 13
    seen: list[tuple[int, float]] = []

    def work(tick: Tick) -> None:
        seen.append((tick.index, tick.t))
        due["t"] = tick.t + 0.029  # next in 29 ms (a listening window)

    sched.add_periodic("work", 0.001, work, priority=1, next_due=lambda: due["t"])
    beats: list[int] = []
    sched.add_periodic("beat", 0.100, lambda t: beats.append(t.index), priority=2, offset_ticks=1)
    sched.run(duration_s=0.1)
    # 13, then every 29 ticks: 42, 71, 100 is past the 100 ms run; the beat at 1 only.
    assert [i for i, _ in seen] == [13, 42, 71]
    assert all(t == pytest.approx(i * 0.001, abs=1e-12) for i, t in seen)
    assert beats == [1]
    assert sched.stats.ticks == 4  # four ticks run out of a hundred


def test_sparse_schedule_wakes_for_an_interrupt_at_the_next_tick():
    sched = Scheduler(WallClock(), 0.001, sparse=True)
    served: list[float] = []
    flag = sched.add_event("rx", lambda t: served.append(time.monotonic()), priority=1)
    sched.add_periodic("idle", 1.0, lambda t: None, priority=2, offset_ticks=999)
    set_at: list[float] = []

    def interrupt() -> None:
        set_at.append(time.monotonic())
        flag.set()

    setter = threading.Timer(0.05, interrupt)
    setter.start()
    try:
        sched.run(until=lambda: bool(served), duration_s=2.0)
    finally:
        setter.cancel()
    assert served and set_at
    # Served at the first tick after the flag: far sooner than the idle task's 1 s (the bound
    # here is generous for a loaded machine; the latency itself is a benchmark figure).
    assert served[0] - set_at[0] < 0.5
    assert sched.stats.ticks <= 3  # the tick of the interrupt (and the idle task's first)


def test_sparse_wait_wakes_early_but_no_tick_runs_before_its_deadline():
    """The wall clock ends a sparse wait `prewake_s` before the deadline (a vCPU halted for
    milliseconds wakes late) and the scheduler sleeps the rest: a task still never starts before
    its tick's time, and the wait itself never returns before deadline - prewake."""
    clock = WallClock(prewake_s=0.002)  # 2 ms: far above any timer's early return
    alarm = threading.Event()
    deadline = time.monotonic() + 0.005
    assert clock.wait_until(deadline, alarm) is False
    assert time.monotonic() >= deadline - 0.002
    sched = Scheduler(clock, 0.001, sparse=True)
    due = {"t": -math.inf}
    started: list[tuple[float, float]] = []  # (tick time, when the task ran)

    def work(tick: Tick) -> None:
        started.append((tick.t, time.monotonic()))
        due["t"] = tick.t + 0.005  # every 5 ms: each wait is long enough to wake early from

    sched.add_periodic("work", 0.001, work, priority=1, next_due=lambda: due["t"])
    sched.run(duration_s=0.1)
    assert len(started) >= 10
    assert all(ran >= t for t, ran in started)


def test_realtime_run_gives_the_policy_back():
    import os

    sched = Scheduler(VirtualClock(), 0.001)
    sched.add_periodic("t", 0.001, lambda t: None, priority=1)
    before = os.sched_getscheduler(0)
    try:
        sched.run(max_ticks=3, realtime_priority=10)
    finally:
        _unwatch_gc()
    assert os.sched_getscheduler(0) == before


def test_realtime_run_puts_the_other_threads_first_among_normal_ones_and_back_after():
    # A normal thread holding the GIL when the tick wakes must get a CPU back at once, not after
    # a CPU-bound neighbour's slice: while the tick thread is real-time, the process's other
    # threads run at the highest normal weight (nice -20), and so do the threads they start.
    import os

    from omnilab.runtime import OTHER_THREADS_NICE

    go, done = threading.Event(), threading.Event()
    tids: dict[str, int] = {}

    def child() -> None:
        tids["child"] = threading.get_native_id()
        done.wait(5.0)

    def other() -> None:
        tids["other"] = threading.get_native_id()
        go.wait(5.0)  # started before the run; starts its own thread during it
        started = threading.Thread(target=child)
        started.start()
        started.join(6.0)

    thread = threading.Thread(target=other)
    thread.start()
    seen: dict[str, int] = {}

    def task(tick: object) -> None:
        if "other" not in seen:
            seen["other"] = os.getpriority(os.PRIO_PROCESS, tids["other"])
            seen["tick"] = os.getpriority(os.PRIO_PROCESS, 0)
            go.set()
        elif "child" in tids and "child" not in seen:
            seen["child"] = os.getpriority(os.PRIO_PROCESS, tids["child"])

    while "other" not in tids:
        time.sleep(0.001)
    before = os.getpriority(os.PRIO_PROCESS, tids["other"])
    sched = Scheduler(WallClock(), 0.001)
    sched.add_periodic("t", 0.001, task, priority=1)
    try:
        sched.run(until=lambda: "child" in seen, duration_s=3.0, realtime_priority=10)
        after = os.getpriority(os.PRIO_PROCESS, tids["other"])
    finally:
        _unwatch_gc()
        go.set()
        done.set()
        thread.join(6.0)
    assert after == before  # given back with the policy
    if "SCHED_FIFO" not in sched.stats.realtime or "without" in sched.stats.realtime:
        assert seen["other"] == before, sched.stats.realtime  # no real-time: nothing raised
        return
    assert f"other threads at nice {OTHER_THREADS_NICE}" in sched.stats.realtime
    assert seen == {"other": OTHER_THREADS_NICE, "child": OTHER_THREADS_NICE, "tick": before}


def _unwatch_gc() -> None:
    """Undo a real-time run's heap freeze in the test process (a host does it once, for good)."""
    import gc

    from omnilab.runtime import GC_WATCH

    gc.unfreeze()
    if GC_WATCH in gc.callbacks:
        gc.callbacks.remove(GC_WATCH)


def test_realtime_run_freezes_the_heap_and_counts_the_collections_after():
    # A host's start-up heap is frozen before its first tick, so a full collection later walks
    # only what was made since; the statistics count collections from then on.
    import gc

    from omnilab.runtime import GC_WATCH

    sched = Scheduler(VirtualClock(), 0.001)
    sched.add_periodic("t", 0.001, lambda t: None, priority=1)
    try:
        sched.run(max_ticks=1, realtime_priority=10)
        frozen = gc.get_freeze_count()
        assert frozen > 1000  # the interpreter, pytest and these modules: all of them
        before = GC_WATCH.collections
        for _ in range(5):
            gc.collect(0)
        summary = sched.stats.summary()
        assert summary["gc_collections"] == before + 5
        assert 0.0 < summary["gc_max_s"] < 1.0
        assert gc.get_freeze_count() == frozen  # collections leave the frozen part alone
    finally:
        _unwatch_gc()  # give the test process its heap back, and its collector unwatched
    # Only a real-time run reports the collector: a virtual run's report stays deterministic.
    virtual = Scheduler(VirtualClock(), 0.001)
    virtual.run(max_ticks=1)
    assert "gc_collections" not in virtual.stats.summary()


def test_sparse_task_due_now_runs_every_tick_and_idle_ones_never():
    sched = Scheduler(VirtualClock(), 0.001, sparse=True)
    busy: list[int] = []
    idle: list[int] = []
    sched.add_periodic(
        "busy", 0.001, lambda t: busy.append(t.index), priority=1, next_due=lambda: -math.inf
    )
    sched.add_periodic(
        "idle", 0.001, lambda t: idle.append(t.index), priority=2, next_due=lambda: math.inf
    )
    sched.run(max_ticks=5)
    assert busy == [0, 1, 2, 3, 4]
    assert idle == []


def test_wait_for_stop_returns_on_sigterm_and_gives_the_handler_back():
    # The viewers' servers' main thread: a SIGTERM ends the wait (well before its 30 s), and
    # the handler that was there before is there again afterwards.
    import os
    import signal
    import threading

    from omnilab.runtime import wait_for_stop

    before = signal.getsignal(signal.SIGTERM)
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGTERM))
    timer.start()
    t0 = time.monotonic()
    try:
        wait_for_stop(30.0, poll_s=0.05)
    finally:
        timer.cancel()
    assert time.monotonic() - t0 < 10.0
    assert signal.getsignal(signal.SIGTERM) is before
    t0 = time.monotonic()
    wait_for_stop(0.2, poll_s=0.05)  # no signal: the duration ends it
    assert time.monotonic() - t0 >= 0.2


@given(
    hnp.arrays(
        np.float64,
        st.integers(1, 5000),
        elements=st.floats(0.0, 0.05, allow_subnormal=False),  # lateness [s]
    ),
    st.lists(st.floats(0.0, 100.0), min_size=1, max_size=3),
)
@settings(max_examples=200, deadline=None)
def test_linear_percentiles_are_numpys_bit_for_bit(
    values: np.ndarray, percents: list[float]
) -> None:
    # The reports' p50/p99 come from linear_percentiles now; they must be np.percentile's
    # (its default "linear" method) exactly, so no report changes by a bit.
    assert linear_percentiles(values, percents) == [
        float(v) for v in np.percentile(values, percents)
    ]


def test_a_summary_off_the_tick_reports_the_counts_one_tick_left():
    # A host's report takes the scheduler's counts on the tick thread and builds the rest on its
    # offload worker; the tick goes on meanwhile. The counts it reports must be the tick's own,
    # so that every overrun in them is blamed (or skipped by a resync): read later, one more
    # overrun had been counted and not yet blamed (bench.platform found 28 blames for 29).
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    sched.add_periodic(
        "slow", 0.001, lambda t: clock.advance(0.0015) if t.index in (2, 5) else None, priority=1
    )
    sched.run(max_ticks=4)
    taken = sched.stats.counters()
    sched.run(max_ticks=4)  # tick 5 overruns after the counts were taken
    s = sched.summary(taken)
    assert s["overruns"] == taken["overruns"] == 1  # tick 2 only
    assert sum(s["overrun_blame"].values()) == s["overruns"] - s["skipped_ticks"]
    assert s["ticks"] == 4 and sched.stats.overruns == 2
    now = sched.summary()
    assert now["overruns"] == 2 and sum(now["overrun_blame"].values()) == 2


def test_a_phased_time_line_keeps_its_place_in_the_tick_through_a_resync():
    # Hosts on one machine wake in turn: a phase of 0.3 ms puts every deadline at 0.3 ms past
    # a whole millisecond of the clock. Started at 12.3456 s, the first is the next such
    # instant, 12.3463 s (12345.3 ms from the phase: ceil 12346 ticks); a 0.5 s stall in tick 2
    # (beyond the 20 ticks it may catch up) restarts the time line at the first such instant
    # after the stall ends, 12.8478 s + 0.3 ms past a millisecond: 12.8483 s.
    clock = VirtualClock(12.3456)
    sched = Scheduler(clock, 0.001, max_catchup_ticks=20, phase_s=0.0003)
    assert sched.deadline(0) == pytest.approx(12.3463, abs=1e-9)
    sched.add_periodic(
        "stall", 0.001, lambda t: clock.advance(0.5) if t.index == 2 else None, priority=1
    )
    sched.run(max_ticks=6)
    assert sched.stats.resyncs == 1
    for index in range(sched.tick, sched.tick + 3):
        phase = math.remainder(sched.deadline(index) - 0.0003, 0.001)
        assert abs(phase) < 1e-9
    # (tick 2 began at 12.3483 and ended 0.5 s later; tick 3 takes the first phased instant)
    assert sched.deadline(3) == pytest.approx(12.8483, abs=1e-9)
    with pytest.raises(ValueError, match="phase_s"):
        Scheduler(clock, 0.001, phase_s=0.001)


# -- the CPU wake latency a real-time host holds ---------------------------------------------


@pytest.mark.parametrize(
    ("raw", "expected"),
    [(None, 0), ("", 0), ("0", 0), (" 25 ", 25), ("off", None), ("OFF", None)],
)
def test_wake_latency_request_reads_microseconds_or_off(raw: str | None, expected: int | None):
    from omnilab.runtime import CPU_WAKE_LATENCY_ENV, cpu_wake_latency_request

    environ = {} if raw is None else {CPU_WAKE_LATENCY_ENV: raw}
    assert cpu_wake_latency_request(environ) == expected


@pytest.mark.parametrize("raw", ["-1", "1.5", "fast", "2000000001"])
def test_a_bad_wake_latency_names_the_variable_and_what_it_takes(raw: str):
    from omnilab.errors import UsageError
    from omnilab.runtime import CPU_WAKE_LATENCY_ENV, cpu_wake_latency_request

    with pytest.raises(UsageError, match=rf"{CPU_WAKE_LATENCY_ENV}='{re.escape(raw)}'.*'off'"):
        cpu_wake_latency_request({CPU_WAKE_LATENCY_ENV: raw})


def _open_on(device: str) -> int:
    """How many of this process's file descriptors are open on `device`."""
    import os

    fds = os.listdir("/proc/self/fd")
    return sum(1 for fd in fds if _readlink(f"/proc/self/fd/{fd}") == device)


def _readlink(path: str) -> str:
    import os

    try:
        return os.readlink(path)
    except OSError:
        return ""


def test_the_wake_latency_is_held_while_asked_and_dropped_on_release():
    # Linux PM QoS: every open file of /dev/cpu_dma_latency is one request, the kernel keeps
    # the smallest of them, a read gives that aggregate, and closing the file drops the request.
    # So while held, the aggregate is at most the value asked (another holder may ask less),
    # and the hold is one open file of this process, gone after the release.
    import os
    import struct

    from omnilab.runtime import CPU_WAKE_LATENCY_ENV, PM_QOS_DEVICE, hold_cpu_wake_latency

    if not os.access(PM_QOS_DEVICE, os.W_OK):  # not root: said, and nothing held
        release, said = hold_cpu_wake_latency({CPU_WAKE_LATENCY_ENV: "7"})
        assert said.startswith("no CPU wake latency held") and PM_QOS_DEVICE in said, said
        assert _open_on(PM_QOS_DEVICE) == 0
        return
    before = _open_on(PM_QOS_DEVICE)
    release, said = hold_cpu_wake_latency({CPU_WAKE_LATENCY_ENV: "7"})
    try:
        assert said == "CPU wake latency held at 7 us"
        assert _open_on(PM_QOS_DEVICE) == before + 1
        fd = os.open(PM_QOS_DEVICE, os.O_RDONLY)
        try:
            (aggregate,) = struct.unpack("=i", os.read(fd, 4))
        finally:
            os.close(fd)
        assert 0 <= aggregate <= 7
    finally:
        release()
    assert _open_on(PM_QOS_DEVICE) == before
    release()  # a second release is harmless


def test_no_wake_latency_is_held_when_off_or_without_the_device(tmp_path):
    from omnilab.runtime import CPU_WAKE_LATENCY_ENV, hold_cpu_wake_latency

    release, said = hold_cpu_wake_latency({CPU_WAKE_LATENCY_ENV: "off"})
    assert said == f"no CPU wake latency held ({CPU_WAKE_LATENCY_ENV}=off)"
    release()
    missing = str(tmp_path / "no-such-device")
    release, said = hold_cpu_wake_latency({}, device=missing)
    assert said.startswith(f"no CPU wake latency held ({missing}: ") and "No such file" in said
    release()
    release, said = hold_cpu_wake_latency({CPU_WAKE_LATENCY_ENV: "soon"})
    assert said.startswith("no CPU wake latency held (") and "'soon'" in said  # a host ticks on


def test_a_realtime_run_holds_the_wake_latency_and_says_so():
    import os

    from omnilab.runtime import PM_QOS_DEVICE

    held: list[int] = []
    sched = Scheduler(WallClock(), 0.001)
    sched.add_periodic("t", 0.001, lambda t: held.append(_open_on(PM_QOS_DEVICE)), priority=1)
    before = _open_on(PM_QOS_DEVICE)
    try:
        sched.run(max_ticks=3, realtime_priority=10)
    finally:
        _unwatch_gc()
    realtime = sched.stats.realtime
    if "SCHED_FIFO" not in realtime or "without" in realtime or "disabled" in realtime:
        assert "wake latency" not in realtime, realtime  # no real-time tick: nothing asked
        return
    if os.access(PM_QOS_DEVICE, os.W_OK):
        assert "CPU wake latency held at 0 us" in realtime, realtime
        assert held == [before + 1] * 3
    else:
        assert "no CPU wake latency held" in realtime, realtime
    assert _open_on(PM_QOS_DEVICE) == before  # released with the policy
