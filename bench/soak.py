"""A soak: missions in a loop over real processes, the serial line's fault profile changing every
minute, so that "nothing lost, nothing leaked" is a number (issue 14, item 5).

    omnilab bench soak --minutes 30          (python -m bench.soak --minutes 30)

`omnilab up --no-console` on free loopback ports; examples/square.task started again each time
the last one ended; every `PROFILE_PERIOD_S` the next fault profile of `PROFILES` on both
directions (`link/faults`, what `omnilab fault` sends). Every `SAMPLE_S`: each host's resident
memory and open descriptors (/proc), its tick lateness (its own status), both ends' frame
counters. Figures: RSS slope per host after the warm-up (least squares, MB per 10 minutes;
limit 1), descriptors after the warm-up (flat), frames unaccounted at each end (0), corrupted
readings accepted (0: IPC-1's `invalid` counts what it refused), missions completed and not.
Measurements, not tests; the short run in tests/integration/test_soak.py checks that it runs
and that its counters add up.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench import machine
from bench.platform import dumps
from bench.system import figure

REPO = Path(__file__).resolve().parent.parent
SQUARE = REPO / "examples" / "square.task"
PROFILES = (
    "none",
    "ber=1e-4,drop=0.02",
    "dup=0.01,reorder=0.01,delay=10ms,jitter=5ms",
    "garbage=0.001,ber=5e-5",
    "cut=2s@20s",
)
PROFILE_PERIOD_S = 60.0
SAMPLE_S = 10.0
WARMUP_S = 300.0  # the 5 minutes; a shorter run takes the first third
RSS_SLOPE_LIMIT_MB = 1.0  # per 10 minutes
HOSTS = ("sim", "ipc2", "ipc1")


def _children(pid: int) -> dict[str, int]:
    """`omnilab up`'s children by command (sim, ipc2, ipc1)."""
    out: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) != pid:
                continue
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            if len(argv) > 3:
                out[argv[3].decode()] = int(entry.name)
    return out


