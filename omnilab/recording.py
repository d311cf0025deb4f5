"""Recordings: MCAP files of JSON messages with JSON schemas (docs/RECORDING.md).

`Recorder` is what the executive's tasks call: `write(channel, t_s, record)` only appends a
reference to an in-memory queue (no JSON, no file I/O), so it is safe on the 10 ms and 200 ms
tasks, and it never blocks: when the queue is full the record is counted in `dropped` and lost.
A background writer thread drains the queue every `flush_period_s`, turns each record into its
channel's message (plus the Foxglove mirror messages, so the file opens in Foxglove Studio) and
writes it with the `mcap` package's Writer. `start` opens the file (an error is the caller's at
once, not a silent dead thread); `stop` only asks the thread to finish and returns;
`wait_closed` waits for the finished file.

`read_recording` iterates `Message(topic, t_s, data, schema)`, `merge_recordings` joins files
(the world's ground truth recorded by one process, IPC-1's channels by another) in time order.
No Zenoh here: the hosts and `omnilab run` hand records in. The schemas and the pure conversion
(`messages_for`) are also what the live views use (IPC-1's live taps, `omnilab foxglove`), so
the `mcap` package is imported only where a file is written or read.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import math
import threading
import time
import weakref
from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

from omnilab.errors import UsageError

PROFILE = ""  # no ROS profile: plain JSON channels
LIBRARY = "omnilab"
MAX_QUEUE = 200_000  # records buffered before `write` starts dropping (about 10 min at 10 ms x 3)
BATCH = 4  # records written between two GIL yields (~0.2 ms of holding it; bench.recording)

# -- schemas ------------------------------------------------------------------------------------

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer"}},
}
_VEC3 = {
    "type": "object",
    "properties": {"x": _NUM, "y": _NUM, "z": _NUM},
}
_QUAT = {
    "type": "object",
    "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM},
}


def _obj(
    title: str, description: str, properties: dict[str, Any], required: Sequence[str] = ()
) -> dict[str, Any]:
    return {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(required),
    }


POSE2D = _obj(
    "omnilab.Pose2D",
    "A planar pose in the world frame at time t",
    {
        "t": {**_NUM, "description": "time [s] (IPC-1's monotonic clock)"},
        "x": {**_NUM, "description": "[m]"},
        "y": {**_NUM, "description": "[m]"},
        "heading": {**_NUM, "description": "[rad], counter-clockwise from +x"},
    },
    ("t", "x", "y", "heading"),
)
REPORT = _obj(
    "omnilab.Report",
    "IPC-1's 200 ms report (paper g), as published on ipc1/status",
    {
        "t": _NUM,
        "version": {"type": "integer", "description": "link.report.REPORT_VERSION"},
        "mode": {"type": "string"},
        "pose": {"type": "object"},
        "velocity_cmd": {"type": "object"},
        "velocity_meas": {"type": "object"},
        "wheels": {"type": "object"},
        "sonar": {"type": "array"},
        "link": {"type": "object"},
        "mission": {"type": "object"},
        "odometer": {"type": "object"},
    },
    ("t",),
)
SONAR = _obj(
    "omnilab.SonarScan",
    "One sonar scan as stored in IPC-1's sensor base",
    {
        "t": _NUM,
        "scan_id": {"type": "integer"},
        "ranges_m": {"type": "array", "items": _NUM_OR_NULL, "description": "null: no echo"},
        "valid": {"type": "array", "items": {"type": "boolean"}},
    },
    ("t", "ranges_m", "valid"),
)
LINK = _obj(
    "omnilab.LinkStats",
    "Serial line state and counters seen by IPC-1",
    {
        "t": _NUM,
        "up": {"type": "boolean"},
        "state": {"type": "string"},
        "age_s": _NUM_OR_NULL,
        "stats": {"type": "object", "additionalProperties": _NUM},
    },
    ("t", "up", "stats"),
)
EVENT = _obj(
    "omnilab.Event",
    "Something that happened: pause, resume, replan, e-stop, link down/up, task done...",
    {
        "t": _NUM,
        "kind": {"type": "string"},
        "text": {"type": "string"},
        "fields": {"type": "object"},
    },
    ("t", "kind", "text"),
)
WORLD = _obj(
    "omnilab.World",
    "The world's geometry (sim/world): walls, boxes, circles, bounds",
    {
        "t": _NUM,
        "t_world": {**_NUM, "description": "the world's own time [s]"},
        "name": {"type": "string"},
        "bounds_m": {"type": "array", "items": _NUM},
        "shapes": {"type": "array", "items": {"type": "object"}},
    },
    ("t", "shapes"),
)
WHEELS = _obj(
    "omnilab.Wheels",
    "Wheel servo tracking: targets and measured angles per wheel",
    {
        "t": _NUM,
        "target_rad": {"type": "array", "items": _NUM},
        "position_rad": {"type": "array", "items": _NUM},
        "velocity_rad_s": {"type": "array", "items": _NUM},
        "duty": {"type": "array", "items": _NUM},
    },
    ("t", "target_rad", "position_rad"),
)
BLACKBOX = _obj(
    "omnilab.Blackbox",
    "IPC-1's flight recorder at an e-stop: the servo's last ticks, one column per figure",
    {
        "t": _NUM,
        "reason": {"type": "string"},
        "message": {"type": "string"},
        "wheels": {"type": "array", "items": {"type": "string"}},
        "ticks": {"type": "integer"},
        "columns": {"type": "object"},
    },
    ("t", "reason", "wheels", "columns"),
)
GENERIC = _obj("omnilab.Record", "A record without a dedicated schema", {"t": _NUM}, ("t",))

# Foxglove well-known schemas (JSON encoding), as published in foxglove-sdk/schemas/jsonschema.
FOXGLOVE_POSE = {
    "type": "object",
    "properties": {"position": _VEC3, "orientation": _QUAT},
}
POSE_IN_FRAME = _obj(
    "foxglove.PoseInFrame",
    "A timestamped pose for an object or reference frame in 3D space",
    {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": FOXGLOVE_POSE},
)
FRAME_TRANSFORM = _obj(
    "foxglove.FrameTransform",
    "A transform between two reference frames in 3D space",
    {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
)
LOG = _obj(
    "foxglove.Log",
    "A log message",
    {
        "timestamp": _TIME,
        "level": {
            "type": "integer",
            "enum": [0, 1, 2, 3, 4, 5],
            "description": "UNKNOWN 0, DEBUG 1, INFO 2, WARNING 3, ERROR 4, FATAL 5",
        },
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
)
_COLOR = {"type": "object", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}
SCENE_UPDATE = _obj(
    "foxglove.SceneUpdate",
    "An update to the entities displayed in a 3D scene",
    {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": {"type": "object"}},
    },
)


class LazyRecord(Protocol):
    """A record that encodes its own message (`to_json`), on the writer thread: IPC-1's flight
    record is 38,000 numbers, which one `json.dumps` would hold the GIL over for ~50 ms; it
    encodes them a column at a time."""

    def to_json(self) -> str: ...


@dataclass(frozen=True)
class ChannelSpec:
    """One channel of a recording: topic, schema, and who writes it at what rate."""

    topic: str
    schema: dict[str, Any]
    rate: str
    writer: str

    @property
    def schema_name(self) -> str:
        return str(self.schema["title"])


# The channels a writer hands records to (`write(name, t, record)`), by name.
CHANNELS: dict[str, ChannelSpec] = {
    "report": ChannelSpec("/report", REPORT, "200 ms", "IPC-1 report task"),
    "odometry": ChannelSpec("/odometry", POSE2D, "10 ms", "IPC-1 taps"),
    "plan": ChannelSpec("/plan", POSE2D, "10 ms while a plan runs", "IPC-1 taps"),
    "truth": ChannelSpec("/truth", POSE2D, "sim/truth rate", "world (recorded by omnilab run)"),
    "sonar": ChannelSpec("/sonar", SONAR, "each scan", "IPC-1 sensor receive"),
    "link": ChannelSpec("/link", LINK, "200 ms (with each report)", "derived from /report"),
    "events": ChannelSpec("/events", EVENT, "as they happen", "IPC-1 events"),
    "wheels": ChannelSpec("/wheels", WHEELS, "10 ms", "IPC-1 taps"),
    "world": ChannelSpec("/world", WORLD, "at start", "world (recorded by omnilab run)"),
    "blackbox": ChannelSpec("/blackbox", BLACKBOX, "at each e-stop", "IPC-1 flight recorder"),
}
# Mirror channels for Foxglove Studio, derived by the writer thread.
FOXGLOVE_CHANNELS: dict[str, ChannelSpec] = {
    "/tf": ChannelSpec("/tf", FRAME_TRANSFORM, "with each pose", "world->base_link|truth|plan"),
    "/odometry/pose": ChannelSpec("/odometry/pose", POSE_IN_FRAME, "as /odometry", "mirror"),
    "/plan/pose": ChannelSpec("/plan/pose", POSE_IN_FRAME, "as /plan", "mirror"),
    "/truth/pose": ChannelSpec("/truth/pose", POSE_IN_FRAME, "as /truth", "mirror"),
    "/log": ChannelSpec("/log", LOG, "as /events", "mirror"),
    "/scene": ChannelSpec("/scene", SCENE_UPDATE, "as /world", "mirror"),
}
POSE_CHILD_FRAME = {"odometry": "base_link", "truth": "truth", "plan": "plan"}
WORLD_FRAME = "world"

# Event kinds and their Foxglove log level.
_ERROR_EVENTS = {"estop", "task_failed", "mission_aborted", "mission_failed"}
_WARN_EVENTS = {"pause", "pause_cause", "link_down", "replan", "obstacle"}


def topic_of(channel: str) -> str:
    """The topic a writer's channel name is recorded on ('report' -> '/report')."""
    name = channel_name(channel)
    return CHANNELS[name].topic if name in CHANNELS else "/" + name


