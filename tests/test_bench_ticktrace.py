"""`python -m bench.ticktrace`: what a real run's late ticks had in common, from the hosts'
tick traces (`OMNILAB_TICK_TRACE`)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.ticktrace import analyse, load, main
from omnilab.runtime import TICK_TRACE_ENV, TickTrace
from omnilab_app.launcher import wait_for


def _made_up_trace(tmp_path: Path) -> Path:
    """4 s of a 1 kHz host: "servo" (40 us) every tick, "kinematics" (250 us) with it every
    10th tick; the kinematics ticks start 200 us late, the others 10 us; a report's stage on
    the worker runs over the deadlines of ticks 3500-3504 (late: 3500; on time: the other
    four)."""
    trace = TickTrace(width=2)
    for k in range(4000):
        kin = k % 10 == 0
        spent = (250e-6 if kin else 0.0, 40e-6)
        trace.tick(k * 0.001, 200e-6 if kin else 10e-6, sum(spent), 0b11 if kin else 0b10, spent)
    trace.stage("report", 3.4999, 3.5045)
    return trace.save(tmp_path / "ipc1-1.npz", ["kinematics", "servo"], host="ipc1", tick_s=0.001)


def _a_neighbour(tmp_path: Path) -> Path:
    """Another host of the same machine: its ticks wake 100 us before the first host's
    deadlines and take 50 us, but every 10th (at the first host's kinematics ticks) 300 us,
    running over the first host's deadline."""
    trace = TickTrace(width=1)
    for k in range(4000):
        busy = 300e-6 if k % 10 == 0 else 50e-6
        trace.tick(k * 0.001 - 100e-6, 0.0, busy, 0b1, (busy,))
    return trace.save(tmp_path / "world-2.npz", ["physics"], host="world", tick_s=0.001)


def test_late_ticks_are_told_by_task_set_tick_index_and_offload_work(tmp_path) -> None:
    # skip 1 s: ticks 1000-3999 remain (3000 ticks; 300 of them kinematics ticks, all late).
    others = {"world": load(_a_neighbour(tmp_path))}
    result = analyse(load(_made_up_trace(tmp_path)), late_us=150.0, skip_s=1.0, others=others)
    assert result["host"] == "ipc1" and result["ticks"] == 3000
    assert result["late_over_150_us"] == 300
    sets = result["by_task_set"]
    assert sets["kinematics+servo"]["ticks"] == 300 and sets["kinematics+servo"]["late"] == 300
    assert sets["servo"] == {**sets["servo"], "ticks": 2700, "late": 0, "late_share": 0.0}
    # Counted from the first tick kept (1000, a kinematics tick): index 0 mod 10 is the late one.
    assert result["by_index_mod"]["0 mod 10"]["late"] == 300
    assert all(v["late"] == 0 for k, v in result["by_index_mod"].items() if k != "0 mod 10")
    report = result["offload_at_deadline"]["report"]
    # Running at 5 deadlines of 3000, one of them one of the 300 late ones.
    assert report["at_late_deadlines"] == 1 and report["share_of_late"] == pytest.approx(
        1 / 300, abs=1e-4
    )
    assert report["share_of_all"] == pytest.approx(5 / 3000, abs=1e-4)
    assert report["stage_us"]["p50"] == pytest.approx(4600.0)
    # Each task's own time, over the ticks it ran in.
    assert result["task_us"]["kinematics"]["n"] == 300
    assert result["task_us"]["kinematics"]["p50"] == pytest.approx(250.0, rel=1e-3)
    assert result["task_us"]["servo"]["n"] == 3000
    # The neighbour ran over the deadline of exactly the 300 late ticks.
    assert result["others_running"] == {
        "0": {"ticks": 2700, "late": 0},
        "1": {"ticks": 300, "late": 300},
    }
    assert result["other_host_running"]["world"] == {"share_of_late": 1.0, "share_of_all": 0.1}


def test_a_truncated_trace_is_left_out_with_a_word_and_the_rest_is_read(tmp_path, capsys) -> None:
    # A host killed while writing (its file cut short) must not cost the others' analysis.
    good = _made_up_trace(tmp_path)
    (tmp_path / "ipc2-9.npz").write_bytes(good.read_bytes()[:1000])
    assert main([str(tmp_path), "--skip-s", "1"]) == 0
    out = capsys.readouterr()
    assert list(json.loads(out.out)) == ["ipc1-1.npz"] and "ipc2-9.npz" in out.err


def test_a_folder_without_traces_is_an_error_that_names_it(tmp_path, capsys) -> None:
    assert main([str(tmp_path)]) == 2
    assert str(tmp_path) in capsys.readouterr().err


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_the_platform_traced_writes_every_hosts_ticks(processes, net_overrides, tmp_path) -> None:
    # What a user runs: `omnilab up --no-console --tick-trace DIR` (it sets OMNILAB_TICK_TRACE
    # for its children), stopped after a few seconds, then `python -m bench.ticktrace DIR`.
    # Each host wrote its file at the stop.
    # IPC-1 runs every 1 ms tick (servo in each, the 10 ms kinematics in one of ten); the world
    # too (physics); IPC-2 is sparse (a scan group every ~30 ms and the bytes it paces: fewer
    # ticks than milliseconds). IPC-1's 5 Hz report runs on its worker in stages.
    folder = tmp_path / "traces"
    assert TICK_TRACE_ENV not in processes.env
    sets = [a for o in net_overrides for a in ("--set", o)]
    run_dir = str(tmp_path / "run")
    up = processes.start_omnilab(
        "up", ["up", "--no-console", *sets, "--run-dir", run_dir, "--tick-trace", str(folder)]
    )
    assert wait_for(lambda: "all processes up" in up.tail(), 60.0), up.tail()
    pids = [int(p) for p in re.findall(r"is up \(pid (\d+)", up.tail())]
    time.sleep(4.0)  # the platform runs idle
    os.kill(up.pid, signal.SIGTERM)
    assert wait_for(lambda: up.popen.poll() is not None, 30.0), up.tail()
    assert sorted(p.name.split("-")[0] for p in folder.glob("*.npz")) == ["ipc1", "ipc2", "world"]
    assert {int(p.stem.split("-")[1]) for p in folder.glob("*.npz")} == set(pids)
    done = subprocess.run(
        [sys.executable, "-m", "bench.ticktrace", str(folder), "--skip-s", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    hosts = {v["host"]: v for v in json.loads(done.stdout).values()}
    ipc1, world, ipc2 = hosts["ipc1"], hosts["world"], hosts["ipc2"]
    for host in (ipc1, world):  # a dense 1 kHz host: one tick a millisecond
        assert host["ticks"] == pytest.approx(host["window_s"] * 1000 + 1, rel=0.01), host
    ticks_with = {
        name: sum(v["ticks"] for k, v in ipc1["by_task_set"].items() if name in k.split("+"))
        for name in ("servo", "kinematics")
    }
    assert ticks_with["servo"] == ipc1["ticks"]
    assert ticks_with["kinematics"] == pytest.approx(ipc1["ticks"] / 10, abs=2)
    assert all("physics" in k.split("+") for k in world["by_task_set"])
    assert ipc2["ticks"] < 0.9 * ipc2["window_s"] * 1000, ipc2
    # The report: three stages (the summary; the dict; the JSON and the put) five times a
    # second, for the whole run (start-up included): at least 4 s of them.
    assert ipc1["offload_at_deadline"]["report"]["stage_us"]["n"] >= 3 * 5 * 4, ipc1
    assert np.isfinite(ipc1["late_us"]["p99"])
