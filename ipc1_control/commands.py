"""The `ipc1/cmd` command set: validated requests, applied on the scheduler thread.

Two stages, so that nothing is ever half-applied and the 1 ms tick stays cheap: `parse_command`
(any thread) checks shape, types and ranges and parses task files; `apply_command` (the scheduler
thread) does the mode checks and the change, all or nothing, and never raises.
Requests, replies and the command table: docs/IPC1.md, "Commands".
"""

from __future__ import annotations

import contextlib
import json
import threading
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from ipc1_control.bases import Mode, SystemBase
from ipc1_control.flight import NO_FLIGHT, FlightRecord
from ipc1_control.jog import JogCommand, JogController, check_jog_speed
from link.commands import (
    JogRequest,
    PoseRequest,
    RecordRequest,
    RequestError,
    SpeedRequest,
    StartRequest,
    TeachRequest,
    request_from_dict,
)
from omnilab.errors import OmnilabError
from omnilab.geometry import Pose2D, Twist, wrap_angle
from omnilab.robot import Robot
from omnilab.runtime import EventFlag

if TYPE_CHECKING:
    from ipc1_control.mission import MissionRunner
    from missions.mission import Mission


class RecorderPort(Protocol):
    """The recorder as the `record` command uses it."""

    @property
    def active(self) -> bool: ...

    def start(self, path: str) -> None: ...

    def stop(self) -> None: ...


class CommandPorts(Protocol):
    """What operator commands act on (the executive's Controller is one): the system base, the
    jog, the mission runner, the teach points, the recorder, the last report, and the pose,
    e-stop and event sinks."""

    system: SystemBase
    jog: JogController
    mission: MissionRunner
    teach_points: list[Pose2D]
    last_report: dict[str, Any]
    last_flight: FlightRecord | None

    @property
    def recorder(self) -> RecorderPort | None: ...

    @property
    def moving(self) -> bool: ...

    def emit(self, event: str, t_s: float, **fields: Any) -> None: ...

    def set_pose(self, pose: Pose2D) -> None: ...

    def trigger_estop(
        self, t_s: float, message: str, *, wheel: str = "", reason: str = ""
    ) -> None: ...

    def reset(self, t_s: float) -> None: ...


MAX_POSE_M = 1e4  # a pose farther than this is a typo, not a room
MAX_TEXT_CHARS = 1_000_000


class CommandError(RequestError):
    """A request refused before anything was queued (its shape, types or ranges, or it cannot
    be applied now); `reason` is for the operator."""


@dataclass(frozen=True)
class Command:
    """A request whose shape, types and ranges are valid."""

    name: str
    args: Mapping[str, Any] = field(default_factory=dict)
    mission: Mission | None = None  # `start`: parsed already
    jog: JogCommand | None = None  # `jog`: the direction, parsed already


Reply = Callable[[dict[str, Any]], None]


