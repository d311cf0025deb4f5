"""What recording costs IPC-1: `write` on the caller, the writer thread's pace, the 1 kHz loop.

IPC-1's recording load (docs/RECORDING.md) per second: /odometry, /plan, /wheels at 100 Hz,
/report at 5 Hz (a ~3 kB dict), /sonar at ~8 Hz, plus the Foxglove mirrors the writer derives.
Three figures, each next to its limit:
1. `write` on the caller's thread (the 10 ms task): p50/p99 [us] against the 1 ms tick;
2. the writer thread's throughput [records/s] against IPC-1's record rate;
3. the lateness of a 1 kHz WallClock scheduler (IPC-1's pacing: sleep, spin the last 200 us)
   with a 10 ms task handing it that load, with and without the recorder running: the GIL the
   writer thread holds is what could delay the tick.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench import bench_main, percentiles
from omnilab.recording import Recorder, load_recording, pose_record
from omnilab.runtime import Scheduler, Tick, WallClock

RECORDS_PER_S = 3 * 100 + 5 + 8  # odometry, plan, wheels; report; sonar


def _report(t: float) -> dict[str, Any]:
    """A report-sized dict (the real one has these sections; sizes as in a run)."""
    return {
        "t": t,
        "mode": "mission",
        "pose": {"x": 1.0, "y": 2.0, "heading": 0.3},
        "velocity_cmd": {"vx": 0.3, "vy": 0.0, "omega": 0.0},
        "wheels": {k: [0.1, 0.2, 0.3] for k in ("target_rad", "position_rad", "duty")},
        "sonar": [{"range_m": 1.0, "valid": True, "age_s": 0.05}] * 8,
        "link": {
            "up": True,
            "state": "up",
            "age_s": 0.01,
            "stats": {f"c{i}": i for i in range(30)},
        },
        "executive": {"tasks": {f"task{i}": {"runs": i, "p99_s": 1e-5} for i in range(8)}},
    }


def _load(rec: Recorder, t: float, k: int) -> None:
    """One 10 ms period of IPC-1's records."""
    rec.write("odometry", t, pose_record(t, 0.001 * k, 0.0, 0.0))
    rec.write("plan", t, pose_record(t, 0.001 * k, 0.0, 0.0))
    rec.write(
        "wheels",
        t,
        {"t": t, "target_rad": [0.1] * 3, "position_rad": [0.1] * 3, "velocity_rad_s": [0.0] * 3},
    )
    if k % 20 == 0:
        rec.write("report", t, _report(t))
    if k % 12 == 0:
        rec.write("sonar", t, {"t": t, "ranges_m": [1.0] * 8, "valid": [True] * 8})


def write_cost(tmp: Path, n: int) -> dict[str, Any]:
    rec = Recorder(max_queue=10 * n)
    rec.start(tmp / "cost.mcap")
    us = np.zeros(n)
    record = pose_record(0.0, 1.0, 2.0, 0.3)
    for i in range(n):
        t0 = time.perf_counter()
        rec.write("odometry", float(i), record)
        us[i] = (time.perf_counter() - t0) * 1e6
    rec.close(60.0)
    return {"write_us": percentiles(us), "limit_tick_us": 1000.0}


def throughput(tmp: Path, periods: int) -> dict[str, Any]:
    rec = Recorder(max_queue=1 << 30, flush_period_s=1000.0)  # drained only at stop
    path = tmp / "throughput.mcap"
    rec.start(path)
    for k in range(periods):
        _load(rec, k * 0.01, k)
    records = len(rec._queue)
    t0 = time.perf_counter()
    rec.close(300.0)
    wall_s = time.perf_counter() - t0
    messages = sum(len(v) for v in load_recording(path).values())
    return {
        "records": records,
        "messages_with_mirrors": messages,
        "records_per_s": records / wall_s,
        "limit_records_per_s": RECORDS_PER_S,
        "headroom": records / wall_s / RECORDS_PER_S,
        "bytes_per_s_of_run": path.stat().st_size / (periods * 0.01),
    }


def loop_lateness(tmp: Path, seconds: float, record: bool) -> dict[str, Any]:
    rec = Recorder()
    if record:
        rec.start(tmp / "loop.mcap")
    sched = Scheduler(WallClock(spin_s=0.0002), 0.001)
    counter = [0]

    def servo(_tick: Tick) -> None:  # a stand-in for the 1 ms work: some numpy
        np.dot(np.ones(3), np.ones(3))

    def mission(tick: Tick) -> None:
        counter[0] += 1
        _load(rec, tick.t, counter[0])

    sched.add_periodic("servo", 0.001, servo, priority=1)
    sched.add_periodic("mission", 0.01, mission, priority=4)
    sched.run(duration_s=seconds)
    rec.close(60.0)
    s = sched.stats.summary()
    return {
        "recording": record,
        "late_p50_us": s["late_p50_s"] * 1e6,
        "late_p99_us": s["late_p99_s"] * 1e6,
        "late_max_us": s["late_max_s"] * 1e6,
        "overruns": s["overruns"],
        "ticks": s["ticks"],
        "dropped": rec.dropped,
        "limit_tick_us": 1000.0,
    }


def run(quick: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        seconds = 3.0 if quick else 20.0
        return {
            "write": write_cost(tmp, 20_000 if quick else 200_000),
            "writer": throughput(tmp, 1000 if quick else 6000),
            "loop_without_recorder": loop_lateness(tmp, seconds, record=False),
            "loop_with_recorder": loop_lateness(tmp, seconds, record=True),
        }


if __name__ == "__main__":
    bench_main(run, "recording")
