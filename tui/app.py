"""The operator console (paper module a): status, map, sonar, keyboard jog, menu actions.

Threads: the UI runs on Textual's loop. The backend (tui.bridge) fills a queue from Zenoh threads;
an interval timer drains it into `ConsoleState` and refreshes the panels, so widgets only observe
state. Every request (jog, e-stop, mission start, world edit, faults) runs in a worker thread and
its reply comes back to the UI with `call_from_thread`: the screen never waits on the network.

Jog: terminals send no key release, only repeats of a held key, so each press (or repeat) sends
`jog DIR` at most every JOG_RESEND_S; IPC-1's deadman stops the robot when the repeats stop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar, Protocol

from rich.cells import cell_len
from rich.segment import Segment
from rich.style import Style
from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.geometry import Region
from textual.strip import Strip
from textual.widget import Widget
from textual.widgets import Footer, Static

from omnilab.robot import Robot
from tui import mapview, panels
from tui.bridge import Backend
from tui.screens import (
    FaultChoice,
    FaultScreen,
    HelpScreen,
    PoseChoice,
    PoseScreen,
    ProcessScreen,
    TaskPicker,
    task_files,
)
from tui.state import ConsoleState, ProcessInfo, TeachPoint, host_state

JOG_RESEND_S = 0.1  # a held key repeats ~30/s; one command per 0.1 s keeps the deadman fed
REFRESH_S = 0.1  # queue drain and map redraw: at most 10 Hz, the rows that changed
PANEL_TICKS = 2  # panels at most every 2nd tick (5 Hz): IPC-1 and IPC-2 report at 5 Hz
SLOW_PANEL_TICKS = 4  # link and sonar figures at 2.5 Hz: they change on every report (rtt,
# heartbeat age, lateness, centimetres of range), and each pass of Textual's compositor over a
# panel cost ~20 ms of CPU here (0.09 core at 4.4 passes/s idle); the map shows the beams at 10 Hz
JOG_SPEED_STEP_M_S = 0.05
OBSTACLE_ID = "console-obstacle"
OBSTACLE_AHEAD_M = 1.0  # centre of the G obstacle in front of the robot's centre
OBSTACLE_SIZE_M = (0.3, 0.5)


class Supervisor(Protocol):
    """The child processes behind the console (`omnilab up`); absent for `omnilab tui`."""

    run_dir: Path

    def poll(self) -> dict[str, ProcessInfo]: ...

    def restart(self, name: str) -> None: ...

    def stop_all(self) -> None: ...


class MapWidget(Widget):
    """The top view, drawn line by line (Textual's line API) and only where it changed.

    `redraw()` (from the console's tick) rasterises only when what the map shows changed (the
    scene, zoom, follow, size) and then repaints only the rows whose runs of (text, style)
    differ: an idle robot costs no repaint, a moving one the rows it crosses. Repainting the
    whole map on every 50 Hz truth sample was most of the console's CPU.
    """

    DEFAULT_CSS = "MapWidget { height: 1fr; width: 1fr; }"

    def __init__(self, console: OmnilabConsole, **kw: Any):
        super().__init__(**kw)
        self.console = console
        self.m_per_px: float | None = None  # None: fit the whole world
        self.follow = False
        self._inputs: Any = None  # what the rows below were drawn from
        self._rows: list[tuple[tuple[str, str], ...]] = []  # runs (text, style) per screen row
        self._strips: list[Strip] = []
        self._styles: dict[str, Style] = {}
        self.repaints = 0  # rows repainted since start (a figure for bench.console)

    def _view(self) -> mapview.View:
        cols, rows = max(1, self.size.width), max(1, self.size.height - 1)
        bounds = (self.console.state.world or {}).get("bounds_m") or [-4.2, -4.2, 4.2, 4.2]
        return mapview.fit_view(bounds, cols, rows)

    def lines(self, scene: mapview.Scene) -> list[tuple[tuple[str, str], ...]]:
        """The map's rows and its legend line, each as runs of (text, style)."""
        c = self.console
        cols, rows = max(1, self.size.width), max(1, self.size.height - 1)
        view = self._view()
        if self.m_per_px is not None:
            view.m_per_px = self.m_per_px
        pose = scene.true_pose or scene.odo_pose
        if self.follow and pose is not None:
            view.center_x_m, view.center_y_m = pose[0], pose[1]
        out = mapview.render(scene, view, cols, rows).runs()
        name = (c.state.world or {}).get("name", "no world yet")
        legend = (
            f"{name}  {view.m_per_px * 2 * 10:.2f} m per 10 cells"
            f"{'  follow' if self.follow else ''}  "
            "robot ○→ odometer, grey truth; sonar green=echo red=none; yellow plan; ✕ teach"
        )
        if cell_len(legend) > cols:  # cut at a word, not inside one
            legend = legend[: cols + 1].rsplit(" ", 1)[0]
        out.append(((legend, "dim"),))
        return out

    def redraw(self, force: bool = False) -> int:
        """Re-rasterise if the inputs changed; repaint the rows that differ. Returns how many."""
        c = self.console
        if self.size.width <= 0 or self.size.height <= 0:
            return 0
        scene = panels.scene_of(c.state, c.robot, c.now())
        world = c.state.world or {}
        inputs = (scene, tuple(self.size), self.m_per_px, self.follow, world.get("name"),
                  world.get("bounds_m"))  # fmt: skip
        if inputs == self._inputs and not force:
            return 0
        self._inputs = inputs
        rows = self.lines(scene)
        width = self.size.width
        if len(rows) != len(self._rows) or force:
            self._rows = rows
            self._strips = [self._strip(r, width) for r in rows]
            self.refresh()
            self.repaints += len(rows)
            return len(rows)
        changed = [y for y, row in enumerate(rows) if row != self._rows[y]]
        for y in changed:
            self._rows[y] = rows[y]
            self._strips[y] = self._strip(rows[y], width)
        if changed:  # one region from the first to the last changed row: Textual's compositor
            # pays per region, so 30 one-row regions (a moving robot's beams) cost more than one
            self.refresh(Region(0, changed[0], width, changed[-1] - changed[0] + 1))
        self.repaints += len(changed)
        return len(changed)

    def _strip(self, runs: tuple[tuple[str, str], ...], width: int) -> Strip:
        base = self.rich_style
        segments = []
        for text, name in runs:
            style = self._styles.get(name)
            if style is None:
                style = self._styles[name] = base + Style.parse(name) if name else base
            segments.append(Segment(text, style))
        return Strip(segments).crop_extend(0, width, base)

    def render_line(self, y: int) -> Strip:
        if y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.size.width, self.rich_style)

    def on_resize(self) -> None:
        self._styles.clear()  # the base style may come from a new theme or size's CSS
        self.redraw(force=True)

    def zoom(self, factor: float) -> None:
        current = self.m_per_px or self._view().m_per_px
        self.m_per_px = min(1.0, max(0.002, current * factor))
        self.redraw()


