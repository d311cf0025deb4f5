"""Which live sources feed which Foxglove topic, and what demand is open (pure: no SDK, no Zenoh).

The live view carries the same topics and schemas as a recording (omnilab/recording.py), built
by the same `messages_for`, so a layout made for a recording works live and the other way round.
A source is a platform stream: IPC-1's report, events and live channels, the world's truth and
geometry. A source is subscribed on Zenoh only while some client subscribes to a topic it feeds,
and IPC-1 sends its live channels only while subscribed (ipc1_control/live.py): with no viewer
connected the server costs the platform nothing.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from omnilab.recording import CHANNELS, FOXGLOVE_CHANNELS, messages_for, stamp
from omnilab.robot import Robot

BODY_FRAME = "base_link"  # the odometer's frame in /tf (recording.POSE_CHILD_FRAME)
CONE_STEPS = 8  # segments of a cone's far arc

# source -> the topics its records become (messages_for with the Foxglove mirrors)
SOURCE_TOPICS: dict[str, tuple[str, ...]] = {
    "report": ("/report", "/link"),
    "events": ("/events", "/log"),
    "truth": ("/truth", "/tf"),
    "odometry": ("/odometry", "/tf"),
    "plan": ("/plan", "/tf"),
    "wheels": ("/wheels",),
    "sonar": ("/sonar",),
    "world": ("/world", "/scene"),
}
EXTRA_TOPICS = {"sonar": ("/scene",)}  # the live view adds the robot and its cones (below)


def topics() -> dict[str, dict[str, Any]]:
    """Every live topic and its JSON schema: the recording's channels and their mirrors."""
    out = {spec.topic: spec.schema for spec in CHANNELS.values()}
    out.update({topic: spec.schema for topic, spec in FOXGLOVE_CHANNELS.items()})
    return {t: s for t, s in out.items() if any(t in ts for ts in SOURCE_TOPICS.values())}


def sources_for(topic: str) -> set[str]:
    every = {**SOURCE_TOPICS}
    for source, extra in EXTRA_TOPICS.items():
        every[source] = (*every[source], *extra)
    return {source for source, ts in every.items() if topic in ts}


class Demand:
    """Open subscriptions per topic (clients x topics), and the sources they need.

    `on_change(sources)` is called with the new set whenever it changes; the server's listener
    calls `subscribe` / `unsubscribe` from the SDK's threads, hence the lock.
    """

    def __init__(self, on_change: Callable[[frozenset[str]], None]):
        self._on_change = on_change
        self._open: dict[tuple[int, str], int] = {}
        self._lock = threading.Lock()
        self.sources: frozenset[str] = frozenset()

    def subscribe(self, client_id: int, topic: str) -> None:
        with self._lock:
            key = (client_id, topic)
            self._open[key] = self._open.get(key, 0) + 1
            self._update()

    def unsubscribe(self, client_id: int, topic: str) -> None:
        with self._lock:
            key = (client_id, topic)
            if self._open.get(key, 0) <= 1:
                self._open.pop(key, None)
            else:
                self._open[key] -= 1
            self._update()

    def _update(self) -> None:
        wanted = frozenset(s for (_, topic) in self._open for s in sources_for(topic))
        if wanted != self.sources:
            self.sources = wanted
            self._on_change(wanted)


def _entity(t_s: float, ident: str, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """A foxglove.SceneEntity in the body frame, following it (frame_locked)."""
    entity: dict[str, Any] = {
        "timestamp": stamp(t_s),
        "frame_id": BODY_FRAME,
        "id": ident,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        entity[kind] = primitives.get(kind, [])
    entity["models"] = []
    return entity


_IDENTITY = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}


def body_entity(robot: Robot, t_s: float) -> dict[str, Any]:
    """The round chassis (robot.body.radius_m, 0.15 m high) and an arrow along +x (heading)."""
    r = robot.body.radius_m
    height_m = 0.15
    body = {
        "pose": {**_IDENTITY, "position": {"x": 0.0, "y": 0.0, "z": height_m / 2}},
        "size": {"x": 2 * r, "y": 2 * r, "z": height_m},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": {"r": 0.2, "g": 0.45, "b": 0.9, "a": 0.8},
    }
    arrow = {
        "pose": {**_IDENTITY, "position": {"x": 0.0, "y": 0.0, "z": height_m + 0.01}},
        "shaft_length": r,
        "shaft_diameter": 0.03,
        "head_length": 0.08,
        "head_diameter": 0.08,
        "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
    }
    return _entity(t_s, "robot", cylinders=[body], arrows=[arrow])


def cone_points(
    x_m: float, y_m: float, axis_rad: float, half_width_rad: float, range_m: float
) -> list[dict[str, float]]:
    """A beam's outline in the body frame: apex, the arc at `range_m`, back to the apex."""
    apex = {"x": x_m, "y": y_m, "z": 0.05}
    arc = [
        {
            "x": x_m + range_m * math.cos(a),
            "y": y_m + range_m * math.sin(a),
            "z": 0.05,
        }
        for a in (
            axis_rad - half_width_rad + 2 * half_width_rad * i / CONE_STEPS
            for i in range(CONE_STEPS + 1)
        )
    ]
    return [apex, *arc, apex]


def sonar_entity(
    robot: Robot, t_s: float, ranges_m: Sequence[float | None], valid: Sequence[bool]
) -> dict[str, Any]:
    """Each transducer's cone out to its range (green) or, without an echo, to max range (grey)."""
    sonar = robot.sonar
    half = math.radians(sonar.beam_width_deg) / 2
    lines = []
    for i, tr in enumerate(sonar.transducer):
        r = ranges_m[i] if i < len(ranges_m) else None
        ok = i < len(valid) and bool(valid[i]) and r is not None and math.isfinite(r)
        reach = float(r) if ok and r is not None else sonar.max_range_m
        color = (
            {"r": 0.1, "g": 0.85, "b": 0.3, "a": 0.9}
            if ok
            else {"r": 0.6, "g": 0.6, "b": 0.6, "a": 0.35}
        )
        lines.append(
            {
                "type": 0,  # LINE_STRIP
                "pose": _IDENTITY,
                "thickness": 2.0,
                "scale_invariant": True,
                "points": cone_points(tr.x_m, tr.y_m, tr.angle_rad, half, reach),
                "color": color,
                "colors": [],
                "indices": [],
            }
        )
    return _entity(t_s, "sonar", lines=lines)


class LiveView:
    """Records from the platform -> (topic, message, log time [ns]) for the server.

    The messages are a recording's (`messages_for`), logged at the record's own time (IPC-1's
    CLOCK_MONOTONIC, the recording's log time too), so a layout behaves the same on both; the
    scene also gets the robot's body and its sonar cones, drawn in the body frame.
    """

    def __init__(self, robot: Robot, log: Callable[[str, Mapping[str, Any], int], None]):
        self.robot = robot
        self._log = log
        self.records = 0

    def record(self, source: str, t_s: float, record: Mapping[str, Any]) -> None:
        self.records += 1
        log_ns = max(0, round(t_s * 1e9))
        for topic, message in messages_for(source, t_s, record, foxglove=True):
            self._log(topic, message, log_ns)
        if source == "world":
            self._log(
                "/scene", {"deletions": [], "entities": [body_entity(self.robot, t_s)]}, log_ns
            )
        elif source == "sonar":
            cones = sonar_entity(
                self.robot, t_s, record.get("ranges_m", []), record.get("valid", [])
            )
            self._log("/scene", {"deletions": [], "entities": [cones]}, log_ns)
