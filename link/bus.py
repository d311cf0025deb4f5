"""Payload codecs of the world's buses, shared by the world and the hosts (no host imports sim).

The drive bus runs at 1 kHz, so its two messages are compact fixed little-endian structs
(docs/BUSES.md has the byte layout); everything else is JSON with SI field names so any script can
read it. Every decoder raises `BusError` on a malformed payload; the loops that receive them count
and drop it (fail safe), they never crash on bad input.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

DRIVE_VERSION = 1

# drive/cmd: ver u8 | n u8 | seq u32 | t f64 | n x duty f32
_CMD_HEAD = struct.Struct("<BBId")
# drive/state: ver u8 | n u8 | flags u8 | pad u8 | seq u32 | cmd_seq u32 | t f64
#              | n x (count i64, current f32)
_STATE_HEAD = struct.Struct("<BBBBIId")
_STATE_WHEEL = struct.Struct("<qf")

STATE_WATCHDOG = 0x01  # the amplifiers are at zero because no command arrived in time

MAX_WHEELS = 16


class BusError(ValueError):
    """A payload that does not decode; the receiver counts and drops it."""


@dataclass(frozen=True)
class DriveCommand:
    """IPC-1 -> world: one PWM duty per wheel in [-1, 1] (positive -> positive wheel speed)."""

    seq: int  # sender's counter, wraps at 2^32
    t: float  # sender's clock when sent [s] (for latency figures only)
    duties: tuple[float, ...]

    # Written out, as omnilab.geometry.Pose2D's (see there): one of each is made every ms.
    def __init__(self, seq: int, t: float, duties: tuple[float, ...]) -> None:
        object.__setattr__(self, "seq", seq)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "duties", duties)


@dataclass(frozen=True)
class DriveState:
    """World -> IPC-1, every physics period: what the robot's encoders and current sensors read."""

    seq: int  # world's counter, wraps at 2^32
    cmd_seq: int  # seq of the drive command applied in this step (0 before the first)
    t: float  # world time [s]
    counts: tuple[int, ...]  # encoder counts at the motor shaft, signed, since start
    currents_a: tuple[float, ...]  # motor currents [A], signed
    watchdog: bool = False  # amplifiers zeroed: no command within amplifier.watchdog_s

    def __init__(
        self,
        seq: int,
        cmd_seq: int,
        t: float,
        counts: tuple[int, ...],
        currents_a: tuple[float, ...],
        watchdog: bool = False,
    ) -> None:
        object.__setattr__(self, "seq", seq)
        object.__setattr__(self, "cmd_seq", cmd_seq)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "currents_a", currents_a)
        object.__setattr__(self, "watchdog", watchdog)


def encode_drive_command(cmd: DriveCommand) -> bytes:
    n = len(cmd.duties)
    if not 0 < n <= MAX_WHEELS:
        raise BusError(f"a drive command needs 1..{MAX_WHEELS} duties, got {n}")
    head = _CMD_HEAD.pack(DRIVE_VERSION, n, cmd.seq & 0xFFFFFFFF, cmd.t)
    return head + struct.pack(f"<{n}f", *cmd.duties)


def decode_drive_command(data: bytes) -> DriveCommand:
    if len(data) < _CMD_HEAD.size:
        raise BusError(f"drive command too short: {len(data)} bytes")
    ver, n, seq, t = _CMD_HEAD.unpack_from(data)
    if ver != DRIVE_VERSION:
        raise BusError(f"drive command version {ver}, expected {DRIVE_VERSION}")
    if not 0 < n <= MAX_WHEELS or len(data) != _CMD_HEAD.size + 4 * n:
        raise BusError(f"drive command of {len(data)} bytes does not hold {n} duties")
    duties = struct.unpack_from(f"<{n}f", data, _CMD_HEAD.size)
    if not all(math.isfinite(d) for d in duties):
        raise BusError("drive command duty is not finite")
    return DriveCommand(seq=seq, t=t, duties=tuple(duties))


