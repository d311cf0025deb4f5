"""The console's screens on a fixed state: snapshots (pytest-textual-snapshot) and pilot tests of
what each key sends, against a recording backend (no processes, so the content is deterministic).

Snapshots are SVGs under tests/__snapshots__/; after an intended change of the screen, look at
the new one and accept it with `pytest tests/test_tui_screens.py --snapshot-update`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import queue
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from omnilab.robot import Robot
from omnilab_app.commands.up import start_failures
from tui import panels
from tui.app import JOG_RESEND_S, OBSTACLE_AHEAD_M, OmnilabConsole, Panel
from tui.bridge import NullBackend
from tui.demo import DEMO_NOW_S, DEMO_WALL_S, demo_state
from tui.screens import FaultScreen, HelpScreen, ProcessScreen, TaskPicker
from tui.state import ConsoleState, ProcessInfo

SIZE = (160, 48)


@pytest.fixture(autouse=True)
def utc(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Event-log stamps are local time: fix the zone so snapshots match on any machine."""
    monkeypatch.setenv("TZ", "UTC")
    time.tzset()
    yield
    monkeypatch.undo()
    time.tzset()


class Recorder(NullBackend):
    """Accepts every request (or refuses those named in `refuse`) and remembers them."""

    def __init__(self, refuse: dict[str, str] | None = None):
        super().__init__()
        self.refuse = refuse or {}
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()

    def command(self, request: dict[str, Any]) -> dict[str, Any]:
        self.sent.append(request)
        name = request["cmd"]
        if name in self.refuse:
            return {"ok": False, "cmd": name, "reason": self.refuse[name]}
        if name == "teach":
            return {"ok": True, "cmd": name, "index": 0, "point": {"x": 1, "y": 2, "heading": 0}}
        return {"ok": True, "cmd": name}

    def edit_world(self, edit: dict[str, Any]) -> dict[str, Any]:
        self.sent.append({"edit": edit})
        return {"ok": True}

    def set_faults(self, up: str, down: str) -> dict[str, Any]:
        self.sent.append({"faults": {"up": up, "down": down}})
        return {"ok": True}


class FakeClock:
    def __init__(self) -> None:
        self.t = DEMO_NOW_S

    def __call__(self) -> float:
        return self.t


def demo_app(robot: Robot, backend: NullBackend | None = None, clock: Any = None) -> OmnilabConsole:
    return OmnilabConsole(
        robot, backend or NullBackend(), state=demo_state(), clock=clock or (lambda: DEMO_NOW_S)
    )


class FakeSupervisor:
    """`omnilab up`'s children as fixed ProcessInfo records the test edits (no processes)."""

    run_dir = Path("/tmp")

    def __init__(self, procs: dict[str, ProcessInfo]):
        self.procs = procs
        self.restarted: list[str] = []

    def poll(self) -> dict[str, ProcessInfo]:
        return {n: dataclasses.replace(p) for n, p in self.procs.items()}

    def restart(self, name: str) -> None:
        self.restarted.append(name)

    def stop_all(self) -> None:
        return None


TRACEBACK = (
    "Traceback (most recent call last):\n"
    '  File "ipc2_sonar/host.py", line 225, in run_ipc2\n'
    "NameError: name 'REALTIME_PRIORITY' is not defined"
)


def starting_app(robot: Robot, ipc2_failed: bool = False) -> tuple[OmnilabConsole, FakeSupervisor]:
    """`omnilab up` 2.5 s after it started the three children: the world's liveliness token
    seen, IPC-2 and IPC-1 still starting (or IPC-2 exited with a traceback), nothing else yet."""
    state = ConsoleState(wall_clock=lambda: DEMO_WALL_S)  # fixed event-log stamps
    state.on_alive("world", True)
    t0 = DEMO_NOW_S - 2.5
    procs = {
        name: ProcessInfo(
            name, running=True, pid=pid, started_s=t0, timeout_s=20.0, log_path=f"/run/{name}.log"
        )
        for name, pid in (("world", 101), ("ipc2", 102), ("ipc1", 103))
    }
    if ipc2_failed:
        procs["ipc2"] = dataclasses.replace(
            procs["ipc2"], running=False, exit_code=1, log_tail=TRACEBACK
        )
    sup = FakeSupervisor(procs)
    app = OmnilabConsole(
        robot, NullBackend(), supervisor=sup, state=state, clock=lambda: DEMO_NOW_S
    )
    return app, sup


