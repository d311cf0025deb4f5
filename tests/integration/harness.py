"""The platform as real processes on free loopback ports, seen from a console session.

Shared by the integration scenarios (through the `stack` fixture in conftest.py) and by the older
process tests in tests/ (`listening`, `Truth`). Every wait is a poll with a deadline; every
assertion message carries the processes' log tails, so a failure on a loaded CI machine says what
each process was doing.

Time bases: IPC-1's event times `t` and this process's `time.monotonic()` are the same
CLOCK_MONOTONIC (one machine), so "within 0.5 s of X" is measured by subtracting them directly.
World time (`sim/truth` `t`, `drive/state` `t`) is the plant's own clock; it is compared only
with itself.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from link.bus import BusError, DriveState, Truth, decode_drive_state, decode_truth
from link.client import Ipc1Client, sonar_fresh
from link.faults import parse_link_faults
from link.keys import Keys
from link.session import open_session
from link.zenoh_wire import put_faults, query_stats
from omnilab.robot import Robot, load_robot
from omnilab_app.launcher import Child, ProcessGroup, wait_for

ROLES = ("sim", "ipc2", "ipc1")


def listening(endpoint: str) -> bool:
    """Whether a process listens on `tcp/HOST:PORT` yet."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((host, int(port))) == 0


class TruthLog:
    """Every `sim/truth` sample with its local arrival time (monotonic), and the latest one."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.latest: Truth | None = None
        self.samples: list[tuple[float, Truth]] = []
        self._lock = threading.Lock()

        def on_truth(sample: zenoh.Sample) -> None:
            try:
                truth = decode_truth(sample.payload.to_bytes())
            except BusError:
                return
            with self._lock:
                self.latest = truth
                self.samples.append((time.monotonic(), truth))

        self.sub = session.declare_subscriber(keys.sim_truth, on_truth)

    @property
    def now(self) -> Truth:
        """The latest sample; fails clearly if none has arrived yet."""
        latest = self.latest
        assert latest is not None, "no sim/truth received yet"
        return latest

    def since(self, mono_s: float) -> list[tuple[float, Truth]]:
        with self._lock:
            return [(m, t) for m, t in self.samples if m >= mono_s]

    def speed_m_s(self) -> float:
        t = self.latest
        return math.inf if t is None else math.hypot(t.vx, t.vy)

    def close(self) -> None:
        self.sub.undeclare()


class DriveLog:
    """Every `drive/state` (world -> IPC-1) with its local arrival time, for watchdog checks."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.states: list[tuple[float, DriveState]] = []
        self._lock = threading.Lock()

        def on_state(sample: zenoh.Sample) -> None:
            try:
                state = decode_drive_state(sample.payload.to_bytes())
            except BusError:
                return
            with self._lock:
                self.states.append((time.monotonic(), state))

        self.sub = session.declare_subscriber(keys.drive_state, on_state)

    def snapshot(self) -> list[tuple[float, DriveState]]:
        with self._lock:
            return list(self.states)

    def close(self) -> None:
        self.sub.undeclare()


