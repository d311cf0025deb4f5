"""The console against real world, IPC-2 and IPC-1 processes over Zenoh on loopback.

One set of processes serves the module (starting them is most of the cost), started by the same
`Supervisor` `omnilab up` uses, so the process screen and its restart button are the real ones.
Each test leaves the system as it found it (idle, no e-stop, faults cleared, IPC-2 running). The
heavy loops run in the child processes; the test process only runs the console under Textual's
pilot. Assertions read what the operator reads: the panels' text.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import re
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from textual.widgets import Button, Input

from omnilab.robot import Robot, load_robot
from omnilab_app.commands.up import Supervisor
from omnilab_app.launcher import loopback_overrides
from tui import panels
from tui.app import OmnilabConsole
from tui.bridge import Bridge
from tui.screens import FaultScreen, ProcessScreen, TaskPicker

pytestmark = pytest.mark.integration
SIZE = (160, 48)
# A process restarted on this loaded 2-core test machine has been seen to need 15 s from exec to
# its Zenoh session (imports and start-up starved of CPU), so "back" gets a wide deadline; the
# console itself sees a restarted peer within its connect retry period (link/session.py, <= 1 s).
RESTART_S = 40.0


class System:
    def __init__(self, sup: Supervisor, robot: Robot):
        self.sup, self.robot = sup, robot

    def alive(self, name: str) -> bool:
        return self.sup.group.children[name].alive()


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    overrides = loopback_overrides()
    args = argparse.Namespace(robot=None, overrides=overrides, world=None)
    sup = Supervisor(args, tmp_path_factory.mktemp("tui-live") / "logs")
    try:
        for name in ("world", "ipc2", "ipc1"):
            sup.start(name)
        yield System(sup, load_robot(None, overrides))
    finally:
        sup.stop_all()


def console(system: System, **kw: Any) -> tuple[OmnilabConsole, Bridge]:
    bridge = Bridge(system.robot)
    return OmnilabConsole(system.robot, bridge, supervisor=system.sup, **kw), bridge


async def until(pilot: Any, cond: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Poll `cond` on the UI loop; the time it took, or fail naming `what`."""
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return time.monotonic() - t0
        await pilot.pause(0.05)
    app = pilot.app
    seen = f"{app.state.last_reply!r}\n{link_text(app)}\nevents: {list(app.state.events)[-5:]}"
    raise AssertionError(f"not within {timeout_s} s: {what}\nscreen {app.screen!r}: {seen}")


async def connected(pilot: Any, app: OmnilabConsole) -> None:
    """Status from IPC-1, truth from the world and the world's map have all arrived."""
    s = app.state
    await until(
        pilot,
        lambda: s.ipc1.data is not None and s.truth.data is not None and s.world is not None,
        RESTART_S,
        "status, truth and world reach the console",
    )
    await until(pilot, lambda: s.alive.get("ipc2", False), RESTART_S, "IPC-2 alive")
    await until(pilot, lambda: link_state(app) == "up", RESTART_S, "the serial line up")
    await until(pilot, lambda: s.ipc2.fresh(app.now()), RESTART_S, "IPC-2's status")


async def tap(pilot: Any, *keys: str, gap_s: float = 0.03) -> None:
    """Keys as a terminal delivers them, one event each, `gap_s` apart (a held key: ~30/s).

    Not `pilot.press`: it waits after each key for the process to go idle (Textual's
    wait_for_idle: under 1 ms of CPU in 20 ms, for up to 1 s, twice), which a console taking
    50 truth samples a second never is, so every press would cost 2 s and a "held" key would
    send one jog command.
    """
    for key in keys:
        pilot.app.simulate_key(key)
        await pilot.pause(gap_s)


async def push(pilot: Any, selector: str, timeout_s: float = 5.0) -> None:
    """Press a button of the active screen once it is mounted there (a click's effect).

    Not `pilot.click`: on a loaded machine a modal screen may not be laid out yet when the
    click's coordinates are taken, and the click then lands on nothing.
    """
    app = pilot.app
    await until(pilot, lambda: bool(app.screen.query(selector)), timeout_s, selector)
    app.screen.query_one(selector, Button).press()
    await pilot.pause(0.05)


