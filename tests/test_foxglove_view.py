"""The live view's pure part: which sources a viewer's subscriptions need, the messages a
record becomes, the sonar cones' geometry (foxglove_live/view.py)."""

from __future__ import annotations

import math
from typing import Any

from foxglove_live.view import Demand, LiveView, cone_points, sources_for, topics
from omnilab.recording import CHANNELS, FOXGLOVE_CHANNELS
from omnilab.robot import Robot


def test_every_live_topic_is_a_recording_topic_with_its_schema() -> None:
    recorded = {s.topic: s.schema for s in CHANNELS.values()}
    recorded.update({t: s.schema for t, s in FOXGLOVE_CHANNELS.items()})
    live = topics()
    assert live and all(recorded[t] is schema for t, schema in live.items())


def test_demand_asks_for_the_sources_of_subscribed_topics_and_drops_them_after_the_last() -> None:
    changes: list[frozenset[str]] = []
    demand = Demand(changes.append)
    demand.subscribe(1, "/tf")  # fed by every pose source
    assert demand.sources == {"truth", "odometry", "plan"}
    demand.subscribe(2, "/tf")
    demand.subscribe(2, "/scene")  # the world's geometry and the live cones
    assert demand.sources == {"truth", "odometry", "plan", "world", "sonar"}
    demand.unsubscribe(1, "/tf")  # client 2 still wants it
    assert "odometry" in demand.sources
    demand.unsubscribe(2, "/tf")
    demand.unsubscribe(2, "/scene")
    assert demand.sources == frozenset() and changes[-1] == frozenset()
    assert len(changes) == 4  # /tf, +/scene, -/tf, -/scene: only real changes are told
    assert sources_for("/report") == {"report"}


def test_a_cone_spans_the_beam_width_at_its_range() -> None:
    # Apex at the transducer; the arc's ends at axis -/+ half width, `range` away from it.
    x, y, axis, half, r = 0.2, -0.1, math.radians(45), math.radians(15), 1.5
    pts = cone_points(x, y, axis, half, r)
    assert pts[0] == pts[-1] and (pts[0]["x"], pts[0]["y"]) == (x, y)
    for p, a in ((pts[1], axis - half), (pts[-2], axis + half)):
        assert math.isclose(p["x"], x + r * math.cos(a)) and math.isclose(
            p["y"], y + r * math.sin(a)
        )
    assert all(math.isclose(math.hypot(p["x"] - x, p["y"] - y), r) for p in pts[1:-1])


def test_a_scan_becomes_the_sonar_message_and_one_cone_per_transducer(robot: Robot) -> None:
    logged: list[tuple[str, Any, int]] = []
    view = LiveView(robot, lambda topic, msg, ns: logged.append((topic, msg, ns)))
    n = len(robot.sonar.transducer)
    ranges = [1.0] + [None] * (n - 1)
    view.record(
        "sonar",
        12.5,
        {"t": 12.5, "scan_id": 3, "ranges_m": ranges, "valid": [True] + [False] * (n - 1)},
    )
    topics_logged = [t for t, _, _ in logged]
    assert topics_logged == ["/sonar", "/scene"]
    assert all(ns == 12_500_000_000 for _, _, ns in logged)  # the record's own time
    cones = logged[1][1]["entities"][0]
    assert cones["frame_id"] == "base_link" and len(cones["lines"]) == n
    first = robot.sonar.transducer[0]
    far = cones["lines"][0]["points"][1]  # an echo: out to its range
    assert math.isclose(math.hypot(far["x"] - first.x_m, far["y"] - first.y_m), 1.0)
    other = robot.sonar.transducer[1]
    far = cones["lines"][1]["points"][1]  # no echo: out to max range
    reach = math.hypot(far["x"] - other.x_m, far["y"] - other.y_m)
    assert math.isclose(reach, robot.sonar.max_range_m)


def _field_exists(schema: dict[str, Any], path: list[str]) -> bool:
    """`path` (field names, [i] indices stripped) leads somewhere in the JSON schema."""
    node = schema
    for name in path:
        props = node.get("properties", {})
        if name in props:
            node = props[name]
            if node.get("type") == "array":
                node = node.get("items", {})
        elif "additionalProperties" in node:
            node = node["additionalProperties"]
        else:
            return False
    return True


def test_the_shipped_layout_uses_only_topics_and_fields_that_exist() -> None:
    # docs/foxglove-layout.json is for the live view and for recordings alike: every topic it
    # names is a live topic (hence a recording's), every plotted field is in that topic's schema,
    # and every serial-line counter it plots is one the line counts (link.endpoint.LinkStats).
    import dataclasses
    import json
    import re
    from pathlib import Path

    from link.endpoint import LinkStats

    layout = json.loads(
        (Path(__file__).parent.parent / "docs" / "foxglove-layout.json").read_text()
    )
    live = topics()
    panels = layout["configById"]
    named: list[str] = []
    for panel in panels.values():
        named += [p["value"] for p in panel.get("paths", [])]
        named += list(panel.get("topics", {}))
        named += [panel[k] for k in ("topicToRender", "topicPath") if k in panel]
    assert named
    counters = {f.name for f in dataclasses.fields(LinkStats)}
    for item in named:
        topic, _, rest = item.partition(".")
        assert topic in live, item
        fields = [re.sub(r"\[\d+\]$", "", f) for f in rest.split(".")] if rest else []
        assert _field_exists(live[topic], fields), item
        if topic == "/link" and fields[:1] == ["stats"]:
            assert fields[1] in counters, item

    # The split tree names only panels that are configured.
    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(layout["layout"])) == set(panels)
