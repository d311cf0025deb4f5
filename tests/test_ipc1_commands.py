"""The `ipc1/cmd` command set: every refusal, and that a refusal changes nothing.

Requests go the way the queryable sends them: `parse_command` (the Zenoh callback's stage), then
`Controller.submit` and one tick (the scheduler's stage), whose reply is what the operator sees.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from ipc1_harness import Rig

from ipc1_control.bases import Mode
from ipc1_control.commands import CommandError, parse_command, refusal
from omnilab.robot import Robot


def send(rig: Rig, request: Any) -> dict[str, Any]:
    try:
        command = parse_command(request, rig.robot)
    except CommandError as exc:
        return refusal(exc.name, exc.reason)
    replies: list[dict[str, Any]] = []
    rig.c.submit(command, replies.append)
    rig.step()
    assert len(replies) == 1  # exactly one reply per command, at the next tick
    return replies[0]


@pytest.fixture
def rig(robot: Robot) -> Rig:
    r = Rig(robot, sonar_period_s=0.05)
    r.run(0.1)
    return r


def refused(reply: dict[str, Any], *words: str) -> None:
    assert reply["ok"] is False, reply
    for w in words:
        assert w in reply["reason"], reply["reason"]


@pytest.mark.parametrize(
    ("request_", "words"),
    [
        (b"not json", ("not JSON",)),
        ([1, 2], ("JSON object",)),
        ({"jog": "forward"}, ("'cmd'",)),
        ({"cmd": "fly"}, ("unknown command 'fly'", "jog")),
        ({"cmd": "jog"}, ("missing field 'dir'",)),
        ({"cmd": "jog", "dir": "up"}, ("unknown jog direction 'up'",)),
        ({"cmd": "jog", "dir": 3}, ("'dir' must be a string",)),
        ({"cmd": "jog", "dir": "forward", "speed": 1}, ("unexpected field 'speed'",)),
        ({"cmd": "speed", "v": "fast"}, ("'v' must be a number",)),
        ({"cmd": "speed", "v": True}, ("'v' must be a number",)),
        ({"cmd": "speed", "v": 0.0}, ("out of range", "max_speed_m_s")),
        ({"cmd": "speed", "v": 5.0}, ("out of range",)),  # limit 0.8 m/s in default.toml
        ({"cmd": "speed", "v": float("nan")}, ("finite",)),
        ({"cmd": "pose", "x": 1.0, "y": 2.0}, ("missing field 'heading'",)),
        ({"cmd": "pose", "x": 1e9, "y": 0.0, "heading": 0.0}, ("'x' beyond",)),
        ({"cmd": "teach", "action": "forget"}, ("unknown action 'forget'",)),
        ({"cmd": "teach", "action": "save"}, ("missing field 'path'",)),
        ({"cmd": "teach", "action": "list", "path": "x"}, ("takes no 'path'",)),
        ({"cmd": "start"}, ("exactly one of 'file' or 'text'",)),
        ({"cmd": "start", "file": "a", "text": "b"}, ("exactly one",)),
        ({"cmd": "start", "text": "line by 1"}, ("<command>:1:",)),
        ({"cmd": "start", "text": "# nothing\n"}, ("no tasks",)),
        ({"cmd": "start", "file": "/nonexistent/x.task"}, ("file not found",)),
        ({"cmd": "record", "action": "start"}, ("needs a non-empty 'path'",)),
        ({"cmd": "record", "action": "rewind"}, ("unknown action 'rewind'",)),
    ],
)
def test_bad_requests_are_refused_with_a_reason(
    rig: Rig, request_: Any, words: tuple[str, ...]
) -> None:
    before = rig.c.snapshot(0.0)
    refused(send(rig, request_), *words)
    after = rig.c.snapshot(0.0)
    assert after.mode == before.mode and after.jog == before.jog
    assert after.pose == before.pose


def test_mode_refusals(rig: Rig) -> None:
    refused(send(rig, {"cmd": "blackbox"}), "no e-stop since IPC-1 started")
    refused(send(rig, {"cmd": "pause"}), "no mission is running")
    refused(send(rig, {"cmd": "resume"}), "no mission is running")
    refused(send(rig, {"cmd": "abort"}), "no mission is running")
    refused(send(rig, {"cmd": "reset"}), "not in e-stop")
    refused(send(rig, {"cmd": "record", "action": "stop"}), "not available")
    refused(send(rig, {"cmd": "teach", "action": "save", "path": "t.teach"}), "no teach points")

    assert send(rig, {"cmd": "start", "text": "speed 0.3\nline by 1 0\n"})["ok"]
    rig.run(0.5)
    refused(send(rig, {"cmd": "start", "text": "line by 1 0"}), "a mission is running")
    refused(send(rig, {"cmd": "jog", "dir": "left"}), "a mission is running")
    refused(send(rig, {"cmd": "pose", "x": 0, "y": 0, "heading": 0}), "mission is running")
    refused(send(rig, {"cmd": "resume"}), "not paused")
    assert send(rig, {"cmd": "pause"})["ok"]
    refused(send(rig, {"cmd": "pause"}), "paused already")
    assert send(rig, {"cmd": "abort"})["ok"]
    rig.run(1.0)
    assert not rig.c.mission.running

    # Jogging: no mission start, no set pose while it rolls.
    assert send(rig, {"cmd": "jog", "dir": "forward"})["ok"]
    rig.run(0.3)
    refused(send(rig, {"cmd": "start", "text": "line by 1 0"}), "jogging")
    refused(send(rig, {"cmd": "pose", "x": 0, "y": 0, "heading": 0}), "moving")

    assert send(rig, {"cmd": "estop"})["ok"]
    assert rig.c.system.mode is Mode.ESTOP
    box = send(rig, {"cmd": "blackbox"})  # the operator's e-stop kept the servo's last ticks
    assert box["ok"] and box["record"]["reason"] == "operator", box.get("reason")
    assert box["record"]["columns"]["t_s"][-1] == box["record"]["t"]
    refused(send(rig, {"cmd": "jog", "dir": "forward"}), "e-stop is latched", "reset")
    refused(send(rig, {"cmd": "start", "text": "line by 1 0"}), "e-stop is latched")
    assert send(rig, {"cmd": "reset"})["ok"]
    assert rig.c.system.mode is Mode.IDLE


def test_speed_refused_leaves_the_jog_speed_alone_and_a_valid_one_applies(rig: Rig) -> None:
    speed = rig.c.jog.speed_m_s
    refused(send(rig, {"cmd": "speed", "v": 0.9}), "out of range")
    assert rig.c.jog.speed_m_s == speed
    reply = send(rig, {"cmd": "speed", "v": 0.4})
    assert reply["ok"] and reply["speed_m_s"] == 0.4
    assert rig.c.jog.speed_m_s == 0.4


def test_pose_sets_the_odometer_at_rest(rig: Rig) -> None:
    reply = send(rig, {"cmd": "pose", "x": 1.5, "y": -2.0, "heading": 3 * math.pi})
    assert reply["ok"]
    pose = rig.c.system.pose
    assert (pose.x_m, pose.y_m) == (1.5, -2.0)
    assert abs(abs(pose.heading_rad) - math.pi) < 1e-12  # 3 pi wraps to pi


def test_status_returns_the_latest_report(rig: Rig) -> None:
    rig.run(0.2)
    reply = send(rig, {"cmd": "status"})
    assert reply["ok"] and reply["status"]["mode"] == "idle"


def test_teach_points_set_listed_saved_cleared_and_replayed(rig: Rig, tmp_path: Path) -> None:
    # Teach two poses by jogging, then replay them from elsewhere.
    assert send(rig, {"cmd": "teach", "action": "point"})["ok"]  # (0, 0, 0)
    assert send(rig, {"cmd": "jog", "dir": "left"})["ok"]
    rig.run(0.3)
    p = send(rig, {"cmd": "teach", "action": "point"})  # taught while moving
    assert p["ok"] and p["index"] == 1 and p["point"]["y"] > 0.0
    rig.run(2.0)  # deadman: back to rest
    listed = send(rig, {"cmd": "teach", "action": "list"})["points"]
    assert len(listed) == 2
    saved = send(rig, {"cmd": "teach", "action": "save", "path": str(tmp_path / "a.teach")})
    assert saved["ok"] and saved["count"] == 2
    assert send(rig, {"cmd": "teach", "action": "clear"})["cleared"] == 2
    assert send(rig, {"cmd": "teach", "action": "list"})["points"] == []
    loaded = send(rig, {"cmd": "teach", "action": "load", "path": str(tmp_path / "a.teach")})
    assert loaded["ok"] and len(loaded["points"]) == 2

    # Replay from the file: goto the first taught pose, then the second.
    assert send(rig, {"cmd": "start", "text": f"speed 0.3\nteach replay {tmp_path / 'a.teach'}"})[
        "ok"
    ]
    assert rig.run(10.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    rig.run(0.5)
    x, y, _ = rig.truth_xy()
    assert math.hypot(x - listed[1]["x"], y - listed[1]["y"]) < 0.01

    # And from the session's points (teach replay without a file).
    assert send(rig, {"cmd": "start", "text": "teach replay"})["ok"]
    assert rig.run(10.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"


def test_json_nested_too_deeply_is_refused_not_raised():
    # b"[" * 10_000 makes Python's json module raise RecursionError, not ValueError.
    from ipc1_control.commands import CommandError, parse_command
    from omnilab.robot import load_robot

    with pytest.raises(CommandError, match="nested too deeply"):
        parse_command(b"[" * 10_000, load_robot())
