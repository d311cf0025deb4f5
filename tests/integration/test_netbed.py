"""The three hosts on three "machines" (network namespaces joined by a bridge, tests/netbed.py),
the drive bus on Zenoh, the observer on a fourth: a mission runs across them, and unplugging
IPC-2's cable for 3 s pauses the motion ("cannot see") until it is back (issue 14, items 1-2).

Bounds (default robot): IPC-1 declares the line down `serial.down_timeout_s` after the last
frame, and frames (scans, heartbeats) come every `serial.heartbeat_period_s` at the latest; the
obstacle check treats a down line as "cannot see"; after the line is back the mission waits its
hold (1 s, mission.HOLD_S) and replans the rest.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from omnilab.robot import load_robot
from omnilab_app.launcher import ProcessGroup

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import netbed

REPO = Path(__file__).resolve().parents[2]
MISSION = "speed 0.3\naccel 0.5\nline by 2 0\n"  # omnilab check: 2 m in 7.27 s
CUT_AFTER_S, CUT_FOR_S = 1.5, 3.0


def _need_netns() -> None:
    why = netbed.available()
    if why and os.environ.get("CI") == "true":
        pytest.fail(f"CI must run the multi-host tests: {why}")
    if why:
        pytest.skip(why)


@pytest.mark.timeout(150)
def test_a_mission_across_three_machines_pauses_while_ipc2_is_unplugged(tmp_path: Path) -> None:
    _need_netns()
    robot = load_robot()
    bed = netbed.NetBed().up()
    group = ProcessGroup(tmp_path / "logs", die_with_parent=True)
    observer: subprocess.Popen[str] | None = None
    lines: list[dict[str, Any]] = []
    try:
        sets = bed.network_overrides(f"netbed-{os.getpid()}")
        args = [a for s in sets for a in ("--set", s)]
        cli = [sys.executable, "-m", "omnilab_app.cli"]
        group.start("world", bed.run_in("world", [*cli, "sim", *args]))
        group.start("ipc2", bed.run_in("ipc2", [*cli, "ipc2", *args, "--world-timeout", "40"]))
        group.start("ipc1", bed.run_in("ipc1", [*cli, "ipc1", *args]))
        observe = [sys.executable, str(REPO / "tests" / "netbed.py"), "observe"]
        observer = subprocess.Popen(
            bed.run_in("obs", [*observe, "--mission", MISSION, *args, "--timeout", "100"]),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=REPO,
        )
        started = threading.Event()

        def read() -> None:
            assert observer is not None and observer.stdout is not None
            for line in observer.stdout:
                try:
                    record = json.loads(line)
                except ValueError:
                    record = {"text": line.rstrip()}
                lines.append(record)
                if record.get("event", {}).get("event") == "mission_start":
                    started.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        assert started.wait(80.0), _logs(group, lines)
        time.sleep(CUT_AFTER_S)
        bed.link("ipc2", up=False)
        time.sleep(CUT_FOR_S)
        bed.link("ipc2", up=True)
        observer.wait(timeout=90)
        reader.join(timeout=5)
    finally:
        if observer is not None and observer.poll() is None:
            observer.kill()
            observer.wait()
        group.close(timeout_s=5.0)
        bed.down()
    assert bed.ns("ipc1") not in netbed.namespaces()  # nothing left behind
    events = [r["event"] for r in lines if "event" in r]
    kinds = [e["event"] for e in events]
    assert "mission_done" in kinds, _logs(group, lines)

    def first(kind: str, after: float = -math.inf, **match: Any) -> dict[str, Any]:
        found = [
            e
            for e in events
            if e["event"] == kind
            and e["t"] >= after
            and all(e.get(k) == v for k, v in match.items())
        ]
        assert found, (kind, match, kinds)
        return found[0]

    start = first("mission_start")
    down = first("link_down", start["t"])
    pause = first("pause", start["t"], cause="cannot see")
    up = first("link_up", down["t"])
    resume = first("resume", up["t"])
    done = first("mission_done", resume["t"])
    # The line is declared down within down_timeout_s + a heartbeat of the last frame, so the
    # outage IPC-1 sees lasts the cut minus at most that, plus the first frame's way back (0.5 s).
    late = robot.serial.down_timeout_s + robot.serial.heartbeat_period_s
    assert CUT_FOR_S - late <= up["t"] - down["t"] <= CUT_FOR_S + 0.5, (down, up)
    assert down["t"] <= pause["t"] < up["t"]
    assert done["t"] > resume["t"]
    final = next(r for r in reversed(lines) if "truth" in r and "report_pose" in r)
    begin = next(r for r in lines if r.get("ready"))
    # The whole 2 m along +x, by the world's own truth, within 2 cm after a stop and a replan.
    dx = final["truth"]["x"] - begin["truth"]["x"]
    dy = final["truth"]["y"] - begin["truth"]["y"]
    assert math.hypot(dx - 2.0, dy) < 0.02, (dx, dy)


def _logs(group: ProcessGroup, lines: list[dict[str, Any]]) -> str:
    tails = "".join(f"\n--- {n}:\n{c.tail(12)}" for n, c in group.children.items())
    return f"observer: {lines[-10:]}{tails}"