class CommandQueue:
    """Validated commands from any thread (a Zenoh query's, a test's) to the executive's tick:
    each queued with its reply, applied in order by the commands task, answered exactly once."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # only guards the hand-over
        self._items: deque[tuple[Command, Reply]] = deque()
        self.flag = EventFlag()  # rung on submit: the scheduler's event flag once installed

    def __len__(self) -> int:
        return len(self._items)

    def submit(self, command: Command, reply: Reply) -> None:
        with self._lock:
            self._items.append((command, reply))
        self.flag.set()

    def drain(self, apply: Callable[[Command], dict[str, Any]]) -> None:
        """Apply every queued command in order (tick thread); a reply that raises (a querier
        gone) never stops the rest."""
        while True:
            with self._lock:
                if not self._items:
                    return
                command, reply = self._items.popleft()
            result = apply(command)
            with contextlib.suppress(Exception):
                reply(result)


def refusal(name: str, reason: str) -> dict[str, Any]:
    return {"ok": False, "cmd": name, "reason": reason}


def parse_command(request: bytes | str | Mapping[str, Any], robot: Robot) -> Command:
    """Validate one request (shape, types, ranges; parse a task file); raise CommandError."""
    if isinstance(request, (bytes, str)):
        try:
            obj = json.loads(request)
        except (ValueError, UnicodeDecodeError) as exc:
            raise CommandError(f"request is not JSON: {exc}") from None
        except RecursionError:  # e.g. b"[" * 10_000: nested deeper than the JSON parser goes
            raise CommandError("request is not JSON: nested too deeply") from None
    else:
        obj = request
    try:  # shape and types: the wire format's (link/commands.py)
        typed = request_from_dict(obj)
    except RequestError as exc:
        raise CommandError(exc.reason, exc.name) from None
    name, args = typed.cmd, typed.args()
    # ranges, the robot's limits and the task file: IPC-1's (the types are checked above)
    if isinstance(typed, JogRequest):
        try:
            direction = JogCommand.parse(typed.dir)
        except OmnilabError as exc:
            raise CommandError(f"'jog': {exc}", name) from None
        return Command(name, args, jog=direction)  # parsed once, here
    if isinstance(typed, SpeedRequest):
        try:
            check_jog_speed(robot.limits, typed.v)
        except OmnilabError as exc:
            raise CommandError(f"'speed': {exc}", name) from None
    elif isinstance(typed, PoseRequest):
        for key, value in (("x", typed.x), ("y", typed.y)):
            if abs(value) > MAX_POSE_M:
                raise CommandError(f"'pose': '{key}' beyond {MAX_POSE_M:g} m", name)
    elif isinstance(typed, TeachRequest):
        action = typed.action
        if action not in ("point", "list", "clear", "save", "load"):
            raise CommandError(
                f"'teach': unknown action {action!r}; expected point, list, clear, save or load",
                name,
            )
        if action in ("save", "load"):
            if typed.path is None:
                raise CommandError(f"'teach {action}': missing field 'path'", name)
            if not typed.path:
                raise CommandError(f"'teach {action}': 'path' is empty", name)
        elif typed.path is not None:
            raise CommandError(f"'teach {action}': takes no 'path'", name)
    elif isinstance(typed, RecordRequest):
        if typed.action == "start":
            if not typed.path:
                raise CommandError("'record start': needs a non-empty 'path'", name)
        elif typed.action == "stop":
            if typed.path is not None:
                raise CommandError("'record stop': takes no 'path'", name)
        else:
            raise CommandError(
                f"'record': unknown action {typed.action!r}; expected start or stop", name
            )
    elif isinstance(typed, StartRequest):
        return Command(name, args, _parse_mission(typed, robot))
    return Command(name, args)


def _parse_mission(request: StartRequest, robot: Robot) -> Mission:
    from missions import load_mission, parse_mission

    if (request.file is None) == (request.text is None):
        raise CommandError("'start': give exactly one of 'file' or 'text'", "start")
    try:
        if request.file is not None:
            if not request.file:
                raise CommandError("'start': 'file' is empty", "start")
            mission = load_mission(Path(request.file), robot)
        else:
            text = request.text or ""
            if len(text) > MAX_TEXT_CHARS:
                raise CommandError(
                    f"'start': text longer than {MAX_TEXT_CHARS} characters", "start"
                )
            mission = parse_mission(text, "<command>", robot)
    except OmnilabError as exc:
        raise CommandError(f"'start': {exc.format_message()}", "start") from None
    if not mission.tasks:
        raise CommandError("'start': the mission has no tasks", "start")
    return mission


# -- stage 2: on the scheduler thread -------------------------------------------------------


def apply_command(c: CommandPorts, command: Command, t_s: float) -> dict[str, Any]:
    """Mode checks, then the change; never raises."""
    name = command.name
    try:
        reply = _APPLY[name](c, command, t_s)
    except CommandError as exc:
        return refusal(name, exc.reason)
    except OmnilabError as exc:
        return refusal(name, exc.format_message())
    except Exception as exc:  # a bug must not take the executive down; say what happened
        return refusal(name, f"internal error: {type(exc).__name__}: {exc}")
    out: dict[str, Any] = {"ok": True, "cmd": name}
    out.update(reply)
    return out


def _not_estop(c: CommandPorts, what: str) -> None:
    if c.system.mode is Mode.ESTOP:
        raise CommandError(
            f"'{what}': e-stop is latched ({c.system.mode_reason}); send 'reset' first"
        )


def _no_mission(c: CommandPorts, what: str) -> None:
    if c.mission.running:
        raise CommandError(
            f"'{what}': a mission is running ({c.mission.phase.value}); pause or abort it first"
        )


def _jog(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    _not_estop(c, "jog")
    _no_mission(c, "jog")
    direction = cmd.jog if cmd.jog is not None else JogCommand.parse(cmd.args["dir"])
    c.jog.command(direction)
    return {"dir": direction.name.lower(), "speed_m_s": c.jog.speed_m_s}


def _velocity(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    _not_estop(c, "velocity")
    _no_mission(c, "velocity")
    a = cmd.args
    clamped = c.jog.command_velocity(Twist(float(a["vx"]), float(a["vy"]), float(a["omega"])))
    target = c.jog.target()
    return {
        "clamped": clamped,
        "vx": target.vx_m_s,
        "vy": target.vy_m_s,
        "omega": target.omega_rad_s,
    }


def _stop(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    c.jog.stop()
    aborted = c.mission.running
    if aborted:
        c.mission.abort(t_s, "stopped by the operator")
    return {"aborted_mission": aborted}


def _speed(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    c.jog.set_speed(float(cmd.args["v"]))  # UsageError -> refusal, speed unchanged
    return {"speed_m_s": c.jog.speed_m_s}


def _pose(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    if c.mission.running:
        raise CommandError("'pose': a mission is running; the odometer is set only at rest")
    if not c.jog.at_rest or c.moving:
        raise CommandError("'pose': the robot is moving; the odometer is set only at rest")
    a = cmd.args
    pose = Pose2D(float(a["x"]), float(a["y"]), wrap_angle(float(a["heading"])))
    c.set_pose(pose)
    c.emit("pose_set", t_s, x=pose.x_m, y=pose.y_m, heading=pose.heading_rad)
    return {"pose": {"x": pose.x_m, "y": pose.y_m, "heading": pose.heading_rad}}


def _points(points: list[Pose2D]) -> list[dict[str, float]]:
    return [{"x": p.x_m, "y": p.y_m, "heading": p.heading_rad} for p in points]


def _teach(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    from missions.teach import load_teach_points, save_teach_points

    action = cmd.args["action"]
    if action == "point":  # at any moment, also while moving (paper c)
        pose = c.system.pose
        c.teach_points.append(pose)
        c.emit(
            "teach_point",
            t_s,
            index=len(c.teach_points) - 1,
            x=pose.x_m,
            y=pose.y_m,
            heading=pose.heading_rad,
        )
        return {"index": len(c.teach_points) - 1, "point": _points([pose])[0]}
    if action == "list":
        return {"points": _points(c.teach_points)}
    if action == "clear":
        n = len(c.teach_points)
        c.teach_points.clear()
        return {"cleared": n}
    if action == "save":
        if not c.teach_points:
            raise CommandError("'teach save': no teach points to save")
        path = save_teach_points(cmd.args["path"], c.teach_points)
        return {"path": str(path), "count": len(c.teach_points)}
    points = load_teach_points(cmd.args["path"])  # raises UsageError naming the file
    c.teach_points[:] = points
    return {"points": _points(points)}


def _start(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    _not_estop(c, "start")
    _no_mission(c, "start")
    if not c.jog.at_rest:
        raise CommandError("'start': the robot is jogging; stop it first")
    assert cmd.mission is not None
    c.jog.halt()
    c.mission.start(cmd.mission, t_s)
    return {"source": cmd.mission.source, "tasks": c.mission.status()["task_count"]}


def _pause(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    if not c.mission.running:
        raise CommandError("'pause': no mission is running")
    if c.mission.paused and c.mission.cause is not None and c.mission.cause.value == "operator":
        raise CommandError("'pause': the mission is paused already")
    c.mission.pause(t_s)
    return {}


def _resume(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    if not c.mission.running:
        raise CommandError("'resume': no mission is running")
    if not c.mission.paused:
        raise CommandError("'resume': the mission is not paused")
    c.mission.resume(t_s)
    return {}


def _abort(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    if not c.mission.running:
        raise CommandError("'abort': no mission is running")
    c.mission.abort(t_s, "aborted by the operator")
    return {}


def _estop(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    c.trigger_estop(t_s, "operator emergency stop", reason="operator")
    return {}


def _reset(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    if c.system.mode is not Mode.ESTOP:
        raise CommandError("'reset': not in e-stop; nothing to reset")
    c.reset(t_s)
    return {}


def _record(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    rec = c.recorder
    if rec is None:
        raise CommandError("'record': recording is not available in this process")
    if cmd.args["action"] == "start":
        if rec.active:
            raise CommandError("'record start': a recording is running already; stop it first")
        rec.start(cmd.args["path"])
        c.emit("record_start", t_s, path=cmd.args["path"])
        return {"path": cmd.args["path"]}
    if not rec.active:
        raise CommandError("'record stop': no recording is running")
    rec.stop()
    c.emit("record_stop", t_s)
    return {}


def _status(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    return {"status": c.last_report}


def _blackbox(c: CommandPorts, cmd: Command, t_s: float) -> dict[str, Any]:
    if c.last_flight is None:
        raise CommandError(f"'blackbox': {NO_FLIGHT}")
    return {"record": c.last_flight.to_dict()}


_APPLY = {
    "jog": _jog,
    "velocity": _velocity,
    "stop": _stop,
    "speed": _speed,
    "pose": _pose,
    "teach": _teach,
    "start": _start,
    "pause": _pause,
    "resume": _resume,
    "abort": _abort,
    "estop": _estop,
    "reset": _reset,
    "record": _record,
    "status": _status,
    "blackbox": _blackbox,
}