def rss_kb(pid: int) -> int | None:
    with contextlib.suppress(OSError, ValueError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return None


def open_fds(pid: int) -> int | None:
    with contextlib.suppress(OSError):
        return len(os.listdir(f"/proc/{pid}/fd"))
    return None


def slope_mb_per_10min(points: Sequence[tuple[float, float]]) -> float | None:
    """Least-squares slope of (seconds, kB) points, in MB per 10 minutes."""
    if len(points) < 3:
        return None
    n = len(points)
    mt = sum(t for t, _ in points) / n
    mv = sum(v for _, v in points) / n
    var = sum((t - mt) ** 2 for t, _ in points)
    if var == 0:
        return None
    k = sum((t - mt) * (v - mv) for t, v in points) / var  # kB per second
    return k * 600.0 / 1024.0


class _Watch:
    """IPC-1's report (via the client), IPC-2's status and IPC-1's events, latest of each."""

    def __init__(self, session: Any, keys: Any) -> None:
        from link.client import Ipc1Client

        self.ipc2: dict[str, Any] = {}
        self.events: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self.client = Ipc1Client(session, keys, on_event=self._on_event, timeout_s=5.0)
        self.sub = session.declare_subscriber(keys.ipc2_status, self._on_ipc2)

    def _on_event(self, event: dict[str, Any]) -> None:
        with self._lock:
            self.events.append(event)

    def _on_ipc2(self, sample: Any) -> None:
        with contextlib.suppress(ValueError):
            status = json.loads(sample.payload.to_bytes())
            if isinstance(status, dict):
                self.ipc2 = status

    def kinds(self) -> list[str]:
        with self._lock:
            return [str(e.get("event")) for e in self.events]

    def close(self) -> None:
        self.sub.undeclare()
        self.client.close()


def run(quick: bool, *, minutes: float | None = None, work: Path | None = None) -> dict[str, Any]:
    from link.faults import parse_link_faults
    from link.keys import Keys
    from link.session import open_session
    from link.zenoh_wire import put_faults
    from omnilab.robot import load_robot
    from omnilab_app.launcher import ProcessGroup, loopback_overrides, wait_for

    duration_s = 60.0 * (minutes if minutes is not None else (2.0 if quick else 30.0))
    warmup_s = min(WARMUP_S, duration_s / 3)
    overrides = [*loopback_overrides(f"soak{os.getpid()}"), 'network.foxglove=""']
    overrides.append('network.ros2=""')
    robot = load_robot(None, overrides)
    keys = Keys.of(robot.network)
    sets = [a for o in overrides for a in ("--set", o)]
    samples: list[dict[str, Any]] = []
    missions = {"started": 0, "completed": 0, "ended_otherwise": 0, "refused": 0}
    profiles_applied: list[str] = []
    with contextlib.ExitStack() as stack:
        base = work or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        group = stack.enter_context(ProcessGroup(base / "logs"))
        up = group.start_omnilab(
            "up", ["up", "--no-console", *sets, "--run-dir", str(base / "run")]
        )
        if not wait_for(lambda: "all processes up" in up.tail(), 90.0):
            raise RuntimeError(f"omnilab up did not come up:\n{up.tail()}")
        pids = _children(up.pid)
        session = stack.enter_context(open_session(robot.network, "console"))
        watch = _Watch(session, keys)
        stack.callback(watch.close)
        from link.client import sonar_fresh

        wait_for(lambda: sonar_fresh(watch.client.report()), 30.0)
        t0 = time.monotonic()
        next_sample = next_profile = t0
        seen = 0
        running = False
        while time.monotonic() - t0 < duration_s:
            now = time.monotonic()
            if now >= next_profile:
                text = PROFILES[len(profiles_applied) % len(PROFILES)]
                put_faults(session, keys, parse_link_faults(text, source="soak"))
                profiles_applied.append(text)
                next_profile += PROFILE_PERIOD_S
            kinds = watch.kinds()
            for kind in kinds[seen:]:
                if kind == "mission_done":
                    missions["completed"] += 1
                    running = False
                elif kind in ("mission_aborted", "task_failed", "estop"):
                    missions["ended_otherwise"] += 1
                    running = False
            seen = len(kinds)
            if not running:
                report = watch.client.report()
                if report is not None and report.mode == "estop":
                    watch.client.reset()
                reply = watch.client.start_file(str(SQUARE))
                if reply.get("ok"):
                    missions["started"] += 1
                    running = True
                else:
                    missions["refused"] += 1
            if now >= next_sample:
                samples.append(_sample(now - t0, pids, watch))
                next_sample += SAMPLE_S
            time.sleep(0.5)  # the soak's own pacing, not a platform task
        samples.append(_sample(time.monotonic() - t0, pids, watch))
        put_faults(session, keys, parse_link_faults("none", source="soak"))
    return _summary(duration_s, warmup_s, samples, missions, profiles_applied)


def _sample(t_s: float, pids: dict[str, int], watch: _Watch) -> dict[str, Any]:
    report = watch.client.status() or {}
    link1 = (report.get("link") or {}).get("stats", {})
    link2 = (watch.ipc2.get("link") or {}).get("stats", watch.ipc2.get("link") or {})
    executive = report.get("executive", {})
    keep = (
        "frames_good",
        "lost_frames",
        "crc_errors",
        "framing_errors",
        "invalid",
        "stale",
        "heartbeats_rx",
        "frames_unaccounted",
    )
    return {
        "t_s": t_s,
        "rss_kb": {h: rss_kb(p) for h, p in pids.items()},
        "fds": {h: open_fds(p) for h, p in pids.items()},
        "ipc1_late_p99_s": executive.get("late_p99_s"),
        "ipc1_overruns": executive.get("overruns"),
        "ipc1_link": {k: link1.get(k) for k in keep},
        "ipc2_link": {k: link2.get(k) for k in keep},
        "ipc2_late_p99_s": (watch.ipc2.get("scheduler") or {}).get("late_p99_s"),
    }


def _summary(
    duration_s: float,
    warmup_s: float,
    samples: list[dict[str, Any]],
    missions: dict[str, int],
    profiles: list[str],
) -> dict[str, Any]:
    after = [s for s in samples if s["t_s"] >= warmup_s]
    hosts = sorted({h for s in samples for h in s["rss_kb"]})
    slopes = {
        h: slope_mb_per_10min([(s["t_s"], s["rss_kb"][h]) for s in after if s["rss_kb"].get(h)])
        for h in hosts
    }
    fds = {
        h: [s["fds"].get(h) for s in (after[0], after[-1])] if after else [None, None]
        for h in hosts
    }
    last = samples[-1] if samples else {}
    unaccounted = {
        end: (last.get(end) or {}).get("frames_unaccounted") for end in ("ipc1_link", "ipc2_link")
    }
    worst_slope = max((v for v in slopes.values() if v is not None), default=None)
    fd_growth = max(
        (b - a for a, b in fds.values() if a is not None and b is not None), default=None
    )
    result: dict[str, Any] = {
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "profiles": profiles,
        "missions": missions,
        "rss_slope_mb_per_10min": slopes,
        "fds_after_warmup": fds,
        "frames_unaccounted": unaccounted,
        "samples": samples,
    }
    result["figures"] = {
        "worst RSS slope after the warm-up": figure(
            worst_slope, "MB/10 min", RSS_SLOPE_LIMIT_MB, f"{RSS_SLOPE_LIMIT_MB} MB per 10 min"
        ),
        "descriptor growth after the warm-up": figure(
            None if fd_growth is None else float(fd_growth), "fds", 0.0, "0 (flat)"
        ),
        "frames unaccounted, both ends": figure(
            None
            if None in unaccounted.values()
            else float(sum(abs(v) for v in unaccounted.values() if v is not None)),
            "frames",
            0.0,
            "0: every frame received or counted lost",
        ),
        "missions completed": figure(
            float(missions["completed"]), "", None, f"of {missions['started']} started"
        ),
    }
    return result


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--json", metavar="FILE", type=Path, default=None)
    args = ap.parse_args(argv)
    result = {"benchmark": "soak", "machine": machine(), **run(False, minutes=args.minutes)}
    text = dumps(result)
    if args.json is not None:
        args.json.write_text(text + "\n")
    for name, fig in result["figures"].items():
        value = fig["value"]
        shown = "-" if value is None or math.isnan(value) else f"{value:.3f} {fig['unit']}"
        print(f"{name:40s} {shown:>16s}  {fig['limit_text']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
