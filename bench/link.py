"""Benchmark of the serial line over Zenoh between two processes.

    .venv/bin/python -m bench.link [--quick] [--json FILE]

Latency: a sender process (IPC-2) sends a scan every 50 ms (an idle line, so no queueing) and
prints when each frame's last byte went on the wire; this process (IPC-1) notes when the receive
task handed the scan on. Both read CLOCK_MONOTONIC, which is one clock for every process of a
machine, so the difference is the latency from the last byte written to the message delivered.
It is reported next to the wire time of that frame at 115200 baud and next to the limit the
design sets (one 1 ms tick of the receiver).

Throughput: the sender asks for 4x the line's capacity (a scan every 1 ms at 115200 baud) and the
receiver counts bytes and good frames per second, next to the line rate baud / 10.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from link.frames import SonarScan, decode_frame
from omnilab.robot import load_robot
from omnilab_app.launcher import ProcessGroup, loopback_overrides, wait_for

SCAN_BYTES = 41


def _sender(overrides: list[str], period_s: float, trace: bool) -> int:
    """The IPC-2 side: scans at `period_s`; with `trace`, prints `done <scan_id> <t>` lines."""
    from link.selftest import LinkHost

    robot = load_robot(None, overrides)
    host = LinkHost(robot, "ipc2", scan_period_s=period_s)
    lines: list[str] = []
    lock = threading.Lock()
    if trace:

        def done(frame: bytes) -> None:
            t = time.monotonic()
            try:
                msg = decode_frame(frame[:-1]).message
            except ValueError:
                return
            if isinstance(msg, SonarScan):
                with lock:
                    lines.append(f"done {msg.scan_id} {t:.9f}")

        host.endpoint.tx.on_frame_done = done
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # close the session on SIGTERM
    host.start()
    print("ready", flush=True)
    try:
        while True:
            time.sleep(0.05)
            with lock:
                out, lines[:] = list(lines), []
            if out:
                print("\n".join(out), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        host.close()
    return 0


def _start_sender(
    pg: ProcessGroup, name: str, overrides: list[str], period_s: float, trace: bool
) -> None:
    argv = [sys.executable, "-m", "bench.link", "--sender", "--period", str(period_s)]
    if trace:
        argv.append("--trace")
    for o in overrides:
        argv += ["--set", o]
    pg.start(name, argv)


def bench_latency(n: int, log_dir: Path) -> dict[str, Any]:
    from link.selftest import LinkHost

    overrides = loopback_overrides("benchlat")
    robot = load_robot(None, overrides)
    handed: dict[int, float] = {}
    with ProcessGroup(log_dir) as pg:
        _start_sender(pg, "sender-lat", overrides, 0.05, True)
        with LinkHost(robot, "ipc1") as host:

            def got(m: object) -> None:
                if isinstance(m, SonarScan):
                    handed[m.scan_id] = time.monotonic()

            host.endpoint.on_message = got
            host.start()
            if not wait_for(lambda: len(handed) >= n + 10, 0.05 * (n + 10) * 3 + 15):
                raise RuntimeError(f"only {len(handed)} scans arrived: {pg.children}")
            time.sleep(0.3)  # let the sender's last trace lines out
        log = pg.children["sender-lat"].log_path
        pg.close()
    written: dict[int, float] = {}
    for line in log.read_text().splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "done":
            written[int(parts[1])] = float(parts[2])
    ids = sorted(set(written) & set(handed))[5:]  # skip the start-up
    lat = np.array([handed[i] - written[i] for i in ids])
    wire_s = SCAN_BYTES * 10 / 115200
    return {
        "frames": len(ids),
        "latency_median_ms": float(np.median(lat) * 1e3),
        "latency_p99_ms": float(np.percentile(lat, 99) * 1e3),
        "latency_max_ms": float(lat.max() * 1e3),
        "wire_time_ms_at_115200": wire_s * 1e3,
        "limit_ms": 1.0,
        "limit": "one receiver tick (1 ms) from last byte written to message handed on",
    }


def bench_throughput(duration_s: float, log_dir: Path, baud: int) -> dict[str, Any]:
    from link.selftest import LinkHost

    overrides = [*loopback_overrides("benchtp"), f"serial.baud={baud}"]
    robot = load_robot(None, overrides)
    frames = [0]
    with ProcessGroup(log_dir) as pg:
        _start_sender(pg, f"sender-tp-{baud}", overrides, 0.001, False)
        with LinkHost(robot, "ipc1") as host:
            host.endpoint.on_message = lambda m: frames.__setitem__(0, frames[0] + 1)
            host.start()
            ep = host.endpoint
            if not wait_for(lambda: ep.stats.bytes_rx > 5000, 20):
                raise RuntimeError("the sender never filled the line")
            s0 = ep.stats
            b0, f0, t0 = s0.bytes_rx, frames[0], time.monotonic()
            time.sleep(duration_s)
            b1, f1, t1 = ep.stats.bytes_rx, frames[0], time.monotonic()
            s1 = ep.stats
            # errors within the window only (joining a running line starts mid-frame)
            errors = s1.resyncs - s0.resyncs
    line_rate = baud / 10
    rate = (b1 - b0) / (t1 - t0)
    return {
        "baud": baud,
        "bytes_per_s": rate,
        "line_rate_bytes_per_s": line_rate,
        "ratio": rate / line_rate,
        "limit": "ratio within 0.95..1.05 (the line carries exactly its baud rate)",
        "messages_per_s": (f1 - f0) / (t1 - t0),
        "rx_errors": errors,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.link", description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--sender", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--period", type=float, default=0.05, help=argparse.SUPPRESS)
    parser.add_argument(
        "--set", action="append", default=[], dest="overrides", help=argparse.SUPPRESS
    )
    args = parser.parse_args(argv)
    if args.sender:
        return _sender(args.overrides, args.period, args.trace)
    log_dir = Path("/tmp") / f"omnilab-bench-link-{int(time.time())}"
    n = 60 if args.quick else 400
    result = {
        "latency": bench_latency(n, log_dir),
        "throughput": [
            bench_throughput(2.0 if args.quick else 5.0, log_dir, baud) for baud in (115200, 9600)
        ],
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
