"""Benchmark the virtual-clock run: speed-up over real time of the whole stack, and where it goes.

    .venv/bin/python -m bench.virtual [--quick] [--json FILE] [--profile]

Runs a mission (examples/square.task; --quick: a 1 m line) through `omnilab_app.virtual`:
once exactly as `omnilab run --virtual --seed 1` does (`run_virtual`, default world): its
`speedup` is the figure the command prints ("x real time"), next to the same per CPU second of
this process, which a loaded machine distorts less; once more with every task of every host
wrapped in a timer, for the cost per simulated millisecond of each task next to the budget the
20x target leaves (1 ms / 20 = 50 us for all of them together); and (not --quick) the whole
command in a child process, start-up and shutdown included, against its 3 s target.
--profile adds the top functions from cProfile.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omnilab import kernels
from omnilab.robot import load_robot
from omnilab.runtime import Scheduler, Tick
from omnilab_app.virtual import VirtualRun, run_virtual
from sim.worldfile import World, load_world

REPO = Path(__file__).resolve().parent.parent
TARGET_SPEEDUP = 20.0  # issue 8: at least 20x real time on this 2-core machine
TARGET_COMMAND_S = 3.0  # issue 11: the whole `omnilab run examples/square.task --virtual` command
QUICK_MISSION = "speed 0.3\naccel 0.5\nline by 1 0\n"


def _build(mission: str | Path) -> VirtualRun:
    run = VirtualRun(load_robot(), World(name="bench"), seed=1)
    run.boot()
    run.start_mission(mission)
    return run


def speedup(mission: str | Path) -> dict[str, float]:
    """The run as the command makes it (default world, seed 1): its own speed-up line, and the
    same simulated time per CPU second of this process."""
    VirtualRun(load_robot(), World(name="warm-up"))  # imports (filterpy...) before the clock
    cpu0 = time.process_time()  # as the run's line, which counts from its first step
    summary = run_virtual(load_robot(), load_world(None), mission, seed=1, timeout_s=120.0)
    cpu = time.process_time() - cpu0
    sim, wall = summary.simulated_s, summary.wall_s
    return {
        "completed": float(summary.completed),
        "simulated_s": sim,
        "wall_s": wall,
        "cpu_s": cpu,
        "speedup_wall": summary.speedup,  # what `omnilab run --virtual` prints
        "speedup_cpu": sim / cpu,
        "us_per_ms_wall": wall / sim * 1e3,
        "us_per_ms_cpu": cpu / sim * 1e3,
    }


def command(taskfile: Path, timeout_s: float = 120.0) -> dict[str, float]:
    """The whole `omnilab run TASKFILE --virtual --seed 1` in a child process [s], start-up,
    run and shutdown, and the speed-up its own line reports."""
    with tempfile.TemporaryDirectory() as run_dir:
        argv = [sys.executable, "-m", "omnilab_app.cli", "run", str(taskfile), "--virtual"]
        argv += ["--seed", "1", "--run-dir", run_dir]
        t0 = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, check=False)
        command_s = time.perf_counter() - t0
        summary = json.loads((Path(run_dir) / "summary.json").read_text())
    return {
        "exit_code": float(done.returncode),
        "command_s": command_s,
        "run_wall_s": float(summary["wall_s"]),
        "outside_run_s": command_s - float(summary["wall_s"]),  # start-up and shutdown
        "speedup_line": float(summary["speedup"]),
        "target_command_s": TARGET_COMMAND_S,
    }


def _timed(fn: Callable[[Tick], None], acc: list[float]) -> Callable[[Tick], None]:
    def wrapper(tick: Tick) -> None:
        t0 = time.perf_counter()
        fn(tick)
        acc[0] += time.perf_counter() - t0

    return wrapper


def breakdown(mission: str | Path) -> dict[str, Any]:
    """Each task's cost per simulated millisecond [us] (wrapping adds ~0.2 us per task run)."""
    run = _build(mission)
    hosts: dict[str, Scheduler] = {
        "world": run.world_sched,
        "ipc2": run.ipc2_sched,
        "ipc1": run.ipc1_sched,
    }
    acc: dict[str, list[float]] = {}
    for host, sched in hosts.items():
        for task in sched._tasks:  # bench only: wrap each task's function in a timer
            cell = acc.setdefault(f"{host}/{task.name}", [0.0])
            task.fn = _timed(task.fn, cell)
    ticks0 = run.ticks
    wall0 = time.perf_counter()
    run.run(timeout_s=120.0)
    wall = time.perf_counter() - wall0
    n = run.ticks - ticks0
    per_task = {k: v[0] / n * 1e6 for k, v in sorted(acc.items(), key=lambda kv: -kv[1][0])}
    in_tasks = sum(per_task.values())
    return {
        "ticks": n,
        "us_per_ms_total": wall / n * 1e6,
        "us_per_ms_in_tasks": in_tasks,
        "us_per_ms_scheduling": wall / n * 1e6 - in_tasks,
        "us_per_ms_per_task": {k: round(v, 2) for k, v in per_task.items()},
        "budget_us_per_ms_at_target": 1000.0 / TARGET_SPEEDUP,
    }


