"""Jogging from the console beside a CPU-bound process never trips the overload e-stop.

Issue 11 found `omnilab up`, then holding Up, e-stopping the robot ("motor current 2.7 A above
2.2 A") on a busy machine: late 1 ms ticks let the following error grow and the catch-up current
looked like a wall push. This drives the console in a real terminal as a person does, with one
CPU-bound process beside it, in every jog direction, and asks IPC-1 whether it ever e-stopped.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from link.client import Ipc1Client
from link.keys import Keys
from link.session import open_session
from omnilab.robot import load_robot
from omnilab_app.launcher import loopback_overrides, wait_for
from omnilab_app.tmux import ALIVE, Tmux, children, odometer_x, running, up_argv

# Each direction held for 1.25 s (25 presses 50 ms apart, as a terminal repeats a held key):
# at the jog speed, 0.2 m/s, ~0.25 m each way, then the opposite way, so the robot stays within
# ~0.3 m of the centre of the 8 m empty room: jog has no obstacle stop, the walls are 3.75 m off.
# Forward/back, left/right, the two diagonals and both rotations: 8 holds of 1.25 s = 10 s.
HOLDS = ("Up", "Down", "Left", "Right", "7", "3", "Q", "E")
PRESSES = 25
GAP_S = 0.05


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_jogging_every_way_beside_a_cpu_hog_never_estops(
    tmp_path: Path, cpu_hog: subprocess.Popen[bytes]
) -> None:
    overrides = loopback_overrides()
    robot = load_robot(None, overrides)
    tmux = Tmux("-jog")
    kids: list[int] = []
    session = open_session(robot.network, "console")
    client = Ipc1Client(session, Keys.of(robot.network))
    try:
        tmux.start(up_argv(tmp_path / "run", overrides), tmp_path, {"PYTHONFAULTHANDLER": "1"})
        tmux.wait_for(
            "every process alive and IPC-1's odometer",
            lambda s: ALIVE.search(s) and odometer_x(s) is not None,
            90,
        )
        kids = children(tmux.pid)
        assert wait_for(lambda: client.status() is not None, 20.0), "no report from IPC-1"
        for key in HOLDS:
            tmux.keys(*[key] * PRESSES, gap_s=GAP_S)
        tmux.wait_for("the jog ends (deadman)", lambda s: re.search(r"Mode\s+idle", s), 15)
        time.sleep(0.5)  # one more report (200 ms) after the robot stopped
        report = client.status()
        assert report is not None
        estops = [e for e in client.events if e.get("event") == "estop"]
        assert not estops, estops
        assert report["mode"] != "estop" and not report["overload"]["tripped"], report["overload"]
        # It did jog: the odometer travelled about 2 m in all (8 holds of ~0.25 m or ~0.3 rad);
        # at least half of the translation shows on a loaded machine.
        assert report["odometer"]["distance_m"] > 0.5, report["odometer"]
    finally:
        client.close()
        session.close()
        tmux.close()
        for kid in kids:
            if running(kid):
                os.kill(kid, signal.SIGKILL)
