"""A plugin task of every kind runs in a mission on the virtual clock, as the built-ins do.

The plugin (tests/plugin_kinds.py) is a distribution on sys.path, found through the
`omnilab.tasks` entry points; none of its classes is a built-in, so the mission runner can only
act on what each asks for (missions.actions). The real processes: tests/integration/.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterator
from pathlib import Path

import plugin_kinds
import pytest

from missions import load_mission, load_registry
from omnilab.recording import channels_of
from omnilab.robot import Robot
from omnilab_app.virtual import VirtualRun, new_recorder
from sim.worldfile import load_world


@pytest.fixture
def kinds_on_path(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    root = tmp_path / "site"
    plugin_kinds.install(root)
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    yield root
    sys.modules.pop("omnilab_kinds", None)


def test_a_plugin_task_of_every_kind_works_in_a_virtual_mission(
    kinds_on_path: Path, tmp_path: Path, robot: Robot
) -> None:
    registry = load_registry()
    task_file = tmp_path / "kinds.task"
    task_file.write_text(plugin_kinds.MISSION)
    mission = load_mission(task_file, robot, registry=registry)
    recorder = new_recorder({"mode": "virtual"})
    run = VirtualRun(robot, load_world("empty"), seed=2, recorder=recorder)
    try:
        run.boot()
        run.start_mission(mission)
        # Until the plugin's hold: then the operator resumes, as from the console.
        s = run.run(timeout_s=30.0, until=lambda r: any(e["event"] == "pause" for e in r.events))
        pause = next(e for e in s.events if e["event"] == "pause")
        assert pause["cause"] == "halt by plugin", s.text()
        assert run.controller.system.mode.value == "paused"
        # The sensor control reached IPC-2 (ACKed before the hold): sonar 0 off there, others on.
        assert list(run.sonar.schedule.enabled) == [False] + [True] * (
            len(robot.sonar.transducer) - 1
        )
        run.command("resume")
        s = run.run(timeout_s=30.0)
    finally:
        recorder.stop()
        recorder.wait_closed(30.0)
    assert s.completed, s.text()
    # The pose set moved the odometer, not the robot: both drove the same 0.3 m from there.
    assert (s.odometer["x"], s.odometer["y"]) == pytest.approx(
        plugin_kinds.ODOMETER_END_M, abs=5e-3
    )
    assert (s.truth["x"], s.truth["y"]) == pytest.approx(plugin_kinds.TRUTH_END_M, abs=5e-3)
    # The setting capped the first hop's speed: its duration is the crawl trapezoid's, plus the
    # in-position hold before task_done (overload.time_s and one period, ipc1_control/mission.py).
    starts = {e["task_index"]: e["t"] for e in s.events if e["event"] == "task_start"}
    dones = {e["task_index"]: e["t"] for e in s.events if e["event"] == "task_done"}
    hold_s = robot.overload.time_s + robot.rates.kinematics_period_s
    assert dones[2] - starts[2] == pytest.approx(plugin_kinds.CRAWL_HOP_S + hold_s, abs=0.03)
    # The record action wrote the file, closed by the built-in `record stop`.
    recording = tmp_path / "kinds.mcap"
    assert recording.exists()
    assert "/odometry" in channels_of(recording)
