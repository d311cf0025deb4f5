"""Every statement of the task language parses to the right typed task, in SI units and radians."""

from __future__ import annotations

import math

import pytest

from missions import Mission, Repeat, Task, parse_mission
from missions import builtin as b
from omnilab.geometry import Pose2D
from omnilab.robot import Robot


def one(text: str, robot: Robot) -> Task:
    mission = parse_mission(text, "t.task", robot)
    assert len(mission.tasks) == 1, mission.tasks
    return mission.tasks[0]


# (statement, expected task) with the degree -> radian conversions written out.
FORMS = [
    ("speed 0.5", b.SetSpeed(0.5)),
    ("accel 0.75", b.SetAccel(0.75)),
    ("turnrate 90", b.SetTurnRate(math.pi / 2)),
    ("turnaccel 180", b.SetTurnAccel(math.pi)),
    ("stopdist 0.4", b.SetStopDistance(0.4)),
    ("pose 1 -2 90", b.SetPose(Pose2D(1.0, -2.0, math.pi / 2))),
    ("pose 0 0 270", b.SetPose(Pose2D(0.0, 0.0, -math.pi / 2))),  # headings wrap to (-pi, pi]
    ("line to 1.5 -2", b.LineTo(1.5, -2.0)),
    ("line by -1 0.25", b.LineBy(-1.0, 0.25)),
    ("move 0.5 -0.2", b.Move(0.5, -0.2)),
    ("rotate -45", b.Rotate(-math.pi / 4)),
    ("rotate 720", b.Rotate(4 * math.pi)),  # a relative rotation keeps whole turns
    ("rotate to 180", b.RotateTo(math.pi)),
    ("rotate to -90", b.RotateTo(-math.pi / 2)),
    ("goto 2 1 45", b.GoTo(2.0, 1.0, math.pi / 4)),
    ("arc center 0 1 angle 90", b.Arc(0.0, 1.0, math.pi / 2, rotate=False)),
    ("arc center -0.5 0 angle -180 rotate", b.Arc(-0.5, 0.0, -math.pi, rotate=True)),
    ("teach replay", b.TeachReplay(None)),
    ("teach replay taught.jsonl", b.TeachReplay("taught.jsonl")),
    ('teach replay "my points.jsonl"', b.TeachReplay("my points.jsonl")),
    ("wait 2.5", b.Wait(2.5)),
    ("wait 0", b.Wait(0.0)),
    ("pause", b.Pause()),
    ("sonar on all", b.SonarSwitch(True, tuple(range(8)))),
    ("sonar on 0 1 2", b.SonarSwitch(True, (0, 1, 2))),
    ("sonar off 3", b.SonarSwitch(False, (3,))),
    ("sonar off all", b.SonarSwitch(False, tuple(range(8)))),
    ("sonar period 150", b.SonarPeriod(0.150)),
    ("record start runs/a.mcap", b.RecordStart("runs/a.mcap")),
    ("record stop", b.RecordStop()),
    ("speed 1e-1", b.SetSpeed(0.1)),
    ("line by .5 +2.", b.LineBy(0.5, 2.0)),
]


@pytest.mark.parametrize(("text", "expected"), FORMS, ids=[f[0] for f in FORMS])
def test_every_form_parses_to_its_typed_task(text: str, expected: Task, robot: Robot) -> None:
    task = one(text, robot)
    assert type(task) is type(expected)
    for field in expected.__dataclass_fields__:
        if field in ("type_name", "source", "line", "column", "statement"):
            continue
        want, got = getattr(expected, field), getattr(task, field)
        if isinstance(want, float):
            assert got == pytest.approx(want, abs=1e-12), field
        elif isinstance(want, Pose2D):
            assert (got.x_m, got.y_m) == (want.x_m, want.y_m)
            assert got.heading_rad == pytest.approx(want.heading_rad, abs=1e-12)
        else:
            assert got == want, field
    assert task.statement == text
    assert (task.source, task.line, task.column) == ("t.task", 1, 1)


def test_location_type_and_statement_are_recorded(robot: Robot) -> None:
    text = "# header\n\n    speed 0.3   # cruise\n\tline to 1 2\n"
    mission = parse_mission(text, "m.task", robot)
    speed, line = mission.tasks
    assert (speed.line, speed.column, speed.statement, speed.type_name) == (
        3,
        5,
        "speed 0.3",
        "speed",
    )
    assert (line.line, line.column, line.type_name) == (4, 2, "line_to")
    assert speed.where == "m.task:3:5"


def test_comments_and_blank_lines_are_nothing(robot: Robot) -> None:
    text = "\n# only a comment\n   \n\t# indented comment\nwait 1 # trailing\n\n"
    mission = parse_mission(text, "c.task", robot)
    assert [type(t) for t in mission.tasks] == [b.Wait]
    assert parse_mission("", "e.task", robot).tasks == ()
    # '#' inside a quoted path is part of the path, not a comment.
    assert one('record start "run#1.mcap"  # note', robot) == b.RecordStart(
        "run#1.mcap",
        type_name="record",
        source="t.task",
        line=1,
        column=1,
        statement='record start "run#1.mcap"',
    )


def test_repeat_blocks_nest_and_unroll(robot: Robot) -> None:
    text = "\n".join(
        [
            "speed 0.2",
            "repeat 2",
            "  line by 1 0",
            "  repeat 3",
            "    rotate 10",
            "  end",
            "end",
            "wait 1",
        ]
    )
    mission = parse_mission(text, "r.task", robot)
    assert isinstance(mission, Mission)
    _speed, outer, _wait = mission.tasks
    assert isinstance(outer, Repeat)
    assert (outer.count, outer.line, outer.end_line) == (2, 2, 7)
    line, inner = outer.body
    assert isinstance(line, b.LineBy)
    assert isinstance(inner, Repeat) and (inner.count, inner.line, inner.end_line) == (3, 4, 6)
    assert [type(t) for t in inner.body] == [b.Rotate]
    # Unrolled: speed, then 2 x (line + 3 rotates), then wait = 1 + 2 * 4 + 1 tasks.
    flat = mission.expand()
    assert len(flat) == 10
    assert [type(t).__name__ for t in flat[:6]] == [
        "SetSpeed",
        "LineBy",
        "Rotate",
        "Rotate",
        "Rotate",
        "LineBy",
    ]
    labels = [s.label for s in mission.steps()]
    assert labels == [
        "",
        "1/2",
        "1/2 1/3",
        "1/2 2/3",
        "1/2 3/3",
        "2/2",
        "2/2 1/3",
        "2/2 2/3",
        "2/2 3/3",
        "",
    ]
    # walk() visits each written task once, blocks included.
    assert len(list(mission.walk())) == 6


def test_keywords_need_whole_words_and_numbers_whole_tokens(robot: Robot) -> None:
    # 'rotate to' must not be read as 'rotate' with a number 'to'; 'rotateto' is not a statement.
    assert isinstance(one("rotate to 90", robot), b.RotateTo)
    assert isinstance(one("rotate 90", robot), b.Rotate)
    with pytest.raises(Exception, match="unknown statement 'rotateto'"):
        one("rotateto 90", robot)