class Panel(Static):
    """A bordered status panel whose content is a function of the console state."""

    DEFAULT_CSS = "Panel { border: round $primary; padding: 0 1; height: auto; }"

    def __init__(self, title: str, content: Callable[[], Any], every: int = PANEL_TICKS, **kw: Any):
        super().__init__(**kw)
        self.border_title = title
        self.content_fn = content
        self.every = every  # refreshed at most every `every` ticks of the console
        self.dirty = True  # data arrived since its last refresh

    def on_mount(self) -> None:
        self._last: Any = None
        self._shape: int | None = None
        self.refresh_content()

    def refresh_content(self) -> bool:
        """Update only on a change, and re-lay the screen out only when the panel's height may
        change (another line count, or a line long enough to wrap). Returns whether it changed."""
        content = self.content_fn()
        if content == self._last:
            return False
        shape = _shape(content, self.content_size.width)
        self.update(content, layout=shape is None or shape != self._shape)
        self._last, self._shape = content, shape
        return True


def _shape(content: Any, width: int) -> int | None:
    """A Text's line count when no line can wrap at `width`; None when one might (or not Text)."""
    if not isinstance(content, Text) or width <= 0:
        return None
    lines = content.plain.split("\n")
    if any(cell_len(line) > width for line in lines):
        return None
    return len(lines)


