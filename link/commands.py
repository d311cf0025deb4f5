"""IPC-1's command requests (`ipc1/cmd` queries) as typed records: the wire's other half beside
the report (link/report.py).

A client builds a request (`JogRequest("forward")`) and sends `to_dict()` as JSON; IPC-1 reads
it back with `request_from_dict`, which checks the shape and the types and names what is wrong
(`'speed': 'v' must be a number, got 'fast'`). The ranges, which depend on the robot, and the
task file of a `start` are IPC-1's to check (ipc1_control/commands.py). Every request carries
`version`; one from a newer client is refused instead of half understood.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

COMMAND_VERSION = 1


class RequestError(ValueError):
    """A request whose shape or types are wrong; `reason` is for the operator."""

    def __init__(self, reason: str, name: str = ""):
        self.reason = reason
        self.name = name
        super().__init__(reason)


@dataclass(frozen=True)
class Request:
    """One command; `cmd` is its name on the wire, the fields its arguments."""

    cmd: ClassVar[str] = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: `cmd`, `version` and the fields that are set."""
        fields = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
        return {"cmd": self.cmd, "version": COMMAND_VERSION, **fields}

    def args(self) -> dict[str, Any]:
        """The fields that are set (what IPC-1 applies)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class JogRequest(Request):
    cmd: ClassVar[str] = "jog"
    dir: str  # forward, back, left, right, forward_left, ..., ccw, cw, stop


@dataclass(frozen=True)
class VelocityRequest(Request):
    """A body twist to jog at (ROS 2's /cmd_vel through `omnilab ros2`): under the jog's
    deadman, clamped to the robot's limits."""

    cmd: ClassVar[str] = "velocity"
    vx: float  # [m/s] body frame, forward
    vy: float  # [m/s] body frame, left
    omega: float  # [rad/s] counter-clockwise


@dataclass(frozen=True)
class StopRequest(Request):
    cmd: ClassVar[str] = "stop"


@dataclass(frozen=True)
class SpeedRequest(Request):
    cmd: ClassVar[str] = "speed"
    v: float  # jog speed [m/s]


@dataclass(frozen=True)
class PoseRequest(Request):
    cmd: ClassVar[str] = "pose"
    x: float  # [m]
    y: float  # [m]
    heading: float  # [rad]


@dataclass(frozen=True)
class TeachRequest(Request):
    cmd: ClassVar[str] = "teach"
    action: str  # point, list, clear, save, load
    path: str | None = None  # save, load


@dataclass(frozen=True)
class StartRequest(Request):
    cmd: ClassVar[str] = "start"
    file: str | None = None  # a task file on IPC-1's machine
    text: str | None = None  # or the mission's text


@dataclass(frozen=True)
class PauseRequest(Request):
    cmd: ClassVar[str] = "pause"


@dataclass(frozen=True)
class ResumeRequest(Request):
    cmd: ClassVar[str] = "resume"


@dataclass(frozen=True)
class AbortRequest(Request):
    cmd: ClassVar[str] = "abort"


@dataclass(frozen=True)
class EstopRequest(Request):
    cmd: ClassVar[str] = "estop"


@dataclass(frozen=True)
class ResetRequest(Request):
    cmd: ClassVar[str] = "reset"


@dataclass(frozen=True)
class RecordRequest(Request):
    cmd: ClassVar[str] = "record"
    action: str  # start, stop
    path: str | None = None  # start


@dataclass(frozen=True)
class StatusRequest(Request):
    cmd: ClassVar[str] = "status"


@dataclass(frozen=True)
class BlackboxRequest(Request):
    """The flight record of the last e-stop: the servo's ticks before it (`omnilab blackbox`)."""

    cmd: ClassVar[str] = "blackbox"


REQUESTS: dict[str, type[Request]] = {
    cls.cmd: cls
    for cls in (
        JogRequest,
        VelocityRequest,
        StopRequest,
        SpeedRequest,
        PoseRequest,
        TeachRequest,
        StartRequest,
        PauseRequest,
        ResumeRequest,
        AbortRequest,
        EstopRequest,
        ResetRequest,
        RecordRequest,
        StatusRequest,
        BlackboxRequest,
    )
}
COMMANDS = tuple(REQUESTS)


@functools.cache
def _shape(name: str) -> tuple[tuple[dataclasses.Field[Any], ...], dict[str, Any]]:
    """A command's fields and resolved type hints, once (a held jog key sends 10 a second)."""
    cls = REQUESTS[name]
    return dataclasses.fields(cls), typing.get_type_hints(cls)


def request_from_dict(obj: Any) -> Request:
    """The request in a decoded `ipc1/cmd` payload; RequestError naming what is wrong."""
    if not isinstance(obj, Mapping):
        raise RequestError(f'request must be a JSON object like {{"cmd": "status"}}, got {obj!r}')
    name = obj.get("cmd")
    if not isinstance(name, str):
        raise RequestError('request needs a \'cmd\' string, e.g. {"cmd": "status"}')
    cls = REQUESTS.get(name)
    if cls is None:
        raise RequestError(f"unknown command {name!r}; known commands: {', '.join(COMMANDS)}", name)
    version = obj.get("version", COMMAND_VERSION)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise RequestError(
            f"'{name}': 'version' must be a whole number >= 1, got {version!r}", name
        )
    if version > COMMAND_VERSION:
        raise RequestError(
            f"'{name}': request version {version} is newer than this IPC-1's "
            f"{COMMAND_VERSION}; update omnilab on the robot",
            name,
        )
    fields, hints = _shape(name)
    known = [f.name for f in fields]
    args = {k: v for k, v in obj.items() if k not in ("cmd", "version")}
    for key in args:
        if key not in known:
            raise RequestError(
                f"'{name}': unexpected field '{key}' (takes {', '.join(known) or 'no fields'})",
                name,
            )
    for f in fields:
        if f.default is dataclasses.MISSING and f.name not in args:
            raise RequestError(f"'{name}': missing field '{f.name}'", name)
    for key, value in args.items():
        _check(name, key, value, hints[key])
    return cls(**args)


def _check(name: str, key: str, value: Any, tp: Any) -> None:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        if value is None:
            return
        tp = next(a for a in typing.get_args(tp) if a is not type(None))
    if tp is str and not isinstance(value, str):
        raise RequestError(f"'{name}': '{key}' must be a string, got {value!r}", name)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RequestError(f"'{name}': '{key}' must be a number, got {value!r}", name)
        if not math.isfinite(value):
            raise RequestError(f"'{name}': '{key}' must be finite, got {value!r}", name)
