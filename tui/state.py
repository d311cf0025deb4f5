"""What the console displays, as one plain object updated from the dicts that arrive on the buses.

Pure: no Textual, no Zenoh. The bridge hands each payload (already JSON-decoded) to one `on_*`
method with the receive time; widgets only read. Every stream keeps the time it last arrived so a
missing or late stream shows "no data since ..." instead of stale numbers passing for live ones.
Times are the console's monotonic clock [s] (`now_s` is passed in, so tests fix it).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from link.report import Ipc1Report, ReportError

STALE_AFTER_S = 1.0  # a 200 ms report missing for 5 periods is "no data"
TRAIL_POINTS = 2000  # travelled path kept per source
TRAIL_MIN_STEP_M = 0.01  # a new trail point only after moving this far
EVENT_LINES = 200


@dataclass
class Stream:
    """The last payload of one bus stream and when it came (monotonic [s]; None: never)."""

    data: dict[str, Any] | None = None
    rx_s: float | None = None
    wall_s: float | None = None  # wall-clock time of arrival, for "no data since HH:MM:SS"
    count: int = 0

    def update(self, data: dict[str, Any], now_s: float) -> None:
        self.data = data
        self.rx_s = now_s
        self.wall_s = time.time()
        self.count += 1

    def age_s(self, now_s: float) -> float:
        return math.inf if self.rx_s is None else now_s - self.rx_s

    def fresh(self, now_s: float, stale_after_s: float = STALE_AFTER_S) -> bool:
        return self.age_s(now_s) <= stale_after_s

    def since_text(self) -> str:
        """'no data yet' or 'no data since 12:03:04' for a stale stream."""
        if self.wall_s is None:
            return "no data yet"
        return "no data since " + time.strftime("%H:%M:%S", time.localtime(self.wall_s))


@dataclass
class ProcessInfo:
    """A child process of `omnilab up` as the console shows it."""

    name: str
    running: bool = False  # the OS process exists
    alive: bool = False  # its liveliness token is seen on Zenoh
    exit_code: int | None = None
    log_tail: str = ""
    log_path: str = ""
    restarts: int = 0
    pid: int = 0
    started_s: float | None = None  # monotonic [s] when this instance was started
    timeout_s: float | None = None  # `omnilab up --timeout`: how long coming up may take
    came_up: bool = False  # this instance's liveliness was seen while it ran
    up_after_s: float | None = None  # [s] from its start to its liveliness first seen

    def last_line(self) -> str:
        """The last non-empty line of the log tail (a traceback's is the exception)."""
        for line in reversed(self.log_tail.splitlines()):
            if line.strip():
                return line.strip()
        return ""


HOST_NAMES = ("world", "ipc2", "ipc1")  # the order `omnilab up` starts them in


def host_state(
    proc: ProcessInfo | None, alive: bool | None, now_s: float, supervised: bool = False
) -> tuple[str, str]:
    """One host's state and what to say about it, from the launcher's view of the process (None
    under `omnilab tui`, or under `omnilab up` (`supervised`) before it is launched) and its
    liveliness token (None: never seen).

    States: 'up'; 'starting' (running, token not seen yet, within the timeout); 'late' (the
    same past the timeout); 'lost' (came up, token gone while the process runs: hung, or its
    network); 'failed' (exited before it ever came up); 'down' (exited after it came up);
    'not seen' and 'lost' also for `omnilab tui`, which knows only the tokens.
    """
    if proc is None and supervised:
        return ("up", "liveliness token seen") if alive else ("starting", "being launched")
    if proc is None:
        if alive:
            return "up", "liveliness token seen"
        return ("not seen", "no liveliness token yet") if alive is None else ("lost", "token gone")
    elapsed = None if proc.started_s is None else max(0.0, now_s - proc.started_s)
    if not proc.running:
        after = "" if elapsed is None or proc.came_up else f" after {elapsed:.0f} s"
        detail = f"exit code {proc.exit_code}{after}"
        if proc.last_line():
            detail += f": {proc.last_line()}"
        return ("down" if proc.came_up else "failed"), detail
    if alive:
        came = "" if proc.up_after_s is None else f", seen up {proc.up_after_s:.1f} s after start"
        return "up", f"pid {proc.pid}{came}"
    if proc.came_up:
        return "lost", f"pid {proc.pid} runs, its liveliness token is gone"
    waited = "" if elapsed is None else f"{elapsed:.0f} s"
    if proc.timeout_s is not None and elapsed is not None and elapsed > proc.timeout_s:
        return "late", f"{waited}, over the {proc.timeout_s:g} s timeout (see its log: U)"
    return "starting", waited


@dataclass
class TeachPoint:
    x_m: float
    y_m: float
    heading_rad: float


@dataclass
class ConsoleState:
    """Everything on screen. Updated only on the UI thread (the bridge queues payloads)."""

    ipc1: Stream = field(default_factory=Stream)  # when IPC-1's reports came (their JSON)
    report: Ipc1Report | None = None  # IPC-1's last report, typed: what the panels read
    bad_reports: int = 0  # reports dropped because a key held the wrong type
    truth: Stream = field(default_factory=Stream)
    ipc2: Stream = field(default_factory=Stream)
    world: dict[str, Any] | None = None
    alive: dict[str, bool] = field(default_factory=dict)  # liveliness tokens seen
    processes: dict[str, ProcessInfo] = field(default_factory=dict)  # empty for `omnilab tui`
    events: deque[str] = field(default_factory=lambda: deque(maxlen=EVENT_LINES))
    odo_trail: deque[tuple[float, float]] = field(
        default_factory=lambda: deque(maxlen=TRAIL_POINTS)
    )
    truth_trail: deque[tuple[float, float]] = field(
        default_factory=lambda: deque(maxlen=TRAIL_POINTS)
    )
    plan_path: list[tuple[float, float]] = field(default_factory=list)
    teach_points: list[TeachPoint] = field(default_factory=list)
    jog_speed_m_s: float = 0.2  # what the console asks for; IPC-1's report has the applied one
    last_reply: str = ""  # the last command's outcome, e.g. "refused: estop latched"
    mission_file: str = ""
    recording: str = ""  # path of the recording the console started, "" when none
    obstacle_id: str = ""  # the obstacle G placed, "" when none
    wall_clock: Callable[[], float] = field(default=time.time, repr=False)  # event-log stamps
    supervised: bool = False  # under `omnilab up`: its children are being (or were) launched

    # -- updates from the buses -----------------------------------------------------------------
    def on_ipc1_status(self, data: dict[str, Any], now_s: float) -> None:
        """An `ipc1/status` payload; one that does not read is counted and dropped (the first
        is logged with the key that was wrong)."""
        try:
            report = Ipc1Report.from_dict(data)
        except ReportError as exc:
            self.bad_reports += 1
            if self.bad_reports == 1:
                self.log(f"IPC-1 report dropped: {exc}")
            return
        self.on_ipc1_report(report, now_s, data)

    def on_ipc1_report(
        self, report: Ipc1Report, now_s: float, data: dict[str, Any] | None = None
    ) -> None:
        self.report = report
        self.ipc1.update(report.to_dict() if data is None else data, now_s)
        pose = report.pose
        if _num(pose.x) and _num(pose.y):
            _append_trail(self.odo_trail, (pose.x, pose.y))

    def on_truth(self, data: dict[str, Any], now_s: float) -> None:
        self.truth.update(data, now_s)
        xy = _xy(data)
        if xy is not None:
            _append_trail(self.truth_trail, xy)

    def on_ipc2_status(self, data: dict[str, Any], now_s: float) -> None:
        self.ipc2.update(data, now_s)

    def on_world(self, data: dict[str, Any]) -> None:
        self.world = data

    def on_alive(self, process: str, up: bool) -> None:
        was = self.alive.get(process)
        self.alive[process] = up
        if was is not None and was != up:
            self.log(f"{process} {'is back' if up else 'LOST (liveliness token gone)'}")
        if process in self.processes:
            self.processes[process].alive = up

    def on_event(self, data: dict[str, Any]) -> None:
        """An `ipc1/events` payload: one line in the log, e.g. 'estop: wheel 2 overcurrent';
        after an e-stop, where to find how the robot got there."""
        self.log(format_event(data))
        if data.get("event") == "estop":
            self.log("  the servo's last 2 s before it: omnilab blackbox -o DIR")

    def log(self, text: str, wall_s: float | None = None) -> None:
        stamp = time.strftime(
            "%H:%M:%S", time.localtime(self.wall_clock() if wall_s is None else wall_s)
        )
        self.events.append(f"{stamp} {text}")

    def clear_trails(self) -> None:
        self.odo_trail.clear()
        self.truth_trail.clear()

    # -- derived values -------------------------------------------------------------------------
    def odo_pose(self) -> tuple[float, float, float] | None:
        if self.report is None:
            return None
        p = self.report.pose
        return (p.x, p.y, p.heading) if _num(p.x) and _num(p.y) and _num(p.heading) else None

    def fresh_report(self, now_s: float) -> Ipc1Report | None:
        """IPC-1's last report if it is recent, else None (the panels then say "no data")."""
        return self.report if self.ipc1.fresh(now_s) else None

    def true_pose(self) -> tuple[float, float, float] | None:
        return _pose(self.truth.data)

    def pose_error(self) -> tuple[float, float, float] | None:
        """(dx [m], dy [m], dheading [rad] wrapped to (-pi, pi]) odometer minus truth."""
        odo, tru = self.odo_pose(), self.true_pose()
        if odo is None or tru is None:
            return None
        dh = math.remainder(odo[2] - tru[2], math.tau)
        return odo[0] - tru[0], odo[1] - tru[1], dh

    def mode_text(self, now_s: float) -> str:
        """'jog', 'paused (obstacle ahead)', 'ESTOP (operator)', or 'no data since ...'."""
        report = self.fresh_report(now_s)
        if report is None:
            return "IPC-1 " + self.ipc1.since_text()
        mode, reason = report.mode, report.mode_reason
        if mode == "estop":
            mode = "E-STOP"
        if "/" in reason:  # a mission's file: its name is enough here
            reason = reason.rsplit("/", 1)[-1]
        if len(reason) > 40:
            reason = reason[:39] + "…"
        return f"{mode} ({reason})" if reason else mode


def _xy(obj: object) -> tuple[float, float] | None:
    if not isinstance(obj, dict):
        return None
    x, y = obj.get("x"), obj.get("y")
    if _num(x) and _num(y):
        return float(x), float(y)  # type: ignore[arg-type]
    return None


def _pose(obj: object) -> tuple[float, float, float] | None:
    xy = _xy(obj)
    if xy is None or not isinstance(obj, dict) or not _num(obj.get("heading")):
        return None
    return xy[0], xy[1], float(obj["heading"])


def _num(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _append_trail(trail: deque[tuple[float, float]], xy: tuple[float, float]) -> None:
    if not trail or math.dist(trail[-1], xy) >= TRAIL_MIN_STEP_M:
        trail.append(xy)


def format_event(data: dict[str, Any]) -> str:
    """An IPC-1 event as one readable line: its name, then the fields that say why."""
    name = str(data.get("event", data.get("type", "event")))
    parts = []
    for key in ("message", "reason", "wheel", "cause", "task", "label"):
        v = data.get(key)
        if v not in (None, ""):
            parts.append(str(v) if key == "message" else f"{key} {v}")
    return name + (": " + ", ".join(parts) if parts else "")


def fmt_num(v: object, fmt: str = "{:+.3f}", missing: str = "-") -> str:
    """A number for a table cell; '-' for None, non-numbers, NaN."""
    if not _num(v):
        return missing
    return fmt.format(v)
