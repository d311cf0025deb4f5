"""Every error of the task language, checked by its exact text: file:line:col and what was expected.

Columns are 1-based. A missing word at the end of a statement points at the last word written
(the one it should follow), the way lark reports the end of input.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from missions import load_mission, parse_mission
from omnilab.errors import SourceError, UsageError
from omnilab.robot import Robot, load_robot

KNOWN = (
    "accel, arc, end, goto, line, move, pause, pose, record, repeat, rotate, sonar, speed, "
    "stopdist, teach, turnaccel, turnrate, wait"
)

# (file text, expected message). The default robot: 0.8 m/s, 1 m/s^2, 120 deg/s, 360 deg/s^2,
# 8 sonars with 5 m range at 343 m/s (round trip 2 * 5 / 343 = 29.15 ms).
CASES = [
    # the issue's own examples
    ("speed 0.3\nwait 1\npause\nline by", "x.task:4:6: expected a number after 'line by'"),
    (
        "pose 0 0 0\nspeed 5",
        "x.task:2:7: speed 5 m/s exceeds the robot's limit 0.8 m/s (limits.max_speed_m_s)",
    ),
    # syntax
    ("line by x 1", "x.task:1:9: expected a number after 'line by', got 'x'"),
    ("line by 1", "x.task:1:9: expected a number after 'line by 1'"),
    ("line by   # no numbers", "x.task:1:6: expected a number after 'line by'"),
    ("line", "x.task:1:1: expected 'by' or 'to' after 'line'"),
    ("line tox 1 2", "x.task:1:6: expected 'by' or 'to' after 'line', got 'tox'"),
    ("line to1 2", "x.task:1:8: expected a space between 'to' and '1'"),
    (
        "rotate 90 deg",
        "x.task:1:11: expected the end of the statement after 'rotate 90', got 'deg'",
    ),
    ("rotate 1x", "x.task:1:8: expected 'to' or a number after 'rotate', got '1x'"),
    ("rotate 1.2.3", "x.task:1:8: expected 'to' or a number after 'rotate', got '1.2.3'"),
    ("sonar", "x.task:1:1: expected one of 'off', 'on', 'period' after 'sonar'"),
    ("sonar on", "x.task:1:7: expected 'all' or a whole number after 'sonar on'"),
    ("sonar on 1.5", "x.task:1:10: expected 'all' or a whole number after 'sonar on', got '1.5'"),
    ("record start", "x.task:1:8: expected a file name after 'record start'"),
    ("record", "x.task:1:1: expected 'start' or 'stop' after 'record'"),
    ("repeat 2.5\nend", "x.task:1:8: expected a whole number after 'repeat', got '2.5'"),
    (
        "arc center 1 0 angle 90 rotatex",
        "x.task:1:25: expected 'rotate' or the end of the statement after "
        "'arc center 1 0 angle 90', got 'rotatex'",
    ),
    ("arc center 1 0 90", "x.task:1:16: expected 'angle' after 'arc center 1 0', got '90'"),
    ("goto 1 2", "x.task:1:8: expected a number after 'goto 1 2'"),
    ("  wait", "x.task:1:3: expected a number after 'wait'"),
    # unknown statements
    ("frobnicate 3", f"x.task:1:1: unknown statement 'frobnicate'; known statements: {KNOWN}"),
    (
        "\n\n  lin to 1 2",
        f"x.task:3:3: unknown statement 'lin' (did you mean 'line'?); known statements: {KNOWN}",
    ),
    (
        "rotateto 90",
        f"x.task:1:1: unknown statement 'rotateto' (did you mean 'rotate'?); known statements: "
        f"{KNOWN}",
    ),
    ("90", f"x.task:1:1: unknown statement '90'; known statements: {KNOWN}"),
    # structure
    (
        "speed 0.3\nrepeat 3\n  line by 1 0\n  repeat 2\n    rotate 90\n  end\n",
        "x.task:2:1: 'repeat 3' has no matching 'end'",
    ),
    ("wait 1\nend", "x.task:2:1: 'end' without a matching 'repeat'"),
    ("repeat 1\nend\nend", "x.task:3:1: 'end' without a matching 'repeat'"),
    ("repeat 0\nend", "x.task:1:8: repeat 0: the count must be at least 1"),
    ("repeat -2\nend", "x.task:1:8: repeat -2: the count must be at least 1"),
    # values against the robot
    ("speed 0", "x.task:1:7: speed 0 m/s must be greater than zero"),
    ("speed -0.2", "x.task:1:7: speed -0.2 m/s must be greater than zero"),
    (
        "accel 2.5",
        "x.task:1:7: accel 2.5 m/s^2 exceeds the robot's limit 1 m/s^2 (limits.max_accel_m_s2)",
    ),
    (
        "turnrate 200",
        "x.task:1:10: turnrate 200 deg/s exceeds the robot's limit 120 deg/s "
        "(limits.max_turn_rate_deg_s)",
    ),
    (
        "turnaccel 400",
        "x.task:1:11: turnaccel 400 deg/s^2 exceeds the robot's limit 360 deg/s^2 "
        "(limits.max_turn_accel_deg_s2)",
    ),
    ("stopdist -1", "x.task:1:10: stopdist -1 m is negative; expected a distance >= 0 m"),
    (
        "stopdist 6",
        "x.task:1:10: stopdist 6 m is beyond the sonar's range 5 m (sonar.max_range_m): "
        "no obstacle could ever be seen that far",
    ),
    ("sonar on 0 8", "x.task:1:12: sonar 8 does not exist: the robot has 8 sonars, 0 to 7"),
    ("sonar off -1", "x.task:1:11: sonar -1 does not exist: the robot has 8 sonars, 0 to 7"),
    ("sonar on 1 2 1", "x.task:1:14: sonar 1 is listed twice"),
    (
        "sonar period 20",
        "x.task:1:14: sonar period 20 ms is shorter than one echo's round trip at full range, "
        "29.2 ms (2 sonar.max_range_m / sonar.speed_of_sound_m_s)",
    ),
    ("sonar period 0", "x.task:1:14: sonar period 0 ms must be greater than zero"),
    ("sonar period 20000", "x.task:1:14: sonar period 20000 ms exceeds the maximum 10000 ms"),
    ("wait -1", "x.task:1:6: wait -1 s is negative; expected seconds >= 0"),
    (
        "arc center 0 0 angle 90",
        "x.task:1:12: arc radius is zero: the centre offset (0, 0) m is the start position itself",
    ),
    (
        "arc center 1 0 angle 0",
        "x.task:1:22: arc angle 0 deg sweeps nothing; expected a non-zero angle",
    ),
    ('record start ""', "x.task:1:14: expected a recording file name, got an empty string"),
    ('teach replay ""', "x.task:1:14: expected a teach file name, got an empty string"),
]


@pytest.mark.parametrize(
    ("text", "message"), CASES, ids=[c[1].split(": ", 1)[1][:40] for c in CASES]
)
def test_error_message(text: str, message: str, robot: Robot) -> None:
    with pytest.raises(SourceError) as info:
        parse_mission(text, "x.task", robot)
    assert info.value.format_message() == message
    assert str(info.value) == message
    assert info.value.source == "x.task"


def test_limits_follow_the_robot_description() -> None:
    """`--set limits.max_speed_m_s=1.2` makes `speed 1` valid and the message name the new limit."""
    fast = load_robot(None, ["limits.max_speed_m_s=1.2"])
    assert parse_mission("speed 1", "x.task", fast).tasks[0].speed_m_s == 1.0  # type: ignore[attr-defined]
    with pytest.raises(SourceError, match=r"exceeds the robot's limit 1\.2 m/s"):
        parse_mission("speed 1.5", "x.task", fast)


def test_file_errors_name_the_file(tmp_path: Path, robot: Robot) -> None:
    missing = tmp_path / "nope.task"
    with pytest.raises(UsageError, match=r"nope\.task: file not found"):
        load_mission(missing, robot)
    broken = tmp_path / "square.task"
    broken.write_text("speed 0.3\nrepeat 4\n  line by 1\nend\n")
    with pytest.raises(SourceError) as info:
        load_mission(broken, robot)
    assert info.value.format_message() == f"{broken}:3:11: expected a number after 'line by 1'"
    binary = tmp_path / "bin.task"
    binary.write_bytes(b"speed \xff\n")
    with pytest.raises(UsageError, match=r"bin\.task: not UTF-8 text"):
        load_mission(binary, robot)