def machine_yardstick_s(rounds: int = 3) -> float:
    """Best of `rounds` timings of a fixed interpreted loop (one million additions) [s].

    This machine's vCPUs run at about half or a third of their speed in some hours, and every
    figure here moves with them: the yardstick, taken in the same minutes, says which phase a
    result came from, so that results of different hours can be compared."""
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        total = 0
        for i in range(1_000_000):
            total += i
        best = min(best, time.perf_counter() - t0)
    return best


def profile(mission: str | Path, top: int = 25) -> str:
    run = _build(mission)
    prof = cProfile.Profile()
    prof.enable()
    run.run(timeout_s=120.0)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a 1 m line instead of the square")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    ap.add_argument("--profile", action="store_true", help="also print cProfile's top functions")
    args = ap.parse_args()
    mission: str | Path = QUICK_MISSION if args.quick else REPO / "examples" / "square.task"
    load = os.getloadavg()[0]
    yardstick = machine_yardstick_s()
    s = speedup(mission)
    b = breakdown(mission)
    result: dict[str, Any] = {
        "mission": "1 m line" if args.quick else "examples/square.task",
        "load_average_1min": load,
        "machine_yardstick_s": yardstick,
        "speedup": s,
        "target_speedup": TARGET_SPEEDUP,
        "breakdown": b,
        "kernels": kernels.in_use(),  # compiled (make kernels) or pure, as this run imported
    }
    print(
        f"mission {result['mission']}, load average {load:.2f} on {os.cpu_count()} cores, "
        f"machine yardstick {yardstick * 1e3:.0f} ms (a million interpreted additions)"
    )
    used = sorted(set(result["kernels"].values()))
    print(f"kernels: {', '.join(used) or 'none imported'} ({len(result['kernels'])} modules)")
    print(
        f"speed-up {s['speedup_wall']:.1f}x real time (the run's own line), "
        f"{s['speedup_cpu']:.1f}x per CPU second (target >= {TARGET_SPEEDUP:g}x): "
        f"{s['simulated_s']:.2f} s simulated in {s['wall_s']:.2f} s wall, {s['cpu_s']:.2f} s CPU"
    )
    if not args.quick:
        c = command(REPO / "examples" / "square.task")
        result["command"] = c
        print(
            f"whole command {c['command_s']:.2f} s (target {TARGET_COMMAND_S:g} s): run "
            f"{c['run_wall_s']:.2f} s at {c['speedup_line']:.1f}x, start-up and shutdown "
            f"{c['outside_run_s']:.2f} s"
        )
    print(
        f"cost per simulated ms: {b['us_per_ms_total']:.0f} us "
        f"(budget at {TARGET_SPEEDUP:g}x: {b['budget_us_per_ms_at_target']:.0f} us), "
        f"in tasks {b['us_per_ms_in_tasks']:.0f} us, scheduling {b['us_per_ms_scheduling']:.0f} us"
    )
    for name, us in b["us_per_ms_per_task"].items():
        if us >= 0.5:
            print(f"  {name:24s} {us:7.1f} us/ms")
    if args.profile:
        print(profile(mission))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