class OmnilabConsole(App[int]):
    """The console app. `backend` talks to the platform; `supervisor` owns child processes."""

    TITLE = "omnilab console"
    CSS = """
    Screen { layout: vertical; }
    #top { height: 1fr; }
    #left { width: 1fr; }
    #map-box { border: round $secondary; height: 1fr; }
    #side { width: 62; }
    #events { height: 8; border: round $primary; padding: 0 1; }
    ModalScreen { align: center middle; }
    #dialog { width: 90; height: auto; max-height: 90%; border: thick $accent;
              background: $surface; padding: 1 2; }
    #dialog OptionList { height: auto; max-height: 14; }
    #buttons { height: auto; }
    #buttons Button { margin: 1 1 0 0; }
    .logtail { color: $text-muted; border-left: thick $error; padding-left: 1; }
    """
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("up,w", "jog('forward')", "jog", key_display="↑↓←→"),
        Binding("down,s", "jog('back')", "back", show=False),
        Binding("left,a", "jog('left')", "left", show=False),
        Binding("right,d", "jog('right')", "right", show=False),
        Binding("7", "jog('forward_left')", show=False),
        Binding("9", "jog('forward_right')", show=False),
        Binding("1", "jog('back_left')", show=False),
        Binding("3", "jog('back_right')", show=False),
        Binding("Q", "jog('ccw')", "rotate", key_display="Q/E"),
        Binding("E,e", "jog('cw')", show=False),
        Binding("space", "stop", "stop"),
        Binding("plus,equals_sign", "speed(1)", show=False),
        Binding("minus,underscore", "speed(-1)", show=False),
        Binding("t,T", "teach", "teach"),
        Binding("m,M", "mission", "mission"),
        Binding("p,P", "pause", "pause"),
        Binding("x,X", "estop", "E-STOP"),
        Binding("r,R", "reset", "reset"),
        Binding("o,O", "set_pose", show=False),
        Binding("f,F", "faults", "faults"),
        Binding("g,G", "obstacle", "obstacle"),
        Binding("l,L", "record", show=False),
        Binding("z", "zoom(0.7)", show=False),
        Binding("Z", "zoom(1.43)", show=False),
        Binding("v,V", "follow", show=False),
        Binding("u,U", "processes", show=False),
        Binding("ctrl+s", "save_svg", show=False),
        Binding("question_mark", "help", "keys"),
        Binding("q", "quit_all", "quit"),
        Binding("ctrl+c", "quit_all", show=False, priority=True),
    ]

    def __init__(
        self,
        robot: Robot,
        backend: Backend,
        *,
        supervisor: Supervisor | None = None,
        state: ConsoleState | None = None,
        clock: Callable[[], float] = time.monotonic,
        task_folders: list[Path] | None = None,
        record_dir: Path | None = None,
        startup: list[dict[str, Any]] | None = None,
        on_screen: Callable[[], None] | None = None,
    ):
        super().__init__()
        self.robot = robot
        self.backend = backend
        self.supervisor = supervisor
        self.state = state or ConsoleState()
        self.now = clock
        repo_examples = Path(__file__).resolve().parent.parent / "examples"
        self.task_folders = task_folders or [Path.cwd() / "examples", repo_examples, Path.cwd()]
        self.record_dir = record_dir or (supervisor.run_dir if supervisor else Path.cwd())
        self._last_jog: tuple[str, float] = ("", -math.inf)
        self._faults = ("", "")
        self._shown_dead: set[str] = set()
        self._last_full_s = -math.inf
        self._ticks = 0
        self._pending = False  # data arrived (or a second passed) that the map has not drawn
        self._startup = list(startup or [])  # commands sent once IPC-1 first reports
        self._on_screen = on_screen
        self.state.supervised = supervisor is not None
        self.state.jog_speed_m_s = min(self.state.jog_speed_m_s, robot.limits.max_speed_m_s)

    # -- layout ---------------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        s, now = self.state, self.now
        with Horizontal(id="top"):
            with Vertical(id="left"):
                with Vertical(id="map-box") as box:
                    box.border_title = "map"
                    yield MapWidget(self, id="map")
                yield Panel("hosts", self._hosts_text, id="hosts")
            with Vertical(id="side"):
                yield Panel("status", lambda: panels.status_panel(s, now()), id="status")
                yield Panel("wheels", lambda: panels.wheels_panel(s, now()), id="wheels")
                yield Panel(
                    "link · IPC-2 · executive",
                    lambda: panels.link_panel(s, now()),
                    every=SLOW_PANEL_TICKS,
                    id="link",
                )
                yield Panel(
                    "sonar",
                    lambda: panels.sonar_panel(s, now(), self.robot, 30),
                    every=SLOW_PANEL_TICKS,
                    id="sonar",
                )
        yield Panel("events", lambda: panels.events_panel(s, 6), id="events")
        yield Footer()

    def _hosts_text(self) -> Text:
        panel = getattr(self, "_hosts", None)
        width = panel.content_size.width if panel is not None else 0
        return panels.hosts_panel(self.state, self.now(), width or 90)

    def on_mount(self) -> None:
        # kept: `self.query` looks at the active screen, which may be a modal over this one
        self._map = self.query_one(MapWidget)
        self._hosts = self.query_one("#hosts", Panel)
        self._panels = list(self.query(Panel))
        self.set_interval(REFRESH_S, self.tick)
        # The screen first, then what competes with it for the CPU: Zenoh's import and session,
        # and `on_screen` (`omnilab up` starts its three children there).
        self.call_after_refresh(self._after_first_frame)

    def _after_first_frame(self) -> None:
        self.run_worker(self._start_backend, thread=True, exclusive=False, group="backend")
        if self._on_screen is not None:
            self.run_worker(self._run_on_screen, thread=True, exclusive=False, group="start")

    def _start_backend(self) -> None:
        try:
            self.backend.start()
        except Exception as exc:  # shown, not fatal: the console still works as a viewer
            self.call_from_thread(self.state.log, f"cannot connect: {exc}")

    def _run_on_screen(self) -> None:
        assert self._on_screen is not None
        try:
            self._on_screen()
        except Exception as exc:  # e.g. a child that cannot be executed: shown, not fatal
            self.call_from_thread(self.state.log, f"FAILED to start: {exc}")

    # -- the refresh loop -----------------------------------------------------------------------
    def drain(self) -> int:
        """Move everything the backend queued into the state; returns how many items."""
        n = 0
        now = self.now()
        inbox = self.backend.inbox
        while not inbox.empty() and n < 2000:
            kind, data = inbox.get_nowait()
            n += 1
            if kind == "ipc1":
                self.state.on_ipc1_status(data, now)
            elif kind == "truth":
                self.state.on_truth(data, now)
            elif kind == "ipc2":
                self.state.on_ipc2_status(data, now)
            elif kind == "event":
                self.state.on_event(data)
            elif kind == "world":
                self.state.on_world(data)
            elif kind == "alive":
                name, up = data
                self.state.on_alive(name, up)
        return n

    def tick(self) -> None:
        changed = self.drain() > 0
        self._poll_processes()
        if self._startup and self.state.ipc1.data is not None:
            for request in self._startup:
                self._send_startup(request)
            self._startup.clear()
        now = self.now()
        self._ticks += 1
        if changed or now - self._last_full_s >= 1.0:  # at least 1 Hz: staleness must show
            self._last_full_s = now
            self._pending = True
            for panel in self._panels:
                panel.dirty = True
        if self._pending and self._ticks % PANEL_TICKS == 0:
            # On the panels' ticks, so that one compositor pass (~10-20 ms of CPU) paints both:
            # a map on ticks of its own doubled the passes a second on a mission.
            self._map.redraw()  # only the rows that changed
            self._pending = False
        for panel in self._panels:
            if panel.dirty and self._ticks % panel.every == 0:
                panel.dirty = False
                panel.refresh_content()

    def refresh_panels(self) -> None:
        for panel in self._panels:
            panel.refresh_content()
        self._map.redraw()

    def _poll_processes(self) -> None:
        """The launcher's view of each child plus the liveliness the bridge saw: whether this
        instance came up, and a line in the log when it exits (failed while starting, or down)."""
        if self.supervisor is None:
            return
        procs = self.supervisor.poll()
        now = self.now()
        for name, info in procs.items():
            was = self.state.processes.get(name)
            same = was is not None and (was.pid, was.restarts) == (info.pid, info.restarts)
            if was is not None and same:
                info.came_up, info.up_after_s = was.came_up, was.up_after_s
            info.alive = self.state.alive.get(name, False)
            if info.running and info.alive and not info.came_up:
                info.came_up = True
                if info.started_s is not None:
                    info.up_after_s = max(0.0, now - info.started_s)
            if not info.running and (was is None or was.running or not same):
                _, detail = host_state(info, info.alive, now)
                what = "DOWN" if info.came_up else "FAILED while starting"
                self.state.log(f"{name} {what} ({detail})")
            self.state.processes[name] = info
        dead = {n for n, p in procs.items() if not p.running}
        new_dead = dead - self._shown_dead
        self._shown_dead = dead
        if new_dead and not isinstance(self.screen, ProcessScreen):
            self.action_processes(sorted(new_dead)[0])

    # -- requests (worker threads) --------------------------------------------------------------
    def send(
        self,
        request: dict[str, Any],
        on_ok: Callable[[dict[str, Any]], None] | None = None,
        quiet: bool = False,
    ) -> None:
        """Send an IPC-1 command off the UI thread; the reply (or its refusal) is shown."""

        def work() -> None:
            reply = self.backend.command(request)
            self.call_from_thread(self._on_reply, request, reply, on_ok, quiet)

        self.run_worker(work, thread=True, group="commands")

    def _on_reply(
        self,
        request: dict[str, Any],
        reply: dict[str, Any],
        on_ok: Callable[[dict[str, Any]], None] | None,
        quiet: bool,
    ) -> None:
        name = str(request.get("cmd", "?"))
        if reply.get("ok") and quiet and on_ok is None:
            return  # nothing to show (a held jog key's 10 replies a second): no repaint
        if reply.get("ok"):
            if not quiet:
                self.state.last_reply = f"{name}: ok"
            if on_ok is not None:
                on_ok(reply)
        else:
            reason = str(reply.get("reason", "no reason given"))
            self.state.last_reply = f"refused {name}: {reason}"
            self.state.log(f"refused {name}: {reason}")
        self.refresh_panels()

    def _in_worker(
        self,
        fn: Callable[[], dict[str, Any]],
        what: str,
        after: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        def work() -> None:
            reply = fn()
            self.call_from_thread(self._on_other_reply, what, reply, after)

        self.run_worker(work, thread=True, group="requests")

    def _on_other_reply(
        self, what: str, reply: dict[str, Any], after: Callable[[dict[str, Any]], None] | None
    ) -> None:
        if reply.get("ok"):
            self.state.last_reply = f"{what}: ok"
            self.state.log(f"{what}: ok")
            if after is not None:
                after(reply)
        else:
            self.state.last_reply = f"refused {what}: {reply.get('reason', '')}"
            self.state.log(self.state.last_reply)
        self.refresh_panels()

    def _send_startup(self, request: dict[str, Any]) -> None:
        if request.get("cmd") == "record" and request.get("action") == "start":
            path = str(request.get("path", ""))

            def started(_r: dict[str, Any]) -> None:
                self.state.recording = path
                self.state.log(f"recording to {path}")

            self.send(request, on_ok=started)
        else:
            self.send(request)

    # -- actions --------------------------------------------------------------------------------
    def action_jog(self, direction: str) -> None:
        now = self.now()
        last_dir, last_t = self._last_jog
        if direction == last_dir and now - last_t < JOG_RESEND_S:
            return
        self._last_jog = (direction, now)
        self.send({"cmd": "jog", "dir": direction}, quiet=True)

    def action_stop(self) -> None:
        self._last_jog = ("", -math.inf)
        self.send({"cmd": "stop"})

    def action_speed(self, sign: int) -> None:
        v = round(self.state.jog_speed_m_s + sign * JOG_SPEED_STEP_M_S, 3)
        v = min(self.robot.limits.max_speed_m_s, max(JOG_SPEED_STEP_M_S, v))

        def ok(_reply: dict[str, Any]) -> None:
            self.state.jog_speed_m_s = v

        self.send({"cmd": "speed", "v": v}, on_ok=ok)

    def action_teach(self) -> None:
        def ok(reply: dict[str, Any]) -> None:
            p = reply.get("point") or {}
            try:
                tp = TeachPoint(float(p["x"]), float(p["y"]), float(p["heading"]))
            except (KeyError, TypeError, ValueError):
                return
            self.state.teach_points.append(tp)
            self.state.log(
                f"teach point {len(self.state.teach_points)}: ({tp.x_m:+.3f}, {tp.y_m:+.3f}) m"
            )

        self.send({"cmd": "teach", "action": "point"}, on_ok=ok)

    def action_mission(self) -> None:
        files = task_files(self.task_folders)
        self.push_screen(TaskPicker(files, Path.cwd()), self._start_mission)

    def _start_mission(self, path: Path | None) -> None:
        if path is None:
            return
        self.state.mission_file = str(path)
        self.state.plan_path = []

        def ok(_reply: dict[str, Any]) -> None:
            self.state.log(f"mission started: {path.name}")
            self.run_worker(lambda: self._preview(path), thread=True, group="preview")

        self.send({"cmd": "start", "file": str(path)}, on_ok=ok)

    def _preview(self, path: Path) -> None:
        """The planned path of a started mission, from the odometer pose (drawn in yellow)."""
        try:
            path_xy = plan_path_of(path, self.robot, self.state.odo_pose())
        except Exception as exc:  # a preview that cannot be drawn is not an error of the run
            self.call_from_thread(self.state.log, f"no plan preview: {exc}")
            return

        def store() -> None:
            self.state.plan_path = path_xy

        self.call_from_thread(store)

    def action_pause(self) -> None:
        mode = self.state.report.mode if self.state.report else None
        self.send({"cmd": "resume" if mode == "paused" else "pause"})

    def action_estop(self) -> None:
        self.send({"cmd": "estop"})

    def action_reset(self) -> None:
        self.send({"cmd": "reset"})

    def action_set_pose(self) -> None:
        def chosen(choice: PoseChoice | None) -> None:
            if choice is None:
                return

            def ok(_reply: dict[str, Any]) -> None:
                self.state.clear_trails()

            self.send(
                {"cmd": "pose", "x": choice.x_m, "y": choice.y_m, "heading": choice.heading_rad},
                on_ok=ok,
            )

        self.push_screen(PoseScreen(), chosen)

    def action_faults(self) -> None:
        def chosen(choice: FaultChoice | None) -> None:
            if choice is None:
                return
            self._faults = (choice.up, choice.down)
            label = f"link faults up '{choice.up or 'none'}' down '{choice.down or 'none'}'"
            self._in_worker(lambda: self.backend.set_faults(choice.up, choice.down), label)

        self.push_screen(FaultScreen(*self._faults), chosen)

    def action_obstacle(self) -> None:
        if self.state.obstacle_id:
            ident = self.state.obstacle_id

            def removed(_r: dict[str, Any]) -> None:
                self.state.obstacle_id = ""
                self.backend_fetch_world()

            self._in_worker(
                lambda: self.backend.edit_world({"op": "remove", "id": ident}),
                "obstacle removed",
                removed,
            )
            return
        pose = self.state.true_pose() or self.state.odo_pose()
        if pose is None:
            self.state.last_reply = "refused obstacle: no robot pose yet"
            return
        x, y, h = pose
        truth = self.state.truth.data or {}
        vx, vy = truth.get("vx"), truth.get("vy")
        if (
            isinstance(vx, (int, float))
            and isinstance(vy, (int, float))
            and math.hypot(vx, vy) > 0.05
        ):
            h = math.atan2(vy, vx)  # moving: in the way of the motion, not of the heading
        edit = {
            "op": "add",
            "id": OBSTACLE_ID,
            "shape": "box",
            "center_m": [x + OBSTACLE_AHEAD_M * math.cos(h), y + OBSTACLE_AHEAD_M * math.sin(h)],
            "size_m": list(OBSTACLE_SIZE_M),
            "angle_deg": math.degrees(h),
        }

        def added(_r: dict[str, Any]) -> None:
            self.state.obstacle_id = OBSTACLE_ID
            self.backend_fetch_world()

        self._in_worker(lambda: self.backend.edit_world(edit), "obstacle added", added)

    def backend_fetch_world(self) -> None:
        self.run_worker(self.backend.fetch_world, thread=True, group="world")

    def action_record(self) -> None:
        if self.state.recording:

            def stopped(_r: dict[str, Any]) -> None:
                self.state.log(f"recording stopped: {self.state.recording}")
                self.state.recording = ""

            self.send({"cmd": "record", "action": "stop"}, on_ok=stopped)
            return
        path = self.record_dir / time.strftime("recording-%Y%m%d-%H%M%S.mcap")

        def started(_r: dict[str, Any]) -> None:
            self.state.recording = str(path)
            self.state.log(f"recording to {path}")

        self.send({"cmd": "record", "action": "start", "path": str(path.resolve())}, on_ok=started)

    def action_zoom(self, factor: float) -> None:
        self._map.zoom(factor)

    def action_follow(self) -> None:
        m = self._map
        m.follow = not m.follow
        m.redraw()

    def action_processes(self, focus_name: str = "") -> None:
        if self.supervisor is None:
            self.state.last_reply = "no processes: this console was opened with `omnilab tui`"
            return

        def chosen(name: str | None) -> None:
            if name is None or self.supervisor is None:
                return
            sup = self.supervisor
            self.state.log(f"restarting {name}")

            def work() -> dict[str, Any]:
                try:
                    sup.restart(name)
                except Exception as exc:
                    return {"ok": False, "reason": str(exc)}
                return {"ok": True}

            self._in_worker(work, f"restart {name}")

        self.push_screen(ProcessScreen(dict(self.state.processes), focus_name), chosen)

    def action_save_svg(self) -> None:
        """An SVG of the screen in the run folder (the working folder for `omnilab tui`)."""
        name = time.strftime("console-%Y%m%d-%H%M%S.svg")
        try:
            path = self.save_screenshot(name, str(self.record_dir))
        except OSError as exc:
            self.state.last_reply = f"refused screenshot: {exc}"
            return
        self.state.last_reply = f"screenshot: {path}"
        self.state.log(f"screenshot saved: {path}")
        self.refresh_panels()

    def action_help(self) -> None:
        self.push_screen(HelpScreen())

    def action_quit_all(self) -> None:
        self.exit(0)


def plan_path_of(
    path: Path, robot: Robot, start: tuple[float, float, float] | None, every: int = 5
) -> list[tuple[float, float]]:
    """The planned path of a task file from `start`, one point every `every` 10 ms periods."""
    from missions import load_mission
    from missions.preview import preview
    from omnilab.geometry import Pose2D

    mission = load_mission(path, robot)
    pose = None if start is None else Pose2D(*start)
    result = preview(mission, robot, pose)
    out: list[tuple[float, float]] = []
    for plan in result.plans:
        for k in range(0, plan.n_periods + 1, every):
            p = plan.pose_at(k)
            out.append((p.x_m, p.y_m))
        end = plan.pose_at(plan.n_periods)
        out.append((end.x_m, end.y_m))
    return out
