"""Cost of IPC-1's per-tick pure work: servo step (3 PID wheels + odometer) and overload check.

The executive has one 1 ms tick for everything; this measures how much of it the pure servo core
takes on this machine, so the rest of the budget (Zenoh publish, sensor receive, report) is known.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from bench import bench_main, percentiles
from ipc1_control.bases import PeriodDisplacement
from ipc1_control.overload import OverloadMonitor
from ipc1_control.servo_loop import ServoLoop
from omnilab.robot import load_robot


def run(quick: bool) -> dict[str, Any]:
    robot = load_robot()
    loop = ServoLoop.from_robot(robot)
    monitor = OverloadMonitor.from_robot(robot)
    ticks = 2000 if quick else 20000
    tick_s = robot.rates.servo_period_s
    # The inputs as the executive gives them (Controller.servo_task): encoder counts and
    # currents as the drive state's tuples, the output's plain-float rows, duties and the
    # state's sequence number, so the same code paths are timed.
    counts: tuple[int, ...] = (0, 0, 0)
    servo_us, overload_us = np.zeros(ticks), np.zeros(ticks)
    currents = (0.5, 0.5, 0.5)
    for k in range(ticks):
        d = PeriodDisplacement(k // 10, 0.003, 0.0, 0.006)
        t0 = time.perf_counter()
        out = loop.tick(counts, d)
        t1 = time.perf_counter()
        monitor.update(
            tick_s, out.following_errors_rad, currents, out.velocities_rad_s, out.duties, k + 1
        )
        t2 = time.perf_counter()
        # A perfect plant: the wheels where the targets are, in whole counts.
        counts = tuple(round(q / loop.rad_per_count) for q in out.targets_rad)
        servo_us[k], overload_us[k] = (t1 - t0) * 1e6, (t2 - t1) * 1e6
    budget_us = tick_s * 1e6
    servo = percentiles(servo_us, (50, 99))
    return {
        "ticks": ticks,
        "servo_step_us": servo,
        "overload_check_us": percentiles(overload_us, (50, 99)),
        "limit_tick_us": budget_us,
        "servo_p99_fraction_of_tick": servo["p99"] / budget_us,
    }


if __name__ == "__main__":
    bench_main(run, "servo_step")
