"""What the viewers' servers cost the platform (issue 13, "Done when").

    .venv/bin/python -m bench.viewers [--quick] [--json FILE] [--window S]

`omnilab up --no-console` on free loopback ports, three times, each measured idle over a window
(20 s, quick 8 s) by the CPU of every process it started, all threads, from /proc
(bench.platform's reader):

- "off": the three hosts alone;
- "on": with `--foxglove PORT --ros2` (the bridge's router: a Zenoh peer of this benchmark, in
  place of rmw_zenohd), nobody looking;
- "watched": the same with one Foxglove client subscribed to every channel and one ROS-side
  subscriber on `<domain>/**` (every topic) plus a late-joiner on /tf_static.

Figures: "on" minus "off" against 0.1 core, "watched" minus "off" against 0.15 core, and the
live rates the watchers saw (odometry at rates.live_period_s). Measurements, not tests.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from bench import machine
from bench.platform import cpu_window, dumps, read_threads
from bench.system import figure

ON_LIMIT_CORES = 0.1  # the servers on, nobody looking
WATCHED_LIMIT_CORES = 0.15  # one subscriber to every topic
UP_TIMEOUT_S = 90.0
SETTLE_S = 3.0


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                stat = (entry / "stat").read_text()
                if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry.name))
    return out


@contextlib.contextmanager
def _platform(
    work: Path, viewers: bool, router: str, port: int
) -> Iterator[tuple[dict[str, int], list[str]]]:
    """`omnilab up --no-console` (with the viewers' servers), until every child is up: its
    processes by name, and the robot overrides it runs with."""
    from omnilab_app.launcher import ProcessGroup, loopback_overrides, wait_for

    overrides = [*loopback_overrides(f"benchviewers{os.getpid()}"), f'ros2.router="{router}"']
    sets = [a for o in overrides for a in ("--set", o)]
    extra = ["--foxglove", str(port), "--ros2"] if viewers else []
    group = ProcessGroup(work / "logs")
    try:
        up = group.start_omnilab(
            "up", ["up", "--no-console", *sets, *extra, "--run-dir", str(work / "run")]
        )
        if not wait_for(lambda: "all processes up" in up.tail(), UP_TIMEOUT_S):
            raise RuntimeError(f"omnilab up did not come up:\n{up.tail()}")
        pids = {"up": up.pid}
        for kid in _children(up.pid):
            argv = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
            if len(argv) > 3:
                pids[argv[3].decode()] = kid
        yield pids, overrides
    finally:
        group.close(timeout_s=5.0)


def _cpu(pids: dict[str, int], window_s: float) -> dict[str, Any]:
    clk = int(os.sysconf("SC_CLK_TCK"))
    before = {n: read_threads(p) for n, p in pids.items()}
    t0 = time.monotonic()
    time.sleep(window_s)
    elapsed = time.monotonic() - t0
    after = {n: read_threads(p) for n, p in pids.items()}
    per = {n: cpu_window(before[n], after[n], elapsed, clk, pids[n])["cores"] for n in pids}
    return {"cores": sum(per.values()), "per_process": per, "window_s": elapsed}


class _Watchers:
    """A Foxglove client on every channel and a ROS-side subscriber on every topic."""

    def __init__(self, port: int, ros_session: Any, domain_id: int) -> None:
        self.port = port
        self.counts: dict[str, int] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.ros_samples: dict[str, int] = {}

        def on_sample(sample: Any) -> None:
            with self._lock:
                k = str(sample.key_expr).split("/")[1]
                self.ros_samples[k] = self.ros_samples.get(k, 0) + 1

        self._sub = ros_session.declare_subscriber(f"{domain_id}/**", on_sample)
        self._thread = threading.Thread(target=lambda: asyncio.run(self._foxglove()), daemon=True)
        self._thread.start()

    async def _foxglove(self) -> None:
        import websockets

        async with websockets.connect(
            f"ws://127.0.0.1:{self.port}",
            subprotocols=["foxglove.sdk.v1"],  # type: ignore[list-item]
        ) as ws:
            channels: dict[int, str] = {}
            subscribed = False
            while not self._stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise" and not subscribed:
                        for ch in msg["channels"]:
                            channels[ch["id"]] = ch["topic"]
                        subs = [{"id": i, "channelId": c} for i, c in enumerate(channels)]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        by_sub = {i: channels[c] for i, c in enumerate(channels)}
                        subscribed = True
                    continue
                if frame[0] == 1 and subscribed:
                    topic = by_sub.get(struct.unpack_from("<I", frame, 1)[0], "?")
                    with self._lock:
                        self.counts[topic] = self.counts.get(topic, 0) + 1

    def reset(self) -> None:
        with self._lock:
            self.counts.clear()
            self.ros_samples.clear()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._sub.undeclare()


def run(quick: bool, *, window_s: float | None = None) -> dict[str, Any]:
    import zenoh

    from omnilab.robot import load_robot
    from omnilab_app.launcher import free_port

    window = window_s if window_s is not None else (8.0 if quick else 20.0)
    router = f"tcp/127.0.0.1:{free_port()}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    ros = zenoh.open(conf)
    result: dict[str, Any] = {"window_s": window, "load_average_at_start": list(os.getloadavg())}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            port = free_port()
            with _platform(work / "off", False, router, port) as (pids, _):
                time.sleep(SETTLE_S)
                result["off"] = _cpu(pids, window)
            port = free_port()
            with _platform(work / "on", True, router, port) as (pids, overrides):
                time.sleep(SETTLE_S)
                result["on"] = _cpu(pids, window)
                robot = load_robot(None, overrides)
                watchers = _Watchers(port, ros, robot.ros2.domain_id)
                try:
                    time.sleep(SETTLE_S)
                    watchers.reset()
                    result["watched"] = _cpu(pids, window)
                    seen = result["watched"]["window_s"]
                    result["foxglove_rates_hz"] = {
                        t: n / seen for t, n in sorted(watchers.counts.items())
                    }
                    result["ros_rates_hz"] = {
                        t: n / seen for t, n in sorted(watchers.ros_samples.items())
                    }
                finally:
                    watchers.close()
    finally:
        ros.close()
    result["load_average_at_end"] = list(os.getloadavg())
    off = result["off"]["cores"]
    result["figures"] = {
        "viewers on, nobody looking: extra CPU": figure(
            result["on"]["cores"] - off, "cores", ON_LIMIT_CORES, f"{ON_LIMIT_CORES} core idle"
        ),
        "viewers on, every topic watched: extra CPU": figure(
            result["watched"]["cores"] - off,
            "cores",
            WATCHED_LIMIT_CORES,
            f"{WATCHED_LIMIT_CORES} core, one subscriber to every topic",
        ),
        "platform alone, idle": figure(off, "cores", None, "the three hosts and `up`"),
        "Foxglove /odometry rate": figure(
            result.get("foxglove_rates_hz", {}).get("/odometry"),
            "Hz",
            None,
            "rates.live_period_s = 20 ms: 50 Hz",
        ),
        "ROS /odom rate": figure(
            result.get("ros_rates_hz", {}).get("odom"), "Hz", None, "50 Hz, as /odometry"
        ),
    }
    return result


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.viewers", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="8 s windows instead of 20 s")
    ap.add_argument("--window", metavar="S", type=float, default=None)
    ap.add_argument("--json", metavar="FILE", type=Path, default=None)
    args = ap.parse_args(argv)
    result = {"benchmark": "viewers", "machine": machine(), **run(args.quick, window_s=args.window)}
    text = dumps(result)
    path = args.json or (None if args.quick else Path(__file__).with_suffix(".json"))
    if path is not None:
        path.write_text(text + "\n")
    for name, fig in result["figures"].items():
        value = fig["value"]
        shown = "-" if value is None else f"{value:.3f} {fig['unit']}"
        print(f"{name:48s} {shown:>14s}  {fig['limit_text']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
