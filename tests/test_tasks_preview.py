"""The mission preview (planning folded through the tasks), teach files, `omnilab check` / `plan`.

Expected durations come from the trapezoid: ramp v/a, cruise D/v - v/a, each rounded up to whole
10 ms periods (missions.planning.trapezoid).
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from missions import parse_mission
from missions.preview import preview
from missions.teach import load_teach_points, save_teach_points
from omnilab.errors import SourceError
from omnilab.geometry import Pose2D
from omnilab.robot import Robot
from omnilab_app.cli import main

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples"


def test_square_preview_durations_and_closure(robot: Robot) -> None:
    result = preview(parse_mission((EXAMPLES / "square.task").read_text(), "sq", robot), robot)
    moves = [i for i in result.items if i.kind == "line"]
    turns = [i for i in result.items if i.kind == "rotate"]
    assert len(moves) == len(turns) == 4
    # 1 m at 0.4 m/s, 0.5 m/s^2: ramp 0.8 s (80 periods) twice, cruise 2.5 - 0.8 = 1.7 s: 3.30 s.
    assert all(i.duration_s == pytest.approx(3.30, abs=1e-9) for i in moves)
    # 90 deg at 60 deg/s, 90 deg/s^2 (default): ramp 0.667 s -> 67 periods, cruise 1.5 - 0.667
    # = 0.833 s -> 84 periods: 2 * 67 + 84 = 218 periods = 2.18 s.
    assert all(i.duration_s == pytest.approx(2.18, abs=1e-9) for i in turns)
    assert result.duration_s == pytest.approx(4 * (3.30 + 2.18), abs=1e-9)
    assert result.distance_m == pytest.approx(4.0)
    assert result.peak_speed_m_s == pytest.approx(0.4)
    end = result.end.pose
    assert (end.x_m, end.y_m) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert math.cos(end.heading_rad) == pytest.approx(1.0)
    # Start times chain: each task starts when the previous one ends.
    assert [i.start_s for i in moves[:2]] == pytest.approx([0.0, 3.30 + 2.18])


def test_settings_move_and_arcs_fold_through_the_context(robot: Robot) -> None:
    text = "\n".join(
        [
            "pose 1 1 90",  # facing +y
            "speed 0.3",
            "move 1 0.5",  # body frame: forward is +y, left is -x -> (0.5, 2)
            "arc center 0 1 angle 90",  # about (0.5, 3), CCW from its bottom: (1.5, 3)
            "arc center 1 0 angle -180 rotate",  # about (2.5, 3), clockwise over its top: (3.5, 3)
            "rotate to 0",
            "goto 0 0 -90",
            "line to 0 0",
            "wait 0.5",
        ]
    )
    result = preview(parse_mission(text, "f.task", robot), robot)
    poses = [i.end_pose for i in result.items]
    assert (poses[2].x_m, poses[2].y_m) == pytest.approx((0.5, 2.0), abs=1e-12)
    assert (poses[3].x_m, poses[3].y_m) == pytest.approx((1.5, 3.0), abs=1e-12)
    assert poses[3].heading_rad == pytest.approx(math.pi / 2)  # translation only
    assert (poses[4].x_m, poses[4].y_m) == pytest.approx((3.5, 3.0), abs=1e-12)
    assert poses[4].heading_rad == pytest.approx(-math.pi / 2)  # 90 deg turned with the -180 sweep
    assert result.items[3].distance_m == pytest.approx(math.pi / 2)  # r = 1, quarter circle
    assert result.items[4].distance_m == pytest.approx(math.pi)  # r = 1, half circle
    # rotate to 0 from -90: +90 deg at the default 45 deg/s, 90 deg/s^2: ramp 0.5 s, cruise 1.5 s,
    # 200 periods, peak exactly 90 / 2.0 s = 45 deg/s.
    assert result.items[5].duration_s == pytest.approx(2.5)
    assert result.items[5].peak_turn_rate_rad_s == pytest.approx(math.radians(45.0))
    assert poses[6].heading_rad == pytest.approx(-math.pi / 2)
    assert result.items[7].duration_s == 0.0  # already there
    assert result.items[8].duration_s == pytest.approx(0.5)
    # The speed setting was in force for every motion.
    assert max(i.peak_speed_m_s for i in result.items) <= 0.3 + 1e-12


def test_teach_files_round_trip_and_replay(tmp_path: Path, robot: Robot) -> None:
    points = [Pose2D(1.0, 0.0, 0.0), Pose2D(1.0, 1.0, math.pi / 2), Pose2D(0.0, 1.0, math.pi)]
    path = save_teach_points(tmp_path / "taught.jsonl", points)
    assert load_teach_points(path) == points
    task = tmp_path / "t.task"
    task.write_text("teach replay taught.jsonl\nteach replay\nteach replay missing.jsonl\n")
    from missions import load_mission

    result = preview(load_mission(task, robot), robot)
    replay, session, missing = result.items
    assert len(replay.plans) == 3
    assert replay.distance_m == pytest.approx(3.0)
    assert (replay.end_pose.x_m, replay.end_pose.y_m) == pytest.approx((0.0, 1.0))
    assert session.note == "skipped in preview (needs taught points)" and not session.plans
    assert missing.note == "skipped in preview (needs taught points)"
    assert [i.line for i in result.skipped] == [2, 3]


def test_bad_teach_file_names_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"x": 0, "y": 0, "heading": 0}\n\n{"x": 1, "y": "a", "heading": 0}\n')
    with pytest.raises(SourceError) as info:
        load_teach_points(bad)
    assert info.value.format_message() == f"{bad}:3:1: key 'y' must be a number (m), got \"a\""
    bad.write_text("# taught\n  {x: 1}\n")
    with pytest.raises(SourceError, match=r"bad\.jsonl:2:4: not a JSON object"):
        load_teach_points(bad)


def test_every_example_passes_check_as_a_real_process(tmp_path: Path) -> None:
    files = sorted(str(p) for p in EXAMPLES.glob("*.task"))
    assert len(files) >= 6
    done = subprocess.run(
        [sys.executable, "-m", "omnilab_app.cli", "check", *files],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    for name in ("square.task", "figure8.task", "arc_rotate.task", "sensors_and_record.task"):
        assert f"{name}: valid" in done.stdout


def test_broken_file_exits_2_with_the_message_on_stderr(tmp_path: Path) -> None:
    broken = tmp_path / "broken.task"
    broken.write_text("speed 0.3\nrepeat 2\n  line by 1 0\n  spin 90\nend\n")
    done = subprocess.run(
        [sys.executable, "-m", "omnilab_app.cli", "check", str(broken)],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.startswith(f"{broken}:4:3: unknown statement 'spin'; known statements: ")
    assert done.stdout == ""


def test_check_in_process(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.task"
    good.write_text("speed 0.5\nline by 1 0\n")
    bad = tmp_path / "bad.task"
    bad.write_text("speed 0.9\n")
    assert main(["check", str(good)]) == 0
    out = capsys.readouterr().out
    # 1 m at 0.5 m/s, 0.5 m/s^2: ramp 1 s (0.25 m) twice, cruise 0.5 m in 1 s: 3 s.
    assert "total: 2 tasks, 3.00 s, 1.000 m, peak 0.500 m/s" in out
    # One bad file among good ones: every file is checked, exit 2, the message on stderr.
    assert main(["check", "-q", str(good), str(bad)]) == 2
    captured = capsys.readouterr()
    assert f"{good}: valid" in captured.out
    assert captured.err == (
        f"{bad}:1:7: speed 0.9 m/s exceeds the robot's limit 0.8 m/s (limits.max_speed_m_s)\n"
    )
    # --set moves the limit, so the same file becomes valid.
    assert main(["check", "-q", str(bad), "--set", "limits.max_speed_m_s=1.0"]) == 0
    assert main(["check", str(tmp_path / "none.task")]) == 2
    assert "none.task: file not found" in capsys.readouterr().err


def test_plan_writes_a_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fig" / "f8.png"
    assert main(["plan", str(EXAMPLES / "figure8.task"), "--plot", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert (width, height) == (15 * 110, 8 * 110)  # figsize 15 x 8 in at 110 dpi
    assert f"wrote {out}" in capsys.readouterr().out
    # A broken file draws nothing and exits 2.
    broken = tmp_path / "b.task"
    broken.write_text("line to 1\n")
    assert main(["plan", str(broken), "--plot", str(tmp_path / "b.png")]) == 2
    assert not (tmp_path / "b.png").exists()