def channel_name(channel: str) -> str:
    """'report' and '/report' are the same channel."""
    return channel.strip("/")


# -- pure conversion: one record -> the messages it becomes ------------------------------------


def stamp(t_s: float) -> dict[str, int]:
    """Foxglove `time` of a time in seconds (negative times clamp to 0)."""
    ns = max(0, round(t_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _yaw_quaternion(heading_rad: float) -> dict[str, float]:
    """Rotation about +z by `heading_rad`: (0, 0, sin(h/2), cos(h/2))."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(heading_rad / 2), "w": math.cos(heading_rad / 2)}


def event_text(kind: str, fields: Mapping[str, Any]) -> str:
    """A one-line human text for an event: its message/reason first, then scalar fields."""
    parts = [kind]
    for key in ("message", "reason", "cause", "why", "task"):
        if isinstance(fields.get(key), str) and fields[key]:
            parts.append(str(fields[key]))
    rest = [
        f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
        for k, v in fields.items()
        if k not in ("message", "reason", "cause", "why", "task")
        and isinstance(v, (int, float, str))
        and not isinstance(v, bool)
    ]
    text = ": ".join(parts[:2]) + (" (" + ", ".join(parts[2:]) + ")" if len(parts) > 2 else "")
    return text + (" [" + ", ".join(rest) + "]" if rest else "")


def event_record(t_s: float, record: Mapping[str, Any]) -> dict[str, Any]:
    """An executive event `{"event": kind, "t": ..., **fields}` as an /events message."""
    if "kind" in record and "text" in record:  # already in channel form
        return {"t": float(record.get("t", t_s)), **record}
    kind = str(record.get("event", "event"))
    fields = {k: v for k, v in record.items() if k not in ("event", "t")}
    return {"t": t_s, "kind": kind, "text": event_text(kind, fields), "fields": fields}


def pose_record(t_s: float, x_m: float, y_m: float, heading_rad: float) -> dict[str, float]:
    """The /odometry, /plan, /truth message (what the 10 ms task hands to `write`)."""
    return {"t": t_s, "x": x_m, "y": y_m, "heading": heading_rad}


def truth_record(t_s: float, truth: Mapping[str, float]) -> dict[str, float]:
    """The /truth message of a world truth sample (link.bus.Truth's fields: t is world time),
    at `t_s` on IPC-1's clock; the world's own time kept as `t_world`."""
    return {
        "t": t_s,
        "x": truth["x"],
        "y": truth["y"],
        "heading": truth["heading"],
        "vx": truth["vx"],
        "vy": truth["vy"],
        "omega": truth["omega"],
        "t_world": truth["t"],
    }


def link_record(t_s: float, report: Mapping[str, Any]) -> dict[str, Any] | None:
    """The /link message carried by a report (None if the report has no link section)."""
    link = report.get("link")
    if not isinstance(link, Mapping):
        return None
    stats = link.get("stats")
    return {
        "t": t_s,
        "up": bool(link.get("up", False)),
        "state": str(link.get("state", "")),
        "age_s": link.get("age_s"),
        "stats": dict(stats) if isinstance(stats, Mapping) else {},
    }


def sonar_from_report(t_s: float, report: Mapping[str, Any]) -> dict[str, Any] | None:
    """A /sonar message from a report's sonar section (used when scans are not recorded)."""
    sonar = report.get("sonar")
    if not isinstance(sonar, list):
        return None
    return {
        "t": t_s,
        "ranges_m": [s.get("range_m") if isinstance(s, Mapping) else None for s in sonar],
        "valid": [bool(s.get("valid")) if isinstance(s, Mapping) else False for s in sonar],
    }


def _scene(t_s: float, world: Mapping[str, Any]) -> dict[str, Any]:
    """The world's shapes as one foxglove.SceneUpdate entity (cubes and cylinders, 0.3 m high)."""
    height_m = 0.3
    grey = {"r": 0.55, "g": 0.55, "b": 0.6, "a": 1.0}
    cubes: list[dict[str, Any]] = []
    cylinders: list[dict[str, Any]] = []
    for s in world.get("shapes", []):
        kind = s.get("kind")
        if kind == "box":
            (cx, cy), (sx, sy) = s["center_m"], s["size_m"]
            angle = math.radians(float(s.get("angle_deg", 0.0)))
        elif kind == "wall":
            (ax, ay), (bx, by) = s["a_m"], s["b_m"]
            cx, cy = (ax + bx) / 2, (ay + by) / 2
            sx, sy = math.hypot(bx - ax, by - ay), float(s.get("thickness_m", 0.1))
            angle = math.atan2(by - ay, bx - ax)
        elif kind == "circle":
            (cx, cy), r = s["center_m"], float(s["radius_m"])
            cylinders.append(
                {
                    "pose": {
                        "position": {"x": cx, "y": cy, "z": height_m / 2},
                        "orientation": _yaw_quaternion(0.0),
                    },
                    "size": {"x": 2 * r, "y": 2 * r, "z": height_m},
                    "bottom_scale": 1.0,
                    "top_scale": 1.0,
                    "color": grey,
                }
            )
            continue
        else:
            continue
        cubes.append(
            {
                "pose": {
                    "position": {"x": cx, "y": cy, "z": height_m / 2},
                    "orientation": _yaw_quaternion(angle),
                },
                "size": {"x": sx, "y": sy, "z": height_m},
                "color": grey,
            }
        )
    entity = {
        "timestamp": stamp(t_s),
        "frame_id": WORLD_FRAME,
        "id": "world",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
        "arrows": [],
        "cubes": cubes,
        "spheres": [],
        "cylinders": cylinders,
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    return {"deletions": [], "entities": [entity]}


def messages_for(
    channel: str,
    t_s: float,
    record: Mapping[str, Any],
    *,
    foxglove: bool = True,
    pose_mirrors: bool = False,
) -> list[tuple[str, dict[str, Any]]]:
    """The (topic, message) pairs one handed-in record becomes (pure; the writer thread's job)."""
    name = channel_name(channel)
    topic = topic_of(name)
    out: list[tuple[str, dict[str, Any]]] = []
    if name == "events":
        msg = event_record(t_s, record)
        out.append((topic, msg))
        if foxglove:
            kind = msg["kind"]
            level = 4 if kind in _ERROR_EVENTS else 3 if kind in _WARN_EVENTS else 2
            log = {
                "timestamp": stamp(t_s),
                "level": level,
                "message": msg["text"],
                "name": "ipc1",
                "file": "",
                "line": 0,
            }
            out.append(("/log", log))
        return out
    msg = dict(record)
    if name == "world" and "t" in msg:  # sim/world's `t` is world time: keep it aside
        msg["t_world"] = msg.pop("t")
    msg.setdefault("t", t_s)
    out.append((topic, msg))
    if name == "report":
        link = link_record(t_s, record)
        if link is not None:
            out.append(("/link", link))
    elif name in POSE_CHILD_FRAME and foxglove:
        x, y, h = float(msg["x"]), float(msg["y"]), float(msg["heading"])
        q = _yaw_quaternion(h)
        out.append(
            (
                "/tf",
                {
                    "timestamp": stamp(t_s),
                    "parent_frame_id": WORLD_FRAME,
                    "child_frame_id": POSE_CHILD_FRAME[name],
                    "translation": {"x": x, "y": y, "z": 0.0},
                    "rotation": q,
                },
            )
        )
        if pose_mirrors:
            out.append(
                (
                    f"/{name}/pose",
                    {
                        "timestamp": stamp(t_s),
                        "frame_id": WORLD_FRAME,
                        "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": q},
                    },
                )
            )
    elif name == "world" and foxglove:
        out.append(("/scene", _scene(t_s, record)))
    return out


def spec_of(topic: str) -> ChannelSpec | None:
    for spec in CHANNELS.values():
        if spec.topic == topic:
            return spec
    return FOXGLOVE_CHANNELS.get(topic)


# -- the MCAP file ------------------------------------------------------------------------------


def _json_default(value: Any) -> Any:
    """numpy scalars/arrays and tuples in records become plain JSON."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    return str(value)


def _finite(value: Any) -> Any:
    """NaN and infinities are not JSON: they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def dumps(message: Mapping[str, Any]) -> bytes:
    """Strict JSON (no NaN) for a message."""
    try:
        return json.dumps(message, allow_nan=False, default=_json_default).encode()
    except ValueError:
        return json.dumps(_finite(message), allow_nan=False, default=_json_default).encode()


class McapFile:
    """An MCAP writer that registers each topic's schema on first use (single-threaded)."""

    def __init__(self, stream: IO[bytes], *, metadata: Mapping[str, str] | None = None):
        self._stream = stream
        from mcap.writer import CompressionType, Writer  # 0.2 s of imports: only for a file

        self._writer = Writer(stream, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.messages = 0
        if metadata:
            self._writer.add_metadata("omnilab", dict(metadata))

    def channel(self, topic: str, schema: Mapping[str, Any] | None = None) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        if schema is None:
            spec = spec_of(topic)
            schema = spec.schema if spec is not None else {**GENERIC, "title": "omnilab.Record"}
        name = str(schema.get("title", "omnilab.Record"))
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._schemas[name] = sid
        cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._channels[topic] = cid
        self._sequence[cid] = 0
        return cid

    def add(self, topic: str, t_s: float, message: Mapping[str, Any] | bytes) -> None:
        cid = self.channel(topic)
        data = message if isinstance(message, bytes) else dumps(message)
        ns = max(0, round(t_s * 1e9))
        self._sequence[cid] += 1
        self._writer.add_message(
            channel_id=cid, log_time=ns, publish_time=ns, data=data, sequence=self._sequence[cid]
        )
        self.messages += 1

    def close(self) -> None:
        self._writer.finish()
        self._stream.close()


_LIVE: weakref.WeakSet[Recorder] = weakref.WeakSet()


@atexit.register
def _finish_all() -> None:
    """An interpreter that exits with a recording open still leaves a readable file."""
    for rec in list(_LIVE):
        rec.stop()
        rec.wait_closed(5.0)


class Recorder:
    """Buffers `write(channel, t_s, record)` in memory; a writer thread writes the MCAP file.

    Satisfies the executive's `Recorder` protocol (start, stop, active, write). `write` costs an
    append to a deque (thread-safe, lock-free in CPython): no JSON, no file I/O on the caller's
    thread. One recording at a time; `start` again after `stop` for the next.
    """

    def __init__(
        self,
        *,
        flush_period_s: float = 0.1,
        max_queue: int = MAX_QUEUE,
        foxglove: bool = True,
        pose_mirrors: bool = False,
        metadata: Mapping[str, str] | None = None,
    ):
        self.flush_period_s = flush_period_s
        self.max_queue = max_queue
        self.foxglove = foxglove
        self.pose_mirrors = pose_mirrors
        self.metadata = dict(metadata or {})
        self._queue: deque[tuple[str, float, Mapping[str, Any] | LazyRecord]] = deque()
        self._active = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._file: McapFile | None = None
        self.path: Path | None = None
        self.written = 0  # messages written (mirrors included)
        self.dropped = 0  # records lost to a full queue
        self.failed = 0  # records that could not be encoded
        self.error = ""  # the writer thread's I/O error, if it died

    @property
    def active(self) -> bool:
        return self._active

    def start(self, path: str | Path) -> None:
        """Open `path` (parents created) and start the writer thread; UsageError if impossible."""
        if self._active:
            raise UsageError(f"a recording is running already ({self.path}); stop it first")
        self.wait_closed(5.0)  # the previous recording, if any, is finished first
        target = Path(path)
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            stream = target.open("wb")
        except OSError as exc:
            raise UsageError(f"cannot record to {target}: {exc.strerror or exc}") from None
        self._file = McapFile(stream, metadata={"path": str(target), **self.metadata})
        self.path = target
        self.written = self.dropped = self.failed = 0
        self.error = ""
        self._queue.clear()
        self._stop.clear()
        self._active = True
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        _LIVE.add(self)
        self._thread.start()

    def write(self, channel: str, t_s: float, record: Mapping[str, Any] | LazyRecord) -> None:
        """Queue one record for `channel` ('report', 'odometry', ...); never blocks or raises."""
        if not self._active:
            return
        if len(self._queue) >= self.max_queue:
            self.dropped += 1
            return
        self._queue.append((channel, t_s, record))

    def stop(self) -> None:
        """End the recording: the thread writes what is queued and closes the file. Non-blocking."""
        self._active = False
        self._stop.set()

    def wait_closed(self, timeout_s: float = 5.0) -> bool:
        """Wait until the file is finished (True) or `timeout_s` passes (False)."""
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout_s)
        return not thread.is_alive()

    def close(self, timeout_s: float = 5.0) -> bool:
        """stop() and wait_closed(): for the owner of the process, at its end."""
        self.stop()
        return self.wait_closed(timeout_s)

    # -- the writer thread ---------------------------------------------------------------------
    def _drain(self, file: McapFile) -> None:
        n = 0
        while self._queue:
            channel, t_s, record = self._queue.popleft()
            try:
                if not isinstance(record, Mapping):  # a LazyRecord encodes itself, in pieces
                    file.add(topic_of(channel), t_s, record.to_json().encode())
                    self.written += 1
                    continue
                messages = messages_for(
                    channel, t_s, record, foxglove=self.foxglove, pose_mirrors=self.pose_mirrors
                )
                for topic, msg in messages:
                    file.add(topic, t_s, msg)
                self.written += len(messages)
            except (KeyError, TypeError, ValueError):
                self.failed += 1  # a malformed record is counted and skipped
            n += 1
            if n % BATCH == 0:
                time.sleep(0)  # let the 1 ms scheduler thread have the GIL

    def _run(self) -> None:
        file = self._file
        assert file is not None
        try:
            while not self._stop.wait(self.flush_period_s):
                self._drain(file)
            self._drain(file)
        except OSError as exc:
            self.error = str(exc)
            self._active = False
        finally:
            with contextlib.suppress(OSError):
                file.close()
            self._file = None


# -- reading ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """One decoded message of a recording."""

    topic: str
    t_s: float  # log time [s]
    data: dict[str, Any]
    schema: str  # schema name


def _open_reader(path: str | Path) -> tuple[IO[bytes], Any]:
    try:
        stream = Path(path).open("rb")  # noqa: SIM115 (closed by the caller's `with`)
    except OSError as exc:
        raise UsageError(f"cannot read recording {path}: {exc.strerror or exc}") from None
    try:
        from mcap.reader import make_reader

        return stream, make_reader(stream)
    except Exception as exc:
        stream.close()
        raise UsageError(f"{path}: not an MCAP recording ({exc})") from None


def read_recording(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[Message]:
    """Every message of a recording in log-time order; UsageError for a missing or bad file."""
    stream, reader = _open_reader(path)
    with stream:
        try:
            for schema, channel, message in reader.iter_messages(
                topics=list(topics) if topics is not None else None
            ):
                try:
                    data = json.loads(message.data)
                except ValueError:
                    continue
                yield Message(
                    channel.topic,
                    message.log_time / 1e9,
                    data,
                    schema.name if schema is not None else "",
                )
        except UsageError:
            raise
        except Exception as exc:  # truncated or corrupt file: say so, do not traceback
            raise UsageError(f"{path}: cannot read the recording ({exc})") from None


def channels_of(path: str | Path) -> dict[str, tuple[str, int]]:
    """topic -> (schema name, message count), from the file's summary."""
    stream, reader = _open_reader(path)
    with stream:
        try:
            summary = reader.get_summary()
        except Exception as exc:
            raise UsageError(f"{path}: cannot read the recording ({exc})") from None
    if summary is None:
        raise UsageError(f"{path}: the recording has no summary (was it finished?)")
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    out: dict[str, tuple[str, int]] = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        out[ch.topic] = (schema.name if schema else "", int(counts.get(cid, 0)))
    return out


def load_recording(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """topic -> its messages' data in time order (whole file in memory: for plots and export)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for m in read_recording(path):
        out.setdefault(m.topic, []).append(m.data)
    return out


def merge_recordings(
    inputs: Sequence[str | Path], output: str | Path, *, skip: Mapping[int, Iterable[str]] = {}
) -> int:
    """Write every message of `inputs` into `output` in time order; return the message count.

    `skip[i]` lists topics of input i to leave out (a channel another input has better).
    """
    out_path = Path(output)
    schemas: dict[str, dict[str, Any]] = {}
    messages: list[tuple[float, int, str, bytes]] = []
    for i, path in enumerate(inputs):
        leave = set(skip.get(i, ()))
        stream, reader = _open_reader(path)
        with stream:
            try:
                for schema, channel, message in reader.iter_messages():
                    if channel.topic in leave:
                        continue
                    if channel.topic not in schemas and schema is not None:
                        try:
                            schemas[channel.topic] = json.loads(schema.data)
                        except ValueError:
                            schemas[channel.topic] = {"title": schema.name}
                    messages.append(
                        (message.log_time / 1e9, len(messages), channel.topic, message.data)
                    )
            except Exception as exc:
                raise UsageError(f"{path}: cannot read the recording ({exc})") from None
    messages.sort()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    file = McapFile(out_path.open("wb"), metadata={"merged_from": ", ".join(map(str, inputs))})
    try:
        for topic, schema in schemas.items():
            file.channel(topic, schema)
        for t_s, _, topic, data in messages:
            file.add(topic, t_s, data)
    finally:
        file.close()
    return len(messages)
