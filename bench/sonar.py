"""IPC-2 benchmark: per-sensor update rate versus the schedule's acoustic limit, and ping -> scan.

Starts `omnilab sim` (the empty 8 m room) and `omnilab ipc2` as real processes on free loopback
ports and plays IPC-1 over the serial line on Zenoh. Figures:
- per-sensor update rate, as IPC-2 measures it and as IPC-1 receives it (fired bits of the scans
  per second), next to the acoustic limit 1 / (groups x 2 r_max / c) and the limit on the 1 ms
  tick (a window closes at the first tick after 29.155 ms: 30 ms);
- ping -> scan handed to the line (the listening window, on the tick), and scan -> received by
  IPC-1's endpoint (queue, wire time at the baud rate, Zenoh, one receive tick): both processes
  stamp CLOCK_MONOTONIC of this one machine, so the difference needs no clock sync.
"""

from __future__ import annotations

import json
import math
import tempfile
import threading
import time
from typing import Any

import numpy as np

from bench import bench_main, percentiles
from ipc2_sonar.core import resolve_scan_mode, scan_wire_s
from link.endpoint import SerialEndpoint
from link.frames import Message, SonarScan
from link.keys import Keys
from link.session import open_session
from link.zenoh_wire import ZenohWire
from omnilab.robot import Robot, load_robot
from omnilab.runtime import Scheduler, WallClock
from omnilab_app.launcher import ProcessGroup, loopback_overrides, wait_for


def _measure(baud: int, duration_s: float) -> dict[str, Any]:
    overrides = [*loopback_overrides("benchsonar"), f"serial.baud={baud}"]
    robot: Robot = load_robot(None, overrides)
    sets = [a for o in overrides for a in ("--set", o)]
    keys = Keys.of(robot.network)
    session = open_session(robot.network, "ipc1")
    clock = WallClock()
    sched = Scheduler(clock, robot.rates.servo_period_s)
    wire = ZenohWire(session, keys, "ipc1")
    endpoint = SerialEndpoint(robot, "ipc1", wire, clock, sched)
    received: list[tuple[float, SonarScan]] = []
    statuses: list[dict[str, Any]] = []

    def on_message(msg: Message) -> None:
        if isinstance(msg, SonarScan):
            received.append((time.monotonic(), msg))

    endpoint.on_message = on_message
    sub = session.declare_subscriber(
        keys.ipc2_status, lambda s: statuses.append(json.loads(s.payload.to_bytes()))
    )
    thread = threading.Thread(target=sched.run, daemon=True)
    thread.start()
    with tempfile.TemporaryDirectory() as logs, ProcessGroup(logs) as group:
        try:
            group.start_omnilab("sim", ["sim", *sets])
            ipc2 = group.start_omnilab("ipc2", ["ipc2", *sets])
            if not wait_for(lambda: len(received) > 20, timeout_s=30.0):
                raise RuntimeError(f"no scans from IPC-2:\n{ipc2.tail()}")
            start = len(received)
            time.sleep(duration_s)
            window = received[start:]
            status = statuses[-1]
        finally:
            sched.stop()
            thread.join(timeout=2.0)
            sub.undeclare()
            wire.close()
            session.close()
    n = len(robot.sonar.transducer)
    span_s = window[-1][0] - window[0][0]
    fired = np.array([[(s.fired_mask >> i) & 1 for i in range(n)] for _, s in window[1:]])
    rx_rate = fired.sum(axis=0) / span_s
    lat_ms = [(t_rx - s.t_us * 1e-6) * 1e3 for t_rx, s in window]
    groups = len(status["groups"])
    acoustic_hz = 1.0 / (groups * robot.sonar.listen_window_s)
    tick = robot.rates.servo_period_s
    window_on_tick_s = math.ceil(robot.sonar.listen_window_s / tick - 1e-9) * tick
    tick_hz = 1.0 / (groups * window_on_tick_s)
    ping_to_line_ms = status["stats"]["last_ping_to_scan_s"] * 1e3
    lat = percentiles(lat_ms)
    mode = resolve_scan_mode("auto", robot)
    return {
        "baud": baud,
        "scan_mode": mode,
        "duration_s": span_s,
        "scans": len(window),
        "rate_hz": {
            "ipc2_measured": status["rate_hz"],
            "ipc1_received": [round(float(r), 3) for r in rx_rate],
            "acoustic_limit_hz": acoustic_hz,
            "limit_on_1ms_tick_hz": tick_hz,
            "ratio_to_acoustic": float(np.mean(status["rate_hz"]) / acoustic_hz),
            "pioneer_reference_hz": 1.0 / (8 * 0.040),  # one per bank every 40 ms, 8 a bank
            "limit": "ratio_to_acoustic -> 1 (tick quantisation alone gives 29.155/30 = 0.972)",
        },
        "ping_to_scan": {
            "ping_to_line_ms": ping_to_line_ms,
            "listen_window_ms": robot.sonar.listen_window_s * 1e3,
            "line_to_ipc1_ms": lat,
            "wire_time_ms": scan_wire_s(baud, n) * 1e3,
            "ping_to_ipc1_p50_ms": ping_to_line_ms + lat["p50"],
            "ping_to_ipc1_p99_ms": ping_to_line_ms + lat["p99"],
            "limit_ms": robot.sonar.listen_window_s * 1e3 + scan_wire_s(baud, n) * 1e3,
            "limit": "the echo window plus the scan's wire time; the rest is queue, Zenoh, ticks",
        },
        "ipc2_scheduler": status["scheduler"],
        "world_replies": status["world"],
        "link": {k: status["link"].get(k) for k in ("state", "frames_tx", "queue_drops")},
    }


def run(quick: bool) -> dict[str, Any]:
    if quick:
        return {"runs": [_measure(115200, 3.0)]}
    return {"runs": [_measure(115200, 10.0), _measure(9600, 10.0)]}


if __name__ == "__main__":
    bench_main(run, "sonar")
