"""World process benchmark: physics step + drive-bus codec per 1 ms tick, and the real process.

1. In process: `WorldCore.tick()` (decode the latest drive command, watchdog, physics step,
   encode drive/state) timed tick by tick: median and p99 against the 1 ms period.
2. The substep's chipmunk calls (three reads, two writes, the step) and one sonar ray, through
   pymunk's public properties and through sim/chipmunk.py's direct calls, per call set [us].
3. `omnilab sim` as a real process on loopback, driven at 1 kHz over Zenoh by this script as IPC-1
   would: the world's own tick lateness (from its final statistics), drive/state inter-arrival
   jitter and command -> state latency seen here, and the world's CPU use against one core.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench import bench_main, percentiles


def _in_process(ticks: int) -> dict[str, Any]:
    from link.bus import DriveCommand, encode_drive_command
    from omnilab.robot import load_robot
    from sim.process import WorldCore
    from sim.worldfile import load_world

    robot = load_robot()
    core = WorldCore(robot, load_world())
    period = robot.rates.physics_period_s
    spent = np.zeros(ticks)
    for k in range(ticks):
        t0 = time.perf_counter()
        core.latest_cmd = encode_drive_command(
            DriveCommand(seq=k + 1, t=0.0, duties=(0.3 * np.sin(k * 1e-3), 0.2, -0.25))
        )
        core.tick()
        spent[k] = time.perf_counter() - t0
    us = percentiles(spent * 1e6)
    return {
        "tick_us": us,
        "limit_us": period * 1e6,
        "substeps": core.plant.substeps,
        "share_of_period_p50": us["p50"] / (period * 1e6),
    }


def _chipmunk_calls(rounds: int) -> dict[str, Any]:
    import pymunk

    from sim import chipmunk
    from sim.worldfile import SonarSim

    space = pymunk.Space()
    body = pymunk.Body(60.0, 1.2)
    wall = pymunk.Segment(space.static_body, (2.0, -3.0), (2.0, 3.0), 0.0)
    space.add(body, pymunk.Circle(body, 0.25), wall)
    space.step(5e-4)
    direct = chipmunk.body_calls(body, space)
    public = chipmunk.public_calls(body, space)
    rays = chipmunk.RayCaster(space, pymunk.ShapeFilter())

    def substeps(calls: chipmunk.BodyCalls) -> float:
        handle, space_handle = calls.body, calls.space
        t0 = time.perf_counter()
        for _ in range(rounds):
            calls.angle(handle)
            v = calls.velocity(handle)
            _ = (v.x, v.y)
            calls.angular_velocity(handle)
            calls.set_force(handle, (0.1, 0.2))
            calls.set_torque(handle, 0.01)
            calls.step(space_handle, 5e-4)
        return (time.perf_counter() - t0) / rounds * 1e6

    def ray_public() -> float:
        t0 = time.perf_counter()
        for _ in range(rounds):
            space.segment_query_first((0.0, 0.0), (5.0, 0.1), 0.0, rays.filter)
        return (time.perf_counter() - t0) / rounds * 1e6

    def ray_direct() -> float:
        t0 = time.perf_counter()
        for _ in range(rounds):
            rays.first((0.0, 0.0), (5.0, 0.1))
        return (time.perf_counter() - t0) / rounds * 1e6

    timings = {
        "substep_public_us": lambda: substeps(public),
        "substep_direct_us": lambda: substeps(direct),
        "ray_public_us": ray_public,
        "ray_direct_us": ray_direct,
    }
    best = dict.fromkeys(timings, float("inf"))
    for _ in range(3):  # best of three, the four alternated: this machine's speed wanders
        for name, timed in timings.items():
            best[name] = min(best[name], timed())
    return {
        **best,
        "direct_in_use": direct.direct and rays.direct,
        "substeps_per_simulated_s": 2000,  # physics.substeps 2 at the 1 ms physics period
        # each of 8 transducers fires once a 120 ms cycle (4 groups x 30 ms), 9 rays a ping
        "rays_per_simulated_s": 8 * SonarSim().rays / 0.120,
    }


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _process(duration_s: float) -> dict[str, Any]:
    import zenoh

    from link.bus import DriveCommand, decode_drive_state, encode_drive_command
    from link.keys import Keys
    from link.session import open_session
    from omnilab.robot import load_robot
    from omnilab.runtime import Scheduler, Tick, WallClock
    from omnilab_app.launcher import ProcessGroup, loopback_overrides, wait_for

    # This script plays IPC-1 over Zenoh's drive/cmd and drive/state (bench.drive measures shm).
    overrides = [*loopback_overrides(), "network.drive_bus=zenoh"]
    robot = load_robot(None, overrides)
    keys = Keys.of(robot.network)
    arrivals: list[float] = []
    latency: list[float] = []
    sent: dict[int, float] = {}
    lock = threading.Lock()
    with tempfile.TemporaryDirectory() as tmp, ProcessGroup(tmp) as group:
        args = ["sim", "--duration", str(duration_s + 6.0)]
        for o in overrides:
            args += ["--set", o]
        child = group.start_omnilab("sim", args)
        session = open_session(robot.network, "ipc1")
        try:
            alive: list[str] = []
            last_cmd = [0]

            def on_state(sample: zenoh.Sample) -> None:
                now = time.perf_counter()
                state = decode_drive_state(sample.payload.to_bytes())
                with lock:
                    arrivals.append(now)
                    if state.cmd_seq > last_cmd[0]:
                        for seq in range(last_cmd[0] + 1, state.cmd_seq + 1):
                            t_sent = sent.pop(seq, None)
                            if t_sent is not None and seq == state.cmd_seq:
                                latency.append(now - t_sent)
                        last_cmd[0] = state.cmd_seq

            sub = session.declare_subscriber(keys.drive_state, on_state)
            tok = session.liveliness().declare_subscriber(
                keys.alive("world"), lambda s: alive.append(str(s.key_expr)), history=True
            )
            if not wait_for(lambda: bool(alive), 20.0):
                raise RuntimeError("world did not come up:\n" + child.tail())
            pub = session.declare_publisher(keys.drive_cmd, express=True)
            sched = Scheduler(WallClock(spin_s=0.0002), robot.rates.servo_period_s)
            seq = [0]

            def send(tick: Tick) -> None:
                seq[0] += 1
                with lock:
                    sent[seq[0]] = time.perf_counter()
                duty = 0.3 * float(np.sin(tick.t))
                pub.put(encode_drive_command(DriveCommand(seq[0], tick.t, (duty, -duty, 0.1))))

            sched.add_periodic("send", robot.rates.servo_period_s, send, priority=0)
            sched.run(duration_s=1.0)  # warm up
            with lock:
                arrivals.clear()
                latency.clear()
            cpu0, wall0 = _cpu_s(child.pid), time.perf_counter()
            sched.run(duration_s=duration_s)
            cpu1, wall1 = _cpu_s(child.pid), time.perf_counter()
            sub.undeclare()
            tok.undeclare()
            pub.undeclare()
        finally:
            session.close()
        group.stop("sim")
        final: dict[str, Any] = {}
        for line in child.log_path.read_text().splitlines():
            if "stopped: " in line:
                final = json.loads(line.split("stopped: ", 1)[1])
    gaps_ms = np.diff(np.array(arrivals)) * 1e3
    return {
        "world_cpu_cores": (cpu1 - cpu0) / (wall1 - wall0),
        "limit_cpu_cores": 1.0,
        "state_rate_hz": len(arrivals) / (wall1 - wall0),
        "limit_state_rate_hz": 1.0 / robot.rates.physics_period_s,
        "state_interarrival_jitter_ms": percentiles(np.abs(gaps_ms - 1.0)),
        "cmd_to_state_latency_ms": percentiles(np.array(latency) * 1e3),
        "world_tick_lateness_us": {
            "p50": final.get("late_p50_s", float("nan")) * 1e6,
            "p99": final.get("late_p99_s", float("nan")) * 1e6,
            "max": final.get("late_max_s", float("nan")) * 1e6,
        },
        "world_overruns": final.get("overruns"),
        "world_ticks": final.get("ticks"),
        "limit_lateness_us": robot.rates.physics_period_s * 1e6,
        "duration_s": duration_s,
    }


def run(quick: bool) -> dict[str, Any]:
    return {
        "in_process": _in_process(1000 if quick else 20000),
        "chipmunk_calls": _chipmunk_calls(2000 if quick else 50000),
        "world_process": _process(3.0 if quick else 60.0),
    }


if __name__ == "__main__":
    bench_main(run, "sim")
