"""IPC-1's report (paper module g), the `ipc1/status` payload, as typed records.

IPC-1 builds an `Ipc1Report` every 200 ms and puts `to_dict()` on the wire as JSON (the keys of
docs/IPC1.md, plus `version`); the console, the run summary and scripts read it back with
`Ipc1Report.from_dict`, so every reader sees the same fields with the same units instead of
reaching into a dict by key. `from_dict` is lenient where a reader must be: a section that is
missing takes its defaults (an older IPC-1, a partial test record); a value of the wrong type
raises `ReportError` naming the key, for the reader to count and drop.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from omnilab.errors import ConfigError
from omnilab.schema import load

REPORT_VERSION = 1


class ReportError(ValueError):
    """A report whose key holds a value of the wrong type."""


@dataclass(frozen=True)
class ReportPose:
    x: float = math.nan  # [m]
    y: float = math.nan  # [m]
    heading: float = math.nan  # [rad], counter-clockwise


@dataclass(frozen=True)
class ReportTwist:
    vx: float = 0.0  # [m/s], world frame
    vy: float = 0.0  # [m/s]
    omega: float = 0.0  # [rad/s]


@dataclass(frozen=True)
class MissionStatus:
    state: str = "idle"  # idle, running, paused, braking, wait_ack, done, failed, aborted
    cause: str | None = None  # why paused or braking
    message: str = ""  # why it failed or was aborted, or what it waits for
    source: str | None = None  # the task file, or "<string>"
    task_index: int = -1
    task_count: int = 0
    task: str | None = None  # the statement running
    stops: int = 0
    replans: int = 0
    sonar_enabled_mask: int = 0


@dataclass(frozen=True)
class TaskProgress:
    index: int = -1
    label: str = ""
    periods_done: int = 0
    periods_total: int = 0
    progress: float = 0.0  # 0..1


@dataclass(frozen=True)
class WheelsReport:
    names: tuple[str, ...] = ()
    target_rad: tuple[float, ...] = ()
    position_rad: tuple[float, ...] = ()
    velocity_rad_s: tuple[float, ...] = ()
    duty: tuple[float, ...] = ()
    current_a: tuple[float, ...] = ()
    following_error_rad: tuple[float, ...] = ()


@dataclass(frozen=True)
class SonarReport:
    range_m: float | None = None  # None: no finite range
    valid: bool = False  # a fresh, valid reading
    age_s: float | None = None  # None: never received


@dataclass(frozen=True)
class LinkReport:
    up: bool = False
    state: str = "none"
    age_s: float | None = None  # since the last good frame
    stats: dict[str, Any] = field(default_factory=dict)  # link.endpoint counters


@dataclass(frozen=True)
class JogReport:
    speed_m_s: float = 0.0
    command: str = "stop"  # a direction, or "velocity" (a velocity command in force)
    velocity_clamps: int = 0  # velocity commands beyond the limits, clamped to them


@dataclass(frozen=True)
class OdometerReport:
    distance_m: float = 0.0
    rotation_rad: float = 0.0


@dataclass(frozen=True)
class OverloadReport:
    tripped: bool = False
    message: str = ""


@dataclass(frozen=True)
class Ipc1Report:
    """One `ipc1/status` report."""

    t: float = 0.0  # IPC-1's clock [s]
    mode: str = "idle"  # idle, jog, mission, paused, estop
    mode_reason: str = ""
    mission: MissionStatus = field(default_factory=MissionStatus)
    task: TaskProgress = field(default_factory=TaskProgress)
    pose: ReportPose = field(default_factory=ReportPose)  # the odometer
    velocity_cmd: ReportTwist = field(default_factory=ReportTwist)
    velocity_meas: ReportTwist = field(default_factory=ReportTwist)
    wheels: WheelsReport = field(default_factory=WheelsReport)
    sonar: tuple[SonarReport, ...] = ()
    link: LinkReport = field(default_factory=LinkReport)
    jog: JogReport = field(default_factory=JogReport)
    odometer: OdometerReport = field(default_factory=OdometerReport)
    overload: OverloadReport = field(default_factory=OverloadReport)
    teach_points: int = 0
    recording: bool = False
    executive: dict[str, Any] = field(default_factory=dict)  # scheduler statistics
    version: int = REPORT_VERSION

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, the wire's keys (tuples as lists): what `dataclasses.asdict` and a walk
        turning tuples into lists would give, in one walk without asdict's deep copies (a
        third of IPC-1's 5 Hz report task, py-spy)."""
        plain: dict[str, Any] = _plain(self)
        return plain

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Ipc1Report:
        """From the wire's JSON; missing keys take their defaults, unknown ones are left (a newer
        IPC-1's), a mistyped one raises ReportError naming it."""
        try:
            return load(cls, data, source="ipc1/status", ignore_unknown=True)
        except ConfigError as exc:
            raise ReportError(exc.format_message()) from None


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
_LEAVES = (float, int, str, bool, type(None))


def _plain(value: Any) -> Any:
    if isinstance(value, _LEAVES):
        return value
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    names = _FIELD_NAMES.get(type(value))
    if names is None and dataclasses.is_dataclass(value) and not isinstance(value, type):
        names = _FIELD_NAMES.setdefault(
            type(value), tuple(f.name for f in dataclasses.fields(value))
        )
    if names is not None:
        return {name: _plain(getattr(value, name)) for name in names}
    return value