async def hold(pilot: Any, key: str, seconds: float) -> None:
    """Hold a key down for `seconds`: the terminal repeats it about 30 times a second."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        await tap(pilot, key)


def run(coro: Any) -> None:
    asyncio.run(coro)


def truth_xy(app: OmnilabConsole) -> tuple[float, float]:
    p = app.state.true_pose()
    assert p is not None
    return p[0], p[1]


def mode(app: OmnilabConsole) -> str:
    return str((app.state.ipc1.data or {}).get("mode"))


def link_text(app: OmnilabConsole) -> str:
    """The link panel as the operator reads it."""
    return panels.link_panel(app.state, app.now()).plain


def link_state(app: OmnilabConsole) -> str:
    m = re.search(r"Link\s+(\S+)", link_text(app))
    return m.group(1) if m else ""


def counter(app: OmnilabConsole, name: str) -> int:
    """A counter of the link panel ('crc', 'framing', 'gaps', ...); -1 when not shown."""
    m = re.search(rf"\b{name} (\d+)", link_text(app))
    return int(m.group(1)) if m else -1


def test_up_moves_forward_in_truth_space_stops_x_estops_r_resets(system: System) -> None:
    async def go() -> None:
        app, bridge = console(system)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await connected(pilot, app)
                x0, y0 = truth_xy(app)
                h0 = app.state.true_pose()[2]  # type: ignore[index]
                # hold "up" for 1.5 s as a terminal repeats it (~30/s)
                await hold(pilot, "up", 1.5)

                def forward_side() -> tuple[float, float]:
                    # forward is the body x axis: the displacement is along the heading
                    x1, y1 = truth_xy(app)
                    return (
                        (x1 - x0) * math.cos(h0) + (y1 - y0) * math.sin(h0),
                        -(x1 - x0) * math.sin(h0) + (y1 - y0) * math.cos(h0),
                    )

                # Held for all 1.5 s at 0.2 m/s (0.5 m/s^2 to reach it, 0.04 m lost) the robot
                # covers ~0.26 m plus the deadman's 0.6 s; 0.1 m leaves room for a starved UI
                # loop on a loaded machine. The truth keeps arriving while the deadman runs.
                await until(pilot, lambda: forward_side()[0] > 0.1, 2.0, "0.1 m forward")
                moved, side = forward_side()
                assert abs(side) < 0.3 * moved
                await tap(pilot, "space")
                await until(pilot, lambda: mode(app) == "idle", 5.0, "stop -> idle")
                xa, ya = truth_xy(app)
                await pilot.pause(0.5)
                assert math.dist((xa, ya), truth_xy(app)) < 0.01  # at rest
                await tap(pilot, "x")
                await until(pilot, lambda: mode(app) == "estop", 5.0, "X -> e-stop")
                await tap(pilot, "up")  # refused while latched, with the reason shown
                await until(
                    pilot, lambda: app.state.last_reply.startswith("refused jog"), 5.0, "refusal"
                )
                await tap(pilot, "r")
                await until(pilot, lambda: mode(app) == "idle", 5.0, "R -> idle")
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
                await tap(pilot, "t")
                await until(pilot, lambda: bool(app.state.teach_points), 5.0, "teach point")
                taught = truth_xy(app)
                taught_odo = app.state.teach_points[-1]
                await hold(pilot, "a", 2.0)  # jog away, sideways
                await until(pilot, lambda: mode(app) == "idle", 5.0, "deadman -> idle")
                away = truth_xy(app)
                assert math.dist(away, taught) > 0.1
                await tap(pilot, "m")
                await until(pilot, lambda: isinstance(app.screen, TaskPicker), 5.0, "picker")
                await tap(pilot, "enter")  # the only file: replay.task

                def replayed() -> bool:
                    # Seen running, or done already: on a loaded machine the 200 ms reports can
                    # reach the console late enough to miss a 2 s mission's "mission" mode.
                    # (no mission ran before this one in this test)
                    done = any("mission_done" in e for e in app.state.events)
                    return mode(app) == "mission" or done

                await until(pilot, replayed, 10.0, "mission started")
                await until(pilot, lambda: mode(app) == "idle", 15.0, "mission done")
                back = truth_xy(app)
                odo = app.state.odo_pose()
                assert odo is not None
                # IPC-1 drives the odometer back to the taught pose (its end tolerance is mm)
                assert math.dist(odo[:2], (taught_odo.x_m, taught_odo.y_m)) < 0.02, odo
                # Truth agrees within the odometer's drift over ~1 m of jog and return: the
                # odometer cannot see wheel slip (a deadman stop after a held key skids a
                # little), so a few cm are physics, not a fault of the replay.
                assert math.dist(back, taught) < 0.1, (back, taught)
        finally:
            bridge.close()

    run(go())


@pytest.mark.timeout(60)
def test_a_fault_profile_from_the_panel_reaches_ipc2_and_breaks_frames_at_ipc1(
    system: System,
) -> None:
    async def go() -> None:
        app, bridge = console(system)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await connected(pilot, app)
                assert "Faults none" in link_text(app)
                broken0 = counter(app, "crc") + counter(app, "framing")
                resync0 = counter(app, "resync")
                await tap(pilot, "f")
                await until(pilot, lambda: isinstance(app.screen, FaultScreen), 5.0, "F panel")
                screen = app.screen
                screen.query_one("#up", Input).value = "drop=0.5,seed=3"  # what was typed
                await push(pilot, "#apply")
                # IPC-2's own status echoes the profile it applies: it arrived over Zenoh
                await until(
                    pilot,
                    lambda: "Faults up:drop=0.5,seed=3  IPC-2 tx: " in link_text(app),
                    10.0,
                    "the profile and IPC-2's dropped chunks shown",
                )
                # Chunks are what one 1 ms tick of the 115200 baud UART carries (about 11 bytes),
                # so a frame spans several: dropping half the chunks breaks nearly every frame
                # (a crc or framing error and a resync), while only a frame lost whole is a gap.
                # IPC-2 sends tens of frames a second: 10 broken ones come within a few seconds.
                await until(
                    pilot,
                    lambda: (
                        counter(app, "crc") + counter(app, "framing") >= broken0 + 10
                        and counter(app, "resync") >= resync0 + 10
                    ),
                    8.0,
                    "crc/framing/resync rising",
                )
                assert counter(app, "gaps") >= 0
                await tap(pilot, "f")
                await until(pilot, lambda: isinstance(app.screen, FaultScreen), 5.0, "F panel")
                await push(pilot, "#clear")
                await until(pilot, lambda: "Faults none" in link_text(app), 10.0, "cleared")
                # errors stop, so the line leaves "degraded" (no error in the last second)
                await until(pilot, lambda: link_state(app) == "up", 10.0, "line up again")
        finally:
            bridge.close()

    run(go())


@pytest.mark.timeout(90)
def test_a_killed_ipc2_shows_down_and_the_process_screen_restarts_it(system: System) -> None:
    async def go() -> None:
        app, bridge = console(system)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await connected(pilot, app)
                assert re.search(r"Alive\s+world\s+ipc2\s+ipc1", link_text(app)), link_text(app)
                system.sup.group.signal("ipc2", signal.SIGKILL)
                # Zenoh closes a killed peer's transport at once (its socket resets), so its
                # liveliness token goes and IPC-1 drops the line; the supervisor sees the exit.
                await until(
                    pilot,
                    lambda: (
                        "ipc2 DOWN(exit -9)" in link_text(app)
                        and not app.state.alive.get("ipc2", True)
                        and link_state(app) == "down"
                    ),
                    5.0,
                    "IPC-2 down and the link down",
                )
                # Seen within the 5 s above: the UI's 0.1 s drain, IPC-1's 0.2 s report, the link
                # panel's 0.4 s refresh, and slack for a UI loop starved on a loaded 2-core
                # machine (the lease, 1 s, is not involved). How long it took is a figure for a
                # benchmark, not a pass mark: it was 2.3 s once beside a full test suite.
                # a dead child opens the process screen on it, with its log's end
                await until(
                    pilot, lambda: isinstance(app.screen, ProcessScreen), 5.0, "process screen"
                )
                assert app.screen.focus_name == "ipc2"  # type: ignore[attr-defined]
                await push(pilot, "#restart-ipc2")
                await until(pilot, lambda: system.alive("ipc2"), 5.0, "ipc2 started again")
                await until(
                    pilot,
                    lambda: app.state.alive.get("ipc2", False) and link_state(app) == "up",
                    RESTART_S,
                    "IPC-2 alive and the link up again",
                )
                assert re.search(r"Alive\s+world\s+ipc2\s+ipc1", link_text(app)), link_text(app)
                assert app.state.processes["ipc2"].restarts == 1
                assert any("ipc2 is back" in e for e in app.state.events)
        finally:
            bridge.close()

    run(go())
