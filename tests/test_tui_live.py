"""The console against real world, IPC-2 and IPC-1 processes over Zenoh on loopback.

One set of processes serves the module (starting them is most of the cost); each test leaves the
system as it found it (idle, no e-stop, faults cleared, IPC-2 running). The heavy loops run in
the child processes; the test process only runs the console under Textual's pilot.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from omnilab.launcher import ProcessGroup, loopback_overrides
from omnilab.robot import Robot, load_robot
from tui.app import OmnilabConsole
from tui.bridge import Bridge

pytestmark = pytest.mark.integration
SIZE = (160, 48)


class System:
    def __init__(self, group: ProcessGroup, robot: Robot, sets: list[str]):
        self.group, self.robot, self.sets = group, robot, sets

    def start(self, name: str, command: str) -> None:
        self.group.start_omnilab(name, [command, *self.sets])


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    overrides = loopback_overrides()
    sets = [a for o in overrides for a in ("--set", o)]
    group = ProcessGroup(tmp_path_factory.mktemp("tui-live") / "logs")
    try:
        sys_ = System(group, load_robot(None, overrides), sets)
        sys_.start("world", "sim")
        sys_.start("ipc2", "ipc2")
        sys_.start("ipc1", "ipc1")
        yield sys_
    finally:
        group.close(timeout_s=3.0)


def console(system: System, **kw: Any) -> tuple[OmnilabConsole, Bridge]:
    bridge = Bridge(system.robot)
    return OmnilabConsole(system.robot, bridge, **kw), bridge


async def until(pilot: Any, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        await pilot.pause(0.05)
    raise AssertionError(f"not within {timeout_s} s: {what}")


async def connected(pilot: Any, app: OmnilabConsole) -> None:
    """Status from IPC-1, truth from the world and the world's map have all arrived."""
    s = app.state
    await until(
        pilot,
        lambda: s.ipc1.data is not None and s.truth.data is not None and s.world is not None,
        20.0,
        "status, truth and world reach the console",
    )
    await until(pilot, lambda: s.alive.get("ipc2", False), 10.0, "IPC-2 alive")


def run(coro: Any) -> None:
    asyncio.run(coro)


def truth_xy(app: OmnilabConsole) -> tuple[float, float]:
    p = app.state.true_pose()
    assert p is not None
    return p[0], p[1]


def mode(app: OmnilabConsole) -> str:
    return str((app.state.ipc1.data or {}).get("mode"))


def test_up_moves_forward_in_truth_space_stops_x_estops_r_resets(system: System) -> None:
    async def go() -> None:
        app, bridge = console(system)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await connected(pilot, app)
                x0, y0 = truth_xy(app)
                h0 = app.state.true_pose()[2]  # type: ignore[index]
                # hold "up" for 1.5 s as a terminal repeats it (~30/s)
                t_end = time.monotonic() + 1.5
                while time.monotonic() < t_end:
                    await pilot.press("up")
                    await pilot.pause(0.03)
                x1, y1 = truth_xy(app)
                # forward is the body x axis: the displacement is along the heading
                moved = (x1 - x0) * math.cos(h0) + (y1 - y0) * math.sin(h0)
                side = -(x1 - x0) * math.sin(h0) + (y1 - y0) * math.cos(h0)
                assert moved > 0.1, f"moved {moved:.3f} m forward"
                assert abs(side) < 0.3 * moved
                await pilot.press("space")
                await until(pilot, lambda: mode(app) == "idle", 3.0, "stop -> idle")
                xa, ya = truth_xy(app)
                await pilot.pause(0.5)
                assert math.dist((xa, ya), truth_xy(app)) < 0.01  # at rest
                await pilot.press("x")
                await until(pilot, lambda: mode(app) == "estop", 3.0, "X -> e-stop")
                await pilot.press("up")  # refused while latched, with the reason shown
                await until(
                    pilot, lambda: app.state.last_reply.startswith("refused jog"), 3.0, "refusal"
                )
                await pilot.press("r")
                await until(pilot, lambda: mode(app) == "idle", 3.0, "R -> idle")
        finally:
            bridge.close()

    run(go())


def test_teach_then_replay_revisits_the_point(system: System, tmp_path: Path) -> None:
    (tmp_path / "replay.task").write_text("speed 0.3\nteach replay\n")

    async def go() -> None:
        app, bridge = console(system, task_folders=[tmp_path])
        try:
            async with app.run_test(size=SIZE) as pilot:
                await connected(pilot, app)
                await pilot.press("t")
                await until(pilot, lambda: bool(app.state.teach_points), 3.0, "teach point")
                taught = truth_xy(app)
                t_end = time.monotonic() + 2.0
                while time.monotonic() < t_end:  # jog away, sideways
                    await pilot.press("a")
                    await pilot.pause(0.03)
                await until(pilot, lambda: mode(app) == "idle", 3.0, "deadman -> idle")
                away = truth_xy(app)
                assert math.dist(away, taught) > 0.1
                await pilot.press("m")
                await pilot.press("enter")  # the only file: replay.task
                await until(pilot, lambda: mode(app) == "mission", 3.0, "mission started")
                await until(pilot, lambda: mode(app) == "idle", 15.0, "mission done")
                back = truth_xy(app)
                # the odometer drives back; truth agrees within the odometer's drift over < 1 m
                assert math.dist(back, taught) < 0.03, (back, taught)
        finally:
            bridge.close()

    run(go())
