"""`omnilab foxglove` over real processes: a viewer speaking the SDK's protocol sees every
channel of a recording with its schema and live values that match IPC-1's report (issue 13)."""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from integration.harness import Stack, listening

from foxglove_live.view import topics
from omnilab_app.launcher import free_port

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import foxglove_client

pytestmark = pytest.mark.integration


def latest(session: foxglove_client.Session, topic: str) -> Any:
    got = session.messages.get(topic)
    return got[-1][1] if got else None


def scene_ids(session: foxglove_client.Session) -> set[str]:
    return {e["id"] for _, m in session.messages.get("/scene", []) for e in m["entities"]}


@pytest.mark.timeout(120)
def test_a_foxglove_viewer_sees_the_recording_channels_and_the_live_robot(stack: Stack) -> None:
    stack.up()
    port = free_port()
    stack.group.start_omnilab("foxglove", ["foxglove", *stack.sets, "--port", str(port)])
    stack.require(lambda: listening(f"tcp/127.0.0.1:{port}"), 30, "the Foxglove server")
    # At rest, with the odometer moved by a `pose` command: the live odometry, its transform
    # and the report must all say that pose (the same odometer, read at the same rest).
    x, y, heading = 1.25, -0.5, 0.4
    assert stack.client.set_pose(x, y, heading)["ok"]
    stack.require(
        lambda: abs(stack.status().get("pose", {}).get("x", 0.0) - x) < 1e-9, 10, "pose set"
    )
    wanted = ["/odometry", "/tf", "/report", "/truth", "/scene", "/world", "/sonar", "/wheels"]

    def enough(s: foxglove_client.Session) -> bool:
        odo = latest(s, "/odometry")
        return (
            all(s.messages.get(t) for t in wanted)
            and odo is not None
            and abs(odo["x"] - x) < 1e-9
            and {"world", "robot", "sonar"} <= scene_ids(s)
        )

    url = f"ws://127.0.0.1:{port}"
    s = foxglove_client.watch(url, wanted, enough, timeout_s=20.0)
    assert s.subprotocol == foxglove_client.SUBPROTOCOL
    assert s.server_info.get("op") == "serverInfo"
    # Every channel of a recording, with the recording's schema, JSON-encoded.
    expected = topics()
    assert set(s.channels) == set(expected), set(s.channels) ^ set(expected)
    for topic, schema in expected.items():
        ch = s.channels[topic]
        assert (ch["encoding"], ch["schemaEncoding"]) == ("json", "jsonschema"), ch
        assert ch["schemaName"] == schema["title"] and json.loads(ch["schema"]) == schema
    assert enough(s), {t: len(v) for t, v in s.messages.items()}
    odo = latest(s, "/odometry")
    assert (odo["x"], odo["y"]) == pytest.approx((x, y), abs=1e-9)
    assert odo["heading"] == pytest.approx(heading, abs=1e-9)
    base = [m for _, m in s.messages["/tf"] if m["child_frame_id"] == "base_link"][-1]
    assert (base["translation"]["x"], base["translation"]["y"]) == pytest.approx((x, y), abs=1e-9)
    # rotation about +z by the heading: (0, 0, sin(h/2), cos(h/2))
    assert base["rotation"]["z"] == pytest.approx(math.sin(heading / 2), abs=1e-9)
    assert base["rotation"]["w"] == pytest.approx(math.cos(heading / 2), abs=1e-9)
    report = latest(s, "/report")
    assert (report["pose"]["x"], report["pose"]["y"]) == pytest.approx((x, y), abs=1e-9)
    # The world's truth is not moved by `pose`: the viewer's /truth is the world's own.
    truth = latest(s, "/truth")
    now = stack.truth.now
    assert (truth["x"], truth["y"]) == pytest.approx((now.x, now.y), abs=1e-6)
    # One cone per transducer of the robot description; the sonar scan has as many ranges.
    cones = [e for _, m in s.messages["/scene"] for e in m["entities"] if e["id"] == "sonar"][-1]
    n = len(stack.robot.sonar.transducer)
    assert len(cones["lines"]) == n and len(latest(s, "/sonar")["ranges_m"]) == n
    assert len(latest(s, "/wheels")["position_rad"]) == 3


@pytest.mark.timeout(120)
def test_an_estop_reaches_the_viewer_as_an_event_and_an_error_log(stack: Stack) -> None:
    stack.up(roles=("sim", "ipc1"))
    port = free_port()
    stack.group.start_omnilab("foxglove", ["foxglove", *stack.sets, "--port", str(port)])
    stack.require(lambda: listening(f"tcp/127.0.0.1:{port}"), 30, "the Foxglove server")
    url = f"ws://127.0.0.1:{port}"
    started = time.monotonic()

    def fire() -> None:
        time.sleep(1.0)  # the viewer has subscribed by then
        stack.client.estop()

    threading.Thread(target=fire, daemon=True).start()

    def seen(s: foxglove_client.Session) -> bool:
        return any(m["kind"] == "estop" for _, m in s.messages.get("/events", [])) and any(
            m["message"].startswith("estop") for _, m in s.messages.get("/log", [])
        )

    s = foxglove_client.watch(url, ["/events", "/log"], seen, timeout_s=15.0)
    assert seen(s), s.messages
    event = next(m for _, m in s.messages["/events"] if m["kind"] == "estop")
    assert event["t"] >= started - 1.0  # IPC-1's clock, CLOCK_MONOTONIC as here
    logs = [m for _, m in s.messages.get("/log", []) if m["message"].startswith("estop")]
    assert logs and logs[-1]["level"] == 4  # foxglove.Log ERROR
    assert stack.client.reset()["ok"]
