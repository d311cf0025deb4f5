"""bench.platform: the window arithmetic on hand-made snapshots, /proc parsing, the busy
neighbours' clean-up, and a short real run of `omnilab up --no-console` (integration)."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import pytest

from bench.platform import (
    busy_processes,
    cpu_window,
    dumps,
    hist_quantile,
    machine_busy_cores,
    read_threads,
    run,
    stat_policy,
    stat_ticks,
    top_functions,
    window_lateness,
)
from omnilab_app.tmux import running

EDGES = [50, 100, 200, 500, 1000, None]  # us; None: the overflow bucket (inf)


def snapshot(
    t: float, ticks: int, overruns: int, hist: list[int], max_s: float, servo: int
) -> dict[str, Any]:
    """A scheduler summary in the shape the lead adds to TickStats.summary()."""
    return {
        "t": t,
        "ticks": ticks,
        "overruns": overruns,
        "resyncs": 0,
        "task_errors": 0,
        "late_hist_edges_us": EDGES,
        "late_hist": hist,
        "late_max_s_total": max_s,
        "tasks": {"servo": {"runs": servo, "errors": 0, "worst_s": 0.0}},
    }


def test_window_figures_come_from_the_difference_of_two_snapshots() -> None:
    # Before the window: 10 000 ticks, 5 overruns, max 800 us so far. During it (1 s at 1 ms):
    # 1000 ticks with bucket counts 900 | 80 | 15 | 4 | 1 | 0 (the difference of the two).
    start = snapshot(10.0, 10_000, 5, [9000, 700, 200, 90, 10, 0], 800e-6, 9_990)
    end = snapshot(11.0, 11_000, 6, [9900, 780, 215, 94, 11, 0], 800e-6, 10_990)
    w = window_lateness(start, end, period_s=0.001, task="servo")
    assert w["ticks"] == 1000
    assert w["late_hist"] == [900, 80, 15, 4, 1, 0]
    # p50: the 500th smallest is in the first bucket (900 <= 50 us): its upper edge, 50 us.
    assert w["late_p50_us"] == 50
    # p99: the 990th; cumulative 900, 980, 995: the third bucket, upper edge 200 us.
    assert w["late_p99_us"] == 200
    # 1 overrun in 1000 ticks: 0.1 %.
    assert w["overrun_rate"] == pytest.approx(0.001)
    # The run's max did not grow (800 us before and after): the window's max is at most the
    # highest non-empty bucket's edge (1000 us) and at most the run's max: 800 us, not exact.
    assert w["late_max_us"] == pytest.approx(800.0)
    assert w["late_max_exact"] is False
    # 1000 servo runs in 1 s of 1 ms periods: exactly the expected number.
    assert w["servo_runs"] == 1000
    assert w["servo_runs_per_expected"] == pytest.approx(1.0)
    assert w["ticks_per_expected"] == pytest.approx(1.0)
    assert w["source"].startswith("window")


def test_a_max_that_grew_in_the_window_is_exact_and_overflow_is_above_the_last_edge() -> None:
    # 100 ticks in the window, 2 in the overflow bucket (> 1000 us): p99 (the 99th smallest,
    # cumulative 90, 98, 100) is in the overflow bucket, so it is only known to be above 1000 us.
    # 0.2 s at 1 ms is 200 ticks due: 100 ran, a resync skipped 100 (counted as overruns, with
    # 3 late ones: 103).
    start = snapshot(0.0, 0, 0, [0, 0, 0, 0, 0, 0], 0.0, 0)
    end = snapshot(0.2, 100, 103, [90, 0, 0, 8, 0, 2], 2.5e-3, 100)
    end["skipped_ticks"] = 100
    w = window_lateness(start, end, period_s=0.001, task="servo")
    assert w["late_p50_us"] == 50  # the 50th: first bucket
    assert w["late_p99_us"] is None
    assert w["late_p99_above_us"] == 1000
    # The run's max grew from 0 to 2.5 ms, so the window holds it: exact.
    assert w["late_max_us"] == pytest.approx(2500.0)
    assert w["late_max_exact"] is True
    # 100 servo runs over 0.2 s / 1 ms = 200 expected: 0.5 (the skipped ticks ran nothing).
    assert w["servo_runs_per_expected"] == pytest.approx(0.5)
    # overruns over the ticks due (run or skipped): 103 / 200
    assert w["overrun_rate"] == pytest.approx(103 / 200)
    assert w["skipped_ticks"] == 100


def test_a_report_without_the_histogram_gives_its_recent_figures_marked_so() -> None:
    start = {"t": 1.0, "ticks": 1000, "overruns": 0}
    end = {"t": 3.0, "ticks": 3000, "overruns": 4, "late_p99_s": 300e-6, "late_max_s": 2e-3}
    w = window_lateness(start, end, period_s=0.001)
    assert w["source"].startswith("recent")
    assert w["late_p99_us"] == pytest.approx(300.0)
    assert w["late_max_us"] == pytest.approx(2000.0)
    assert w["overrun_rate"] == pytest.approx(4 / 2000)
    assert w["ticks_per_expected"] == pytest.approx(1.0)  # 2000 ticks in 2 s at 1 ms


def test_window_of_the_runtimes_own_summaries() -> None:
    """The shape TickStats.summary() really writes: finite edges only, one more count."""
    from omnilab.runtime import TickStats

    stats = TickStats()
    for _ in range(500):
        stats.record(3e-6, 0.0)  # before the window: 500 punctual ticks
    start = {**stats.summary(), "t": 0.5}
    # the window: 979 at 40 us (bucket <= 50), 15 at 120 us (<= 150), 5 at 2.5 ms (<= 3000),
    # 1 at 0.2 s (above the last edge, 100 000 us)
    for late_s, n in ((40e-6, 979), (120e-6, 15), (2.5e-3, 5), (0.2, 1)):
        for _ in range(n):
            stats.record(late_s, 0.0)
    end = {**stats.summary(), "t": 1.5}
    w = window_lateness(start, end, period_s=0.001)
    assert w["ticks"] == 1000
    assert sum(w["late_hist"]) == 1000 and w["late_hist"][-1] == 1
    assert w["late_p50_us"] == 50  # the 500th: in the 979 at 40 us
    assert w["late_p99_us"] == 150  # the 990th: cumulative 979, then 994 with the 120 us ones
    # the run's max grew from 3 us to 0.2 s inside the window: exact
    assert w["late_max_us"] == pytest.approx(200_000.0)
    assert w["late_max_exact"] is True
    assert w["late_hist_edges_us"][-1] is None  # the overflow bucket's edge, written as null


def test_quantile_is_the_upper_edge_of_its_bucket() -> None:
    edges = [10.0, 20.0, math.inf]
    assert hist_quantile([0, 0, 0], edges, 0.5) is None
    # 4 samples, 1 | 2 | 1: the median is the 2nd (cumulative 1, 3): second bucket, 20.
    assert hist_quantile([1, 2, 1], edges, 0.5) == 20.0
    # the 99th percentile of 4 is the 4th (ceil 3.96): the overflow bucket.
    assert hist_quantile([1, 2, 1], edges, 0.99) == math.inf
    # exactly on a boundary: the 1st of 4 at q = 0.25 is in the first bucket.
    assert hist_quantile([1, 2, 1], edges, 0.25) == 10.0


def test_cpu_window_sums_all_threads_and_names_them() -> None:
    # 100 ticks a second; over 1 s the main thread used 50 ticks (0.5 core), rx-0 20 (0.2);
    # "new" started inside the window with 5 (0.05); "gone" ended in it and cannot be read.
    before = {1: ("python", 100), 2: ("rx-0", 50), 3: ("gone", 10)}
    after = {1: ("python", 150), 2: ("rx-0", 70), 4: ("new", 5)}
    c = cpu_window(before, after, 1.0, 100, main_tid=1)
    assert c["cores"] == pytest.approx(0.75)
    assert c["main_thread_cores"] == pytest.approx(0.5)
    assert c["other_threads_cores"] == pytest.approx(0.25)
    assert c["zenoh_threads_cores"] == pytest.approx(0.2)  # rx-0 is one of Zenoh's threads
    assert c["threads"] == pytest.approx({"main:python": 0.5, "rx-0": 0.2, "new": 0.05})
    assert c["threads_ended"] == 1
    assert c["gone"] is False
    assert cpu_window(before, {}, 1.0, 100, main_tid=1)["gone"] is True  # it exited
    # Two threads of one name add up: over 2 s, 30 + 10 ticks = 0.2 core.
    d = cpu_window({5: ("rx", 0), 6: ("rx", 0)}, {5: ("rx", 30), 6: ("rx", 10)}, 2.0, 100, 1)
    assert d["threads"] == pytest.approx({"rx": 0.2})


def test_stat_line_with_spaces_and_parentheses_in_the_name() -> None:
    # /proc/<pid>/stat: pid (comm) state ppid ... field 14 utime, 15 stime.
    fields = ["S", "1", "2", "3", "4", "5", "6", "7", "8", "9", "10", "123", "45", "0"]
    line = "42 (a (b) c) " + " ".join(fields)
    assert stat_ticks(line) == 123 + 45


def test_stat_policy_reads_fields_40_and_41() -> None:
    # fields 3..39 after the name, then rt_priority (40) = 50 and policy (41) = 1 (SCHED_FIFO)
    line = "7 (tick (rt)) " + " ".join(["0"] * 37 + ["50", "1", "0"])
    assert stat_policy(line) == ("SCHED_FIFO", 50)
    assert stat_policy("7 (x) " + " ".join(["0"] * 40)) == ("SCHED_OTHER", 0)


def test_machine_busy_is_everything_but_idle_and_iowait() -> None:
    import os

    # user nice system idle iowait irq softirq steal: 300 of 1000 ticks busy (idle 600 and
    # iowait 100 are not), so 0.3 of every CPU
    before = [0] * 10
    after = [200, 0, 80, 600, 100, 10, 10, 0, 0, 0]
    assert machine_busy_cores(before, after) == pytest.approx(0.3 * (os.cpu_count() or 1))
    assert machine_busy_cores([], after) is None


def test_read_threads_of_this_process_has_its_main_thread() -> None:
    import os

    threads = read_threads(os.getpid())
    assert os.getpid() in threads
    assert threads[os.getpid()][1] >= 0
    assert read_threads(2**22 + 7) == {}  # above pid_max's usual limit: no such process


def test_busy_processes_are_killed_even_when_the_body_fails() -> None:
    pids: list[int] = []
    with pytest.raises(RuntimeError), busy_processes(2) as started:
        pids = started
        assert len(pids) == 2 and all(running(p) for p in pids)
        raise RuntimeError("the bench failed")
    assert not any(running(p) for p in pids)


def test_top_functions_from_collapsed_stacks() -> None:
    text = "main;run;step 30\nmain;run;sleep 60\nmain;other;step 10\n"
    # leaves: sleep 60, step 30 + 10 = 40 of 100 samples
    assert top_functions(text) == [("sleep", 0.6), ("step", 0.4)]


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_quick_hosts_only_run_returns_figures_for_the_three_hosts() -> None:
    r = run(True, variants=("hosts",), window_s=3.0, phases=("idle",), busy_levels=(0,))
    v = r["variants"]["hosts"]
    assert "error" not in v, v
    ph = v["phases"]["idle busy0"]
    for host in ("world", "ipc2", "ipc1"):
        # each runs its tick loop (IPC-2 a sparse one) the whole window: some CPU
        assert ph["cpu"][host]["cores"] > 0, ph["cpu"]
        assert ph["cpu"][host]["thread_count"] >= 1
    for host in ("world", "ipc2", "ipc1"):  # each reports its scheduler; all ran ticks
        assert ph["ticks"][host]["ticks"] > 0, ph["ticks"]
    assert ph["ticks"]["ipc1"]["servo_runs"] > 0
    assert ph["safety"]["estop_events"] == 0
    assert "hosts idle busy0: CPU platform" in r["figures"]
    # the machine's floor was measured in the same window, beside the hosts: a 3 s window at
    # 1 ms is 3000 ticks due, each run or given up by a resync
    floor = ph["floor"]
    assert floor["ticks"] + floor["skipped_ticks"] == 3000, floor
    assert floor["late_us"]["p50"] <= floor["late_us"]["p99"] <= floor["late_us"]["max"]
    assert "hosts idle busy0: floor tick p99" in r["figures"]
    # every overrun of a host is blamed on something, and the blames add up to the overruns
    for host in ("world", "ipc2", "ipc1"):
        t = ph["ticks"][host]
        assert sum(t["overrun_blame"].values()) == t["overruns"] - t["skipped_ticks"], t
    # every process of this run is gone
    assert not any(running(pid) for pid in v["pids"].values()), v["pids"]


def test_dumps_keeps_the_data_and_puts_number_lists_on_one_line() -> None:
    data = {"hist": [1, 2.5, None, -3e-05], "nested": {"names": ["a", "b"], "empty": []}}
    text = dumps(data)
    assert json.loads(text) == data
    assert "[1, 2.5, null, -3e-05]" in text


def test_steal_is_the_share_of_time_the_hypervisor_did_not_run_the_machine() -> None:
    from bench.platform import machine_steal_cores

    # user nice system idle iowait irq softirq steal, in ticks summed over all CPUs: of 200
    # ticks, 30 were stolen, so 30 / 200 of every CPU (0.3 core of 2) was not run at all.
    before = [1000, 0, 500, 4000, 10, 0, 5, 100]
    after = [1100, 0, 550, 4020, 10, 0, 5, 130]
    cpus = os.cpu_count() or 1
    assert machine_steal_cores(before, after) == pytest.approx(30 / 200 * cpus)
    assert machine_steal_cores(before[:5], after[:5]) is None  # an old kernel without steal


def test_percentiles_keep_p99_and_name_a_fractional_one_apart() -> None:
    from bench import percentiles

    values = list(range(1, 1001))  # 1..1000: numpy's linear p99 = 990.01, p99.9 = 999.001
    p = percentiles(values, (50, 99, 99.9))
    assert p["p99"] == pytest.approx(990.01) and p["p99_9"] == pytest.approx(999.001)
    assert p["p50"] == pytest.approx(500.5) and p["max"] == 1000 and p["n"] == 1000
