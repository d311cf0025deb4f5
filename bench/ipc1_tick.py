"""Cost of IPC-1's tasks per tick, against the world's plant, while a mission moves the robot.

The budget is one 1 ms servo tick for everything IPC-1 does; this measures each task's share
(servo every tick, kinematics and mission every 10th, report every 200th) on this machine. The
plant is stepped between ticks but not timed.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from bench import bench_main, percentiles
from ipc1_control.executive import Controller
from link.bus import DriveState
from missions import parse_mission
from omnilab.robot import load_robot
from omnilab.runtime import Tick
from sim.plant import Plant
from sim.worldfile import World


class _Drive:
    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.state: DriveState | None = None

    def send_duties(self, duties: Any, t_s: float) -> None:
        self.plant.set_duties(duties)

    def latest_state(self) -> DriveState | None:
        return self.state


def run(quick: bool) -> dict[str, Any]:
    robot = load_robot()
    plant = Plant(robot, World(name="bench"))
    drive = _Drive(plant)
    c = Controller(robot, drive)
    dt = robot.rates.servo_period_s
    ticks = 2000 if quick else 20000
    kin_every = robot.rates.ticks(robot.rates.kinematics_period_s)
    mission_every = robot.rates.ticks(robot.rates.mission_period_s)
    report_every = robot.rates.ticks(robot.rates.report_period_s)
    times: dict[str, list[float]] = {"servo": [], "kinematics": [], "mission": [], "report": []}
    total = np.zeros(ticks)
    started = False
    for k in range(ticks):
        t = k * dt
        tick = Tick(k, t, dt)
        for i in range(len(robot.sonar.transducer)):  # an empty room: fresh "no echo"
            c.store_reading(i, None, t)
        drive.state = plant.drive_state(k + 1, k + 1, False)
        t0 = time.perf_counter()
        if k % kin_every == 0:
            a = time.perf_counter()
            c.kinematics_task(tick)
            times["kinematics"].append(time.perf_counter() - a)
        a = time.perf_counter()
        c.servo_task(tick)
        times["servo"].append(time.perf_counter() - a)
        if k % mission_every == 0:
            if not started and k > 100:
                c.mission.start(parse_mission("speed 0.5\nline by 20 0\n", robot=robot), t)
                started = True
            a = time.perf_counter()
            c.mission_task(tick)
            times["mission"].append(time.perf_counter() - a)
        if k % report_every == 0:
            a = time.perf_counter()
            c.report_task(tick)
            times["report"].append(time.perf_counter() - a)
        total[k] = time.perf_counter() - t0
        plant.step(dt)
    us = {name: percentiles(np.array(v) * 1e6) for name, v in times.items()}
    return {
        "ticks": ticks,
        "task_us": us,
        "tick_total_us": percentiles(total * 1e6),
        "limit_tick_us": dt * 1e6,
        "mode_at_end": c.system.mode.value,
        "distance_m": c.odometer.distance_m,
    }


if __name__ == "__main__":
    bench_main(run, "ipc1_tick")