def encode_drive_state(state: DriveState) -> bytes:
    n = len(state.counts)
    if not 0 < n <= MAX_WHEELS or len(state.currents_a) != n:
        raise BusError("drive state needs as many currents as counts (1..16)")
    flags = STATE_WATCHDOG if state.watchdog else 0
    parts = [
        _STATE_HEAD.pack(
            DRIVE_VERSION, n, flags, 0, state.seq & 0xFFFFFFFF, state.cmd_seq & 0xFFFFFFFF, state.t
        )
    ]
    parts.extend(
        _STATE_WHEEL.pack(c, i) for c, i in zip(state.counts, state.currents_a, strict=True)
    )
    return b"".join(parts)


def decode_drive_state(data: bytes) -> DriveState:
    if len(data) < _STATE_HEAD.size:
        raise BusError(f"drive state too short: {len(data)} bytes")
    ver, n, flags, _pad, seq, cmd_seq, t = _STATE_HEAD.unpack_from(data)
    if ver != DRIVE_VERSION:
        raise BusError(f"drive state version {ver}, expected {DRIVE_VERSION}")
    if not 0 < n <= MAX_WHEELS or len(data) != _STATE_HEAD.size + _STATE_WHEEL.size * n:
        raise BusError(f"drive state of {len(data)} bytes does not hold {n} wheels")
    counts: list[int] = []
    currents: list[float] = []
    for k in range(n):
        c, i = _STATE_WHEEL.unpack_from(data, _STATE_HEAD.size + k * _STATE_WHEEL.size)
        counts.append(c)
        currents.append(i)
    return DriveState(
        seq=seq,
        cmd_seq=cmd_seq,
        t=t,
        counts=tuple(counts),
        currents_a=tuple(currents),
        watchdog=bool(flags & STATE_WATCHDOG),
    )


# -- sonar/ping -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PingReading:
    """One transducer's ping: the echo time of the nearest return, or None (no echo)."""

    sensor: int
    t: float  # world time of the ping [s]
    echo_s: float | None  # round-trip time 2 r / c [s]
    range_m: float | None  # the same as a range [m]


def _json(data: bytes, what: str) -> Any:
    try:
        return json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise BusError(f"{what}: not JSON ({exc})") from None


def encode_ping_request(sensors: Sequence[int]) -> bytes:
    """Fire these transducers together. One sensor: {"sensor": i}; several: {"sensors": [...]}."""
    if len(sensors) == 1:
        return json.dumps({"sensor": int(sensors[0])}).encode()
    return json.dumps({"sensors": [int(s) for s in sensors]}).encode()


@dataclass(frozen=True)
class PingRequest:
    sensors: tuple[int, ...]  # fired together
    single: bool  # asked as {"sensor": i}: the reply is one reading object


def decode_ping_request(data: bytes, n_sensors: int) -> PingRequest:
    obj = _json(data, "ping request")
    if not isinstance(obj, dict):
        raise BusError("ping request: expected a JSON object")
    if "sensor" in obj:
        raw: Any = [obj["sensor"]]
    elif "sensors" in obj:
        raw = obj["sensors"]
    else:
        raise BusError("ping request: expected 'sensor' or 'sensors'")
    if not isinstance(raw, list) or not raw:
        raise BusError("ping request: 'sensors' must be a non-empty list")
    out: list[int] = []
    for s in raw:
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < n_sensors:
            raise BusError(f"ping request: no sensor {s!r} (there are {n_sensors})")
        if s in out:
            raise BusError(f"ping request: sensor {s} listed twice")
        out.append(s)
    return PingRequest(sensors=tuple(out), single="sensor" in obj)


def _reading_obj(r: PingReading) -> dict[str, Any]:
    return {"sensor": r.sensor, "t": r.t, "echo_s": r.echo_s, "range_m": r.range_m}


def encode_ping_reply(readings: Sequence[PingReading], *, single: bool) -> bytes:
    """A single-sensor request gets one object; a group gets {"t": ..., "readings": [...]}."""
    if single:
        return json.dumps(_reading_obj(readings[0])).encode()
    t = readings[0].t if readings else 0.0
    return json.dumps({"t": t, "readings": [_reading_obj(r) for r in readings]}).encode()


def _opt_float(obj: Mapping[str, Any], key: str) -> float | None:
    v = obj.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BusError(f"ping reply: '{key}' must be a number or null")
    return float(v)


