"""A plugin task of every kind in a mission on the three real processes (tests/plugin_kinds.py).

The plugin reaches IPC-1 as a user's would: a distribution on the processes' PYTHONPATH, found
through the `omnilab.tasks` entry points at IPC-1's start; the mission is started as a task file
through `ipc1/cmd`, held by the plugin's `halt` and resumed as the console would.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import plugin_kinds
import pytest
from integration.harness import Stack

from omnilab.recording import channels_of

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(120)
def test_a_plugin_task_of_every_kind_works_on_the_real_processes(
    stack: Stack, tmp_path: Path
) -> None:
    site = tmp_path / "site"
    plugin_kinds.install(site)
    env = stack.group.env
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(REPO), env.get("PYTHONPATH", "")])
    stack.up()
    assert stack.session is not None
    ipc2: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_ipc2(sample: Any) -> None:
        with lock:
            ipc2.append(json.loads(sample.payload.to_bytes()))

    sub = stack.session.declare_subscriber(stack.keys.ipc2_status, on_ipc2)
    try:
        truth0 = stack.truth.now
        task_file = tmp_path / "kinds.task"
        task_file.write_text(plugin_kinds.MISSION)
        t0 = time.monotonic()
        reply = stack.client.start_file(str(task_file))
        assert reply["ok"], reply
        pause = stack.wait_event("pause", 30.0, cause="halt by plugin")
        # The sensor control reached IPC-2 before the hold: sonar 0 off there, the others on.
        n = len(stack.robot.sonar.transducer)

        def ipc2_switched() -> bool:
            with lock:
                return bool(ipc2) and ipc2[-1]["enabled"] == [False] + [True] * (n - 1)

        stack.require(ipc2_switched, 5.0, "IPC-2 reporting sonar 0 off")
        stack.require(lambda: stack.status()["mode"] == "paused", 2.0, "IPC-1 reporting paused")
        assert stack.client.resume()["ok"]
        stack.wait_event("mission_done", 40.0, after_t=pause["t"])
        assert time.monotonic() - t0 < 60.0
        stack.settle()
    finally:
        sub.undeclare()
    report = stack.status()
    # The pose set moved the odometer, not the robot: both drove the same 0.3 m from there.
    # 1 cm: the real loops run beside other work on 2 cores (the virtual test holds 5 mm).
    odo = report["pose"]
    assert (odo["x"], odo["y"]) == pytest.approx(plugin_kinds.ODOMETER_END_M, abs=0.01)
    truth = stack.truth.now
    assert (truth.x - truth0.x, truth.y - truth0.y) == pytest.approx(
        plugin_kinds.TRUTH_END_M, abs=0.01
    )
    # The crawl setting capped the first hop's speed: its task took the crawl trapezoid (2.2 s)
    # plus the in-position hold (overload.time_s + a period), against 1.27 s at the default.
    # At least that (0.1 s for the report's timing), and at most 0.3 s more: the real loops
    # may settle later on a loaded machine or hold on a stalled world (CI saw +0.13 s once),
    # still far from the default's 0.93 s less.
    start = stack.find("task_start", task_index=2)
    done = stack.find("task_done", task_index=2)
    assert start is not None and done is not None
    hold_s = stack.robot.overload.time_s + stack.robot.rates.kinematics_period_s
    planned_s = plugin_kinds.CRAWL_HOP_S + hold_s
    assert planned_s - 0.1 <= done["t"] - start["t"] <= planned_s + 0.3, (start, done)
    # The record action wrote the file next to the task file; `record stop` closed it.
    recording = tmp_path / "kinds.mcap"
    assert stack.wait_event("task_done", 5.0, task_index=7)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not _closed(recording):
        time.sleep(0.1)
    assert "/odometry" in channels_of(recording)


def _closed(path: Path) -> bool:
    """A finished MCAP file: it ends with the magic bytes the writer puts last."""
    if not path.exists():
        return False
    data = path.read_bytes()
    return data.endswith(b"\x89MCAP0\r\n") and len(data) > 16