# -- snapshots ----------------------------------------------------------------------------------


def test_main_screen_snapshot(snap_compare: Any, robot: Robot) -> None:
    assert snap_compare(demo_app(robot), terminal_size=SIZE)


def test_fault_panel_snapshot(snap_compare: Any, robot: Robot) -> None:
    assert snap_compare(demo_app(robot), press=["f"], terminal_size=SIZE)


def test_help_screen_snapshot(snap_compare: Any, robot: Robot) -> None:
    assert snap_compare(demo_app(robot), press=["question_mark"], terminal_size=SIZE)


def test_mission_picker_snapshot(
    snap_compare: Any, robot: Robot, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """M: the task files of a fixed folder, each with its first comment as the description."""
    examples = tmp_path / "examples"
    examples.mkdir()
    (examples / "square.task").write_text("# A one-metre square.\nspeed 0.4\nmove 1 0\n")
    (examples / "arc.task").write_text("# Half a circle of radius 0.8 m.\narc 0.8 180\n")
    (examples / "bare.task").write_text("speed 0.2\n")
    monkeypatch.chdir(tmp_path)  # shown relative to the working folder: "examples/..."
    app = OmnilabConsole(
        robot,
        NullBackend(),
        state=demo_state(),
        clock=lambda: DEMO_NOW_S,
        task_folders=[examples],
    )
    assert snap_compare(app, press=["m"], terminal_size=SIZE)


def test_no_data_screen_snapshot(snap_compare: Any, robot: Robot) -> None:
    """Nothing has arrived yet: every panel says so instead of showing numbers."""
    app = OmnilabConsole(robot, NullBackend(), clock=lambda: DEMO_NOW_S)
    assert snap_compare(app, terminal_size=SIZE)


def test_starting_screen_snapshot(snap_compare: Any, robot: Robot) -> None:
    """Right after `omnilab up`: the console is on screen, the hosts panel says who is up and
    who is still starting, every other panel says it has no data yet."""
    app, _ = starting_app(robot)

    async def polled(pilot: Any) -> None:
        # The hosts panel shows the launcher's view from the first refresh tick on (REFRESH_S
        # after mount); on a loaded machine the snapshot came before it. Wait for it, then
        # bring every panel up to it (the slower ones redraw every few ticks).
        await settle(pilot, lambda: bool(app.state.processes))
        await redraw_panels(pilot, app)

    assert snap_compare(app, terminal_size=SIZE, run_before=polled)


def test_failed_host_snapshot(snap_compare: Any, robot: Robot) -> None:
    """IPC-2 exited while starting: the process screen opens by itself; behind it (escape) the
    hosts panel shows it failed with the last line of its log, and the event log says so."""
    app, _ = starting_app(robot, ipc2_failed=True)

    async def opened(pilot: Any) -> None:
        # The process screen opens on the first refresh tick that sees the exit: wait for it,
        # so that escape closes it (on a loaded machine the key came first), and bring every
        # panel behind it up to that state (CI once caught the "Alive" line a tick behind).
        await settle(pilot, lambda: isinstance(app.screen, ProcessScreen))
        await redraw_panels(pilot, app)

    assert snap_compare(app, press=["escape"], terminal_size=SIZE, run_before=opened)


# -- keys -> requests ---------------------------------------------------------------------------


async def redraw_panels(pilot: Any, app: OmnilabConsole) -> None:
    """Every panel of the main screen redrawn from the state now, then a frame."""
    for panel in app.screen_stack[0].query(Panel):
        panel.refresh_content()
    await pilot.pause()


async def settle(pilot: Any, until: Any, timeout_s: float = 3.0) -> None:
    """Let worker threads reply: pause until `until()` holds (bounded)."""
    deadline = time.monotonic() + timeout_s
    while not until() and time.monotonic() < deadline:
        await pilot.pause(0.02)
    assert until()


def test_keys_send_their_commands(robot: Robot) -> None:
    backend, clock = Recorder(), FakeClock()

    async def run() -> None:
        app = demo_app(robot, backend, clock)
        async with app.run_test(size=SIZE) as pilot:
            # a held key repeats ~30/s; within JOG_RESEND_S only the first press is sent
            await pilot.press("up", "up", "up")
            clock.t += JOG_RESEND_S + 0.01
            await pilot.press("w", "7", "Q", "e", "space", "x", "r", "plus", "p")
            await settle(pilot, lambda: len(backend.sent) == 10)
            assert [r["cmd"] for r in backend.sent] == [
                "jog", "jog", "jog", "jog", "jog", "stop", "estop", "reset", "speed", "pause",
            ]  # fmt: skip
            dirs = [r["dir"] for r in backend.sent[:5]]
            assert dirs == ["forward", "forward", "forward_left", "ccw", "cw"]
            assert backend.sent[8]["v"] == pytest.approx(0.25)  # demo 0.2 m/s + one 0.05 step
            await pilot.press("t")
            await settle(pilot, lambda: len(app.state.teach_points) == 3)
            assert (app.state.teach_points[-1].x_m, app.state.teach_points[-1].y_m) == (1, 2)

    asyncio.run(run())


def test_a_refused_command_shows_its_reason(robot: Robot) -> None:
    backend = Recorder(refuse={"jog": "emergency stop latched; reset first"})

    async def run() -> None:
        app = demo_app(robot, backend)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("up")
            await settle(pilot, lambda: bool(app.state.last_reply))
            assert app.state.last_reply == "refused jog: emergency stop latched; reset first"
            assert app.state.events[-1].endswith("refused jog: emergency stop latched; reset first")

    asyncio.run(run())


def test_fault_panel_checks_the_profile_then_sends_it(robot: Robot) -> None:
    backend = Recorder()

    async def run() -> None:
        app = demo_app(robot, backend)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("f")
            assert isinstance(app.screen, FaultScreen)
            app.screen.query_one("#up").value = "drop=2"  # type: ignore[attr-defined]
            await pilot.click("#apply")
            await pilot.pause()
            assert isinstance(app.screen, FaultScreen)  # a bad profile keeps the panel open
            error = str(app.screen.query_one("#fault-error").render())
            assert "drop" in error
            app.screen.query_one("#up").value = "drop=0.2,ber=1e-4"  # type: ignore[attr-defined]
            app.screen.query_one("#down").value = "cut=3s@5s"  # type: ignore[attr-defined]
            await pilot.pause(0.3)  # a button ignores clicks for 0.2 s after one (its effect)
            await pilot.click("#apply")
            await settle(pilot, lambda: bool(backend.sent))
            assert backend.sent == [{"faults": {"up": "drop=0.2,ber=1e-4", "down": "cut=3s@5s"}}]
            await pilot.press("f")
            assert isinstance(app.screen, FaultScreen)
            await pilot.click("#clear")
            await settle(pilot, lambda: len(backend.sent) == 2)
            assert backend.sent[1] == {"faults": {"up": "", "down": ""}}

    asyncio.run(run())


def test_obstacle_key_places_a_box_ahead_then_removes_it(robot: Robot) -> None:
    backend = Recorder()

    async def run() -> None:
        app = demo_app(robot, backend)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("g")
            await settle(pilot, lambda: bool(app.state.obstacle_id))
            edit = backend.sent[0]["edit"]
            # demo truth: at (1.012, 0.556) moving +y at 0.4 m/s: the box goes 1 m up the motion
            assert edit["op"] == "add"
            assert edit["center_m"] == pytest.approx([1.012, 0.556 + OBSTACLE_AHEAD_M])
            await pilot.press("g")
            await settle(pilot, lambda: not app.state.obstacle_id)
            assert backend.sent[-1] == {"edit": {"op": "remove", "id": edit["id"]}}

    asyncio.run(run())


def test_mission_picker_lists_examples_and_starts_the_choice(robot: Robot) -> None:
    backend = Recorder()

    async def run() -> None:
        app = demo_app(robot, backend)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("m")
            assert isinstance(app.screen, TaskPicker)
            names = [p.name for p in app.screen.files]
            assert "square.task" in names
            for _ in range(names.index("square.task")):
                await pilot.press("down")
            await pilot.press("enter")
            await settle(pilot, lambda: bool(backend.sent))
            assert backend.sent[0]["cmd"] == "start"
            assert backend.sent[0]["file"].endswith("examples/square.task")
            # the preview draws the plan: a 1 m square from the odometer pose
            await settle(pilot, lambda: bool(app.state.plan_path))
            xs = [p[0] for p in app.state.plan_path]
            assert max(xs) - min(xs) == pytest.approx(1.0, abs=1e-6)

    asyncio.run(run())


def test_help_lists_every_key_and_closes(robot: Robot) -> None:
    async def run() -> None:
        app = demo_app(robot)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("question_mark")
            assert isinstance(app.screen, HelpScreen)
            await pilot.press("escape")
            assert not isinstance(app.screen, HelpScreen)
            await pilot.press("q")
        assert app.return_value == 0

    asyncio.run(run())


def hosts_text(app: OmnilabConsole) -> str:
    return panels.hosts_panel(app.state, app.now(), 200).plain


def test_hosts_panel_follows_a_host_from_starting_to_up(robot: Robot) -> None:
    async def run() -> None:
        app, _ = starting_app(robot)
        async with app.run_test(size=SIZE) as pilot:
            await settle(pilot, lambda: "world" in app.state.processes)
            lines = hosts_text(app).splitlines()
            # the world's token was seen at the first poll, 2.5 s after its start
            assert lines[0] == "world  up        pid 101, seen up 2.5 s after start"
            assert lines[1].split()[:2] == ["IPC-2", "starting"]
            assert lines[2].split()[:2] == ["IPC-1", "starting"]
            app.backend.inbox.put(("alive", ("ipc1", True)))  # what the bridge queues
            await settle(pilot, lambda: app.state.processes["ipc1"].came_up)
            assert hosts_text(app).splitlines()[2].split()[:3] == ["IPC-1", "up", "pid"]
            assert not app.state.processes["ipc2"].came_up

    asyncio.run(run())


def test_a_host_that_dies_while_starting_is_shown_failed_and_fails_omnilab_up(
    robot: Robot,
) -> None:
    async def run() -> None:
        app, sup = starting_app(robot)
        async with app.run_test(size=SIZE) as pilot:
            await settle(pilot, lambda: "ipc2" in app.state.processes)
            sup.procs["ipc2"] = dataclasses.replace(
                sup.procs["ipc2"], running=False, exit_code=1, log_tail=TRACEBACK
            )
            await settle(pilot, lambda: isinstance(app.screen, ProcessScreen))
            ipc2 = hosts_text(app).splitlines()[1]
            assert ipc2.split()[:2] == ["IPC-2", "failed"]
            assert ipc2.endswith("NameError: name 'REALTIME_PRIORITY' is not defined"), ipc2
            assert "ipc2 FAILED while starting (exit code 1" in app.state.events[-1]
            # after the console: the error names the child and ends with its log
            error = start_failures(sup.poll(), app.state.processes, DEMO_NOW_S)
            assert error.startswith("ipc2 exited with code 1 while starting; end of /run/ipc2.log")
            assert error.endswith(TRACEBACK)
            assert "world" not in error and "ipc1" not in error  # up, and still starting

    asyncio.run(run())