def _reading(obj: Any) -> PingReading:
    if not isinstance(obj, dict) or not isinstance(obj.get("sensor"), int):
        raise BusError("ping reply: a reading needs an integer 'sensor'")
    t = _opt_float(obj, "t")
    return PingReading(
        sensor=obj["sensor"],
        t=0.0 if t is None else t,
        echo_s=_opt_float(obj, "echo_s"),
        range_m=_opt_float(obj, "range_m"),
    )


def decode_ping_reply(data: bytes) -> tuple[PingReading, ...]:
    obj = _json(data, "ping reply")
    if isinstance(obj, dict) and "readings" in obj:
        if not isinstance(obj["readings"], list):
            raise BusError("ping reply: 'readings' must be a list")
        return tuple(_reading(r) for r in obj["readings"])
    return (_reading(obj),)


# -- sim/truth ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Truth:
    """Ground-truth pose and velocity of the robot in the world frame."""

    t: float  # world time [s]
    x: float  # [m]
    y: float  # [m]
    heading: float  # [rad], counter-clockwise from +x, wrapped to (-pi, pi]
    vx: float  # [m/s]
    vy: float  # [m/s]
    omega: float  # [rad/s]


_TRUTH_FIELDS = ("t", "x", "y", "heading", "vx", "vy", "omega")


def encode_truth(truth: Truth) -> bytes:
    return json.dumps({k: getattr(truth, k) for k in _TRUTH_FIELDS}).encode()


def decode_truth(data: bytes) -> Truth:
    obj = _json(data, "truth")
    if not isinstance(obj, dict):
        raise BusError("truth: expected a JSON object")
    values: dict[str, float] = {}
    for k in _TRUTH_FIELDS:
        v = obj.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise BusError(f"truth: '{k}' must be a number")
        values[k] = float(v)
    return Truth(**values)


# -- sim/edit -------------------------------------------------------------------------------------

EDIT_OPS = ("add", "move", "remove", "push", "place", "restart_events")


@dataclass(frozen=True)
class Edit:
    """An operator's or test's change to the world, as sent on `sim/edit`.

    add:    shape = "box" | "circle" | "wall" and its fields in `fields`, under `id`
    move:   `id` to `fields["to_m"]` = [x, y] (and optionally `fields["angle_deg"]`)
    remove: `id`
    push:   an impulse on the robot, world frame: fields jx_n_s, jy_n_s, (j_omega_n_m_s)
    place:  put the robot at fields x_m, y_m, heading_deg, at rest
    restart_events: the world file's obstacles back, its timed events counted from now
    """

    op: str
    id: str = ""
    shape: str = ""
    fields: Mapping[str, Any] | None = None


def encode_edit(edit: Edit) -> bytes:
    obj: dict[str, Any] = {"op": edit.op}
    if edit.id:
        obj["id"] = edit.id
    if edit.shape:
        obj["shape"] = edit.shape
    if edit.fields:
        obj.update(edit.fields)
    return json.dumps(obj).encode()


def decode_edit(data: bytes) -> Edit:
    obj = _json(data, "edit")
    if not isinstance(obj, dict):
        raise BusError("edit: expected a JSON object")
    op = obj.pop("op", None)
    if op not in EDIT_OPS:
        raise BusError(f"edit: 'op' must be one of {', '.join(EDIT_OPS)}, got {op!r}")
    ident = obj.pop("id", "")
    shape = obj.pop("shape", "")
    if not isinstance(ident, str) or not isinstance(shape, str):
        raise BusError("edit: 'id' and 'shape' must be strings")
    if op in ("add", "move", "remove") and not ident:
        raise BusError(f"edit: '{op}' needs an 'id'")
    return Edit(op=op, id=ident, shape=shape, fields=obj)


def encode_edit_reply(ok: bool, error: str = "") -> bytes:
    return json.dumps({"ok": ok, "error": error} if not ok else {"ok": True}).encode()


def decode_edit_reply(data: bytes) -> tuple[bool, str]:
    obj = _json(data, "edit reply")
    if not isinstance(obj, dict) or not isinstance(obj.get("ok"), bool):
        raise BusError("edit reply: expected {'ok': bool}")
    return obj["ok"], str(obj.get("error", ""))