class Stack:
    """World, IPC-2 and IPC-1 started by `up()`, plus a console session with a client on IPC-1."""

    def __init__(self, group: ProcessGroup, net_overrides: Sequence[str], tmp_path: Path) -> None:
        self.group = group
        self.net_overrides = list(net_overrides)
        self.tmp_path = tmp_path
        self.overrides: list[str] = list(net_overrides)
        self.robot: Robot = load_robot(None, self.overrides)
        self.keys = Keys.of(self.robot.network)
        self.world_path: Path | None = None
        self.session: zenoh.Session | None = None
        self._client: Ipc1Client | None = None
        self._truth: TruthLog | None = None
        self.drive: DriveLog | None = None
        self.events: list[dict[str, Any]] = []
        self.reports: list[tuple[float, dict[str, Any]]] = []  # (arrival, ipc1/status report)
        self._events_lock = threading.Lock()
        self._subs: list[Any] = []

    # -- processes ------------------------------------------------------------------------------
    @property
    def sets(self) -> list[str]:
        return [a for o in self.overrides for a in ("--set", o)]

    def start(self, role: str) -> Child:
        """Start one of sim / ipc2 / ipc1 (again, after a kill) with this stack's settings."""
        if role in self.group.children and not self.group.children[role].alive():
            self.group.stop(role)  # reap it and close its log before the new one starts
        args = [role, *self.sets]
        if role == "sim" and self.world_path is not None:
            args += ["--world", str(self.world_path)]
        if role == "ipc2":
            args += ["--world-timeout", "30"]
        return self.group.start_omnilab(role, args)

    def child(self, role: str) -> Child:
        return self.group.children[role]

    def logs(self) -> str:
        return "".join(
            f"\n--- {name} (alive={c.alive()}):\n{c.tail(25)}"
            for name, c in self.group.children.items()
        )

    def up(
        self,
        *,
        world: str | None = None,
        sets: Sequence[str] = (),
        roles: Sequence[str] = ROLES,
        timeout_s: float = 40.0,
        drive_log: bool = False,
    ) -> Stack:
        """Start the processes, open the console, and wait until IPC-1 runs on the world's
        drive states (and, with IPC-2, the line is up with fresh sonar in the sensor base)."""
        # The drive log listens to drive/state on Zenoh: that needs the Zenoh drive bus.
        extra = ["network.drive_bus=zenoh"] if drive_log else []
        self.overrides = [*self.net_overrides, *extra, *sets]
        self.robot = load_robot(None, self.overrides)
        if world is not None:
            self.world_path = self.tmp_path / "world.toml"
            self.world_path.write_text(world)
        for role in roles:
            self.start(role)
        endpoints = {
            "sim": self.robot.network.world,
            "ipc1": self.robot.network.ipc1,
            "ipc2": self.robot.network.ipc2,
        }
        self.require(
            lambda: all(listening(endpoints[r]) for r in roles), timeout_s, "processes listening"
        )
        # The console only connects (it listens nowhere): opened once the peers listen.
        self.session = open_session(self.robot.network, "console")
        self._truth = TruthLog(self.session, self.keys)
        if drive_log:
            self.drive = DriveLog(self.session, self.keys)
        if "ipc1" in roles:
            self._client = Ipc1Client(self.session, self.keys, on_event=self._on_event)
            self._subs.append(
                self.session.declare_subscriber(self.keys.ipc1_status, self._on_report)
            )
            self.require(
                lambda: self.status().get("executive", {}).get("drive_states", 0) > 0,
                timeout_s,
                "IPC-1 reporting on the world's drive states",
            )
        self.require(lambda: self.truth.latest is not None, timeout_s, "sim/truth")
        if "ipc2" in roles and "ipc1" in roles:
            self.require(self.sonar_fresh, timeout_s, "the line up and fresh sonar on IPC-1")
        return self

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for thing in (self._client, self._truth, self.drive):
            if thing is not None:
                thing.close()
        if self.session is not None:
            self.session.close()
            self.session = None

    # -- views ----------------------------------------------------------------------------------
    @property
    def client(self) -> Ipc1Client:
        assert self._client is not None, "IPC-1 was not started"
        return self._client

    @property
    def truth(self) -> TruthLog:
        assert self._truth is not None, "up() first"
        return self._truth

    def status(self) -> dict[str, Any]:
        return self.client.status() or {}

    def sonar_fresh(self) -> bool:
        return sonar_fresh(self.status())

    def _on_report(self, sample: zenoh.Sample) -> None:
        try:
            report = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._events_lock:
            self.reports.append((time.monotonic(), report))

    def reports_since(self, mono_s: float) -> list[tuple[float, dict[str, Any]]]:
        with self._events_lock:
            return [(m, r) for m, r in self.reports if m >= mono_s]

    def link_stats(self, role: str) -> dict[str, Any]:
        """`link/stats/<role>` of one host, queried now (empty if it does not answer)."""
        assert self.session is not None
        return dict(query_stats(self.session, self.keys, timeout_s=2.0).get(role, {}))

    def faults(self, profile: str) -> None:
        """Apply a fault profile to both hosts (what `omnilab fault PROFILE` does)."""
        assert self.session is not None
        put_faults(self.session, self.keys, parse_link_faults(profile, source="test"))

    def _on_event(self, event: dict[str, Any]) -> None:
        with self._events_lock:
            self.events.append(event)

    def find(self, name: str, *, after_t: float = -math.inf, **match: Any) -> dict[str, Any] | None:
        """The first event NAME (IPC-1 time >= after_t) whose fields equal `match`, or None."""
        with self._events_lock:
            events = list(self.events)
        for e in events:
            if (
                e.get("event") == name
                and e.get("t", 0.0) >= after_t
                and all(e.get(k) == v for k, v in match.items())
            ):
                return e
        return None

    def wait_event(
        self, name: str, timeout_s: float, *, after_t: float = -math.inf, **match: Any
    ) -> dict[str, Any]:
        self.require(
            lambda: self.find(name, after_t=after_t, **match) is not None,
            timeout_s,
            f"event {name} {match or ''}",
        )
        found = self.find(name, after_t=after_t, **match)
        assert found is not None
        return found

    def wait_pause(self, cause: str, timeout_s: float, *, after_t: float) -> dict[str, Any]:
        """The mission paused for `cause`: a `pause` with it, or (a drive hold of a loaded
        machine paused it first) a `pause_cause` that changed the pause to it."""

        def found() -> dict[str, Any] | None:
            return self.find("pause", after_t=after_t, cause=cause) or self.find(
                "pause_cause", after_t=after_t, cause=cause
            )

        self.require(lambda: found() is not None, timeout_s, f"a pause for {cause!r}")
        event = found()
        assert event is not None
        return event

    def require(self, predicate: Callable[[], object], timeout_s: float, what: str) -> None:
        """Poll until true; on timeout fail naming `what`, with the last report and the logs."""
        if wait_for(predicate, timeout_s):
            return
        report = self._client.status() if self._client is not None else None
        brief = {k: (report or {}).get(k) for k in ("mode", "mode_reason", "mission", "link")}
        with self._events_lock:
            names = [e.get("event") for e in self.events[-30:]]
        raise AssertionError(
            f"not within {timeout_s:g} s: {what}\nreport: {json.dumps(brief, default=str)}\n"
            f"events: {names}{self.logs()}"
        )

    # -- actions --------------------------------------------------------------------------------
    def edit(self, request: dict[str, Any]) -> dict[str, Any]:
        """One `sim/edit` request; the world's reply (asserted ok)."""
        assert self.session is not None
        replies = list(self.session.get(self.keys.sim_edit, payload=json.dumps(request), timeout=3))
        assert replies and replies[0].ok is not None, f"no reply to {request}{self.logs()}"
        reply: dict[str, Any] = json.loads(replies[0].ok.payload.to_bytes())
        assert reply.get("ok"), reply
        return reply

    def run_mission(self, text: str, timeout_s: float) -> dict[str, Any]:
        """Start a mission from text and wait for mission_done; the done event."""
        t0 = time.monotonic()
        reply = self.client.start_text(text)
        assert reply["ok"], reply
        return self.wait_event("mission_done", timeout_s, after_t=t0)

    def settle(self, timeout_s: float = 5.0) -> Truth:
        """Wait for the robot to be at rest by ground truth; the truth then."""
        self.require(lambda: self.truth.speed_m_s() < 0.005, timeout_s, "robot at rest")
        latest = self.truth.latest
        assert latest is not None
        return latest


def box_clearance_m(
    x_m: float, y_m: float, radius_m: float, center: Sequence[float], size: Sequence[float]
) -> float:
    """Gap between a round chassis and an axis-aligned box (negative: overlapping)."""
    dx = max(abs(x_m - center[0]) - size[0] / 2, 0.0)
    dy = max(abs(y_m - center[1]) - size[1] / 2, 0.0)
    return math.hypot(dx, dy) - radius_m


def angle_diff_rad(a: float, b: float) -> float:
    """a - b wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a - b), math.cos(a - b))
