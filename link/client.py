"""`Ipc1Client`: the `ipc1/cmd` command set as Python methods, for the console and scripts.

    with open_session(robot.network, "console") as session:
        ipc1 = Ipc1Client(session, Keys.of(robot.network))
        ipc1.speed(0.3)
        ipc1.jog("forward")        # repeat within limits.jog_deadman_s to keep moving
        ipc1.start_text("line by 1 0")
        print(ipc1.status()["pose"])

Every method returns IPC-1's reply, ``{"ok": True, ...}`` or ``{"ok": False, "reason": ...}``;
no reply in time is a refusal too (the reason says so), so a script never hangs or crashes on
a missing IPC-1. `status()` returns the latest report received on `ipc1/status` (asking with the
`status` command only until the first report has arrived).
"""

from __future__ import annotations

import contextlib
import json
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from link.commands import (
    AbortRequest,
    BlackboxRequest,
    EstopRequest,
    JogRequest,
    PauseRequest,
    PoseRequest,
    RecordRequest,
    Request,
    ResetRequest,
    ResumeRequest,
    SpeedRequest,
    StartRequest,
    StopRequest,
    TeachRequest,
    VelocityRequest,
)
from link.keys import Keys
from link.report import Ipc1Report, ReportError

DEFAULT_TIMEOUT_S = 5.0  # a command is applied at the next tick; the rest is a loaded machine


def sonar_fresh(report: Ipc1Report | dict[str, Any] | None, max_age_s: float = 0.5) -> bool:
    """Whether a report (typed, or its JSON) shows the serial line up and a recent reading from
    every sonar.

    The moment IPC-1 can see: scripts and tests wait for it before starting a mission, or the
    mission would begin with a "cannot see" pause.
    """
    if report is None:
        return False
    if not isinstance(report, Ipc1Report):
        try:
            report = Ipc1Report.from_dict(report)
        except ReportError:
            return False
    ages = [r.age_s for r in report.sonar]
    return report.link.up and bool(ages) and all(a is not None and a < max_age_s for a in ages)


class Ipc1Client:
    """Commands to IPC-1 and its latest report and events."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        on_event: Callable[[dict[str, Any]], None] | None = None,
    ):
        self.session = session
        self.keys = keys
        self.timeout_s = timeout_s
        self.on_event = on_event
        self._lock = threading.Lock()
        self._report: dict[str, Any] | None = None
        self.events: deque[dict[str, Any]] = deque(maxlen=1000)
        self.reports_received = 0
        self.bad_reports = 0  # reports `report()` could not read (a mistyped key)

        def on_status(sample: zenoh.Sample) -> None:
            try:
                report = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            with self._lock:
                self._report = report
                self.reports_received += 1

        def on_events(sample: zenoh.Sample) -> None:
            try:
                event = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            self.events.append(event)
            if self.on_event is not None:
                self.on_event(event)

        self._subs = [
            session.declare_subscriber(keys.ipc1_status, on_status),
            session.declare_subscriber(keys.ipc1_events, on_events),
        ]

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()

    # -- the one door -------------------------------------------------------------------------
    def command(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one command and wait for its reply (at most `timeout_s`)."""
        request = json.dumps({"cmd": cmd, **args})
        try:
            replies = self.session.get(self.keys.ipc1_cmd, payload=request, timeout=self.timeout_s)
            for reply in replies:
                if reply.ok is not None:
                    result: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
                    return result
                err = reply.err.payload.to_bytes().decode(errors="replace") if reply.err else ""
                return {"ok": False, "cmd": cmd, "reason": f"IPC-1 error: {err}"}
        except (zenoh.ZError, ValueError) as exc:
            return {"ok": False, "cmd": cmd, "reason": f"request failed: {exc}"}
        return {
            "ok": False,
            "cmd": cmd,
            "reason": f"no reply from IPC-1 within {self.timeout_s:g} s "
            f"(is `omnilab ipc1` running on robot '{self.keys.prefix}'?)",
        }

    def send(self, request: Request) -> dict[str, Any]:
        """Send one typed request (link/commands.py) and wait for its reply."""
        fields = request.to_dict()
        return self.command(fields.pop("cmd"), **fields)

    # -- one method per command ---------------------------------------------------------------
    def jog(self, direction: str) -> dict[str, Any]:
        """forward, back, left, right, forward_left, ..., ccw, cw, stop (repeat: deadman)."""
        return self.send(JogRequest(direction))

    def velocity(self, vx_m_s: float, vy_m_s: float, omega_rad_s: float) -> dict[str, Any]:
        """Jog at a body twist (repeat within limits.jog_deadman_s, or it ramps to rest)."""
        return self.send(VelocityRequest(vx_m_s, vy_m_s, omega_rad_s))

    def stop(self) -> dict[str, Any]:
        return self.send(StopRequest())

    def speed(self, v_m_s: float) -> dict[str, Any]:
        return self.send(SpeedRequest(v_m_s))

    def set_pose(self, x_m: float, y_m: float, heading_rad: float) -> dict[str, Any]:
        return self.send(PoseRequest(x_m, y_m, heading_rad))

    def teach_point(self) -> dict[str, Any]:
        return self.send(TeachRequest("point"))

    def teach_list(self) -> dict[str, Any]:
        return self.send(TeachRequest("list"))

    def teach_clear(self) -> dict[str, Any]:
        return self.send(TeachRequest("clear"))

    def teach_save(self, path: str) -> dict[str, Any]:
        return self.send(TeachRequest("save", path))

    def teach_load(self, path: str) -> dict[str, Any]:
        return self.send(TeachRequest("load", path))

    def start_file(self, path: str) -> dict[str, Any]:
        return self.send(StartRequest(file=path))

    def start_text(self, text: str) -> dict[str, Any]:
        return self.send(StartRequest(text=text))

    def pause(self) -> dict[str, Any]:
        return self.send(PauseRequest())

    def resume(self) -> dict[str, Any]:
        return self.send(ResumeRequest())

    def abort(self) -> dict[str, Any]:
        return self.send(AbortRequest())

    def estop(self) -> dict[str, Any]:
        return self.send(EstopRequest())

    def reset(self) -> dict[str, Any]:
        return self.send(ResetRequest())

    def record_start(self, path: str) -> dict[str, Any]:
        return self.send(RecordRequest("start", path))

    def record_stop(self) -> dict[str, Any]:
        return self.send(RecordRequest("stop"))

    def blackbox(self) -> dict[str, Any]:
        """The flight record of the last e-stop (`record`: header and columns), or a refusal."""
        return self.send(BlackboxRequest())

    def report(self) -> Ipc1Report | None:
        """The latest report as a typed record (None if IPC-1 has not answered at all, or if
        the report does not read: counted in `bad_reports`)."""
        data = self.status()
        if data is None:
            return None
        try:
            return Ipc1Report.from_dict(data)
        except ReportError:
            self.bad_reports += 1
            return None

    def status(self) -> dict[str, Any] | None:
        """The latest report's JSON (None if IPC-1 has not answered at all)."""
        with self._lock:
            report = self._report
        if report is not None:
            return report
        reply = self.command("status")
        status = reply.get("status") if reply.get("ok") else None
        return status if isinstance(status, dict) and status else None
