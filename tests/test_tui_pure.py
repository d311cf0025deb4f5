"""The console's pure parts, without Textual: state model, braille map, panel wording, parsing."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnilab.robot import Robot
from tui import mapview, panels
from tui.mapview import BRAILLE_BASE, BrailleCanvas, Scene, View
from tui.screens import parse_pose, task_files, task_summary
from tui.state import (
    STALE_AFTER_S,
    TRAIL_MIN_STEP_M,
    ConsoleState,
    ProcessInfo,
    format_event,
    host_state,
)

# -- braille canvas ---------------------------------------------------------------------------


def test_braille_dots_follow_the_unicode_layout() -> None:
    # Unicode braille: dots 1-2-3 down the left column are bits 0-2, dots 4-5-6 down the right
    # are bits 3-5, the bottom row is dot 7 (left, bit 6) and dot 8 (right, bit 7).
    cv = BrailleCanvas(2, 1)
    cv.dot(0, 0, "wall")  # dot 1
    cv.dot(3, 3, "wall")  # second cell, dot 8
    assert cv.text_rows() == [chr(BRAILLE_BASE + 0x01) + chr(BRAILLE_BASE + 0x80)]
    full = BrailleCanvas(1, 1)
    for px in range(2):
        for py in range(4):
            full.dot(px, py, "wall")
    assert full.text_rows() == ["\u28ff"]


def test_dots_outside_the_canvas_are_ignored() -> None:
    cv = BrailleCanvas(1, 1)
    cv.dot(-1, 0, "wall")
    cv.dot(2, 0, "wall")
    cv.dot(0, 4, "wall")
    assert cv.text_rows() == [" "]


def test_a_cell_takes_the_colour_of_its_highest_layer() -> None:
    cv = BrailleCanvas(1, 1)
    cv.dot(0, 0, "robot")
    cv.dot(1, 1, "wall")  # drawn later but lower priority
    assert cv.chars()[0][0][1] == mapview.STYLES["robot"][1]


coord = st.floats(-20.0, 60.0, allow_nan=False)


@given(
    st.lists(st.tuples(coord, coord, coord, coord, st.sampled_from([0, 1, 2])), max_size=6),
    st.lists(st.tuples(coord, coord), max_size=8),
    st.sampled_from(sorted(mapview.STYLES)),
)
@settings(max_examples=200, deadline=None)
def test_lines_light_the_pixels_a_dot_by_dot_drawing_would(
    lines: list[tuple[float, float, float, float, int]],
    trail: list[tuple[float, float]],
    layer: str,
) -> None:
    # The canvas rasterises in bulk; the definition it must match: a line from (x0, y0) to
    # (x1, y1) is steps + 1 samples (steps = the longer side in whole pixels, plus one) at
    # round(x0 + (x1 - x0) * i / steps), round half to even like Python's round, `dash` on and
    # `dash` off; a dot outside the 40 x 32 pixel canvas is not drawn; dots are OR-ed.
    cv = BrailleCanvas(20, 8)
    expected = [[0] * 20 for _ in range(8)]

    def dot_by_dot(x0: float, y0: float, x1: float, y1: float, dash: int) -> None:
        steps = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        for i in range(steps + 1):
            if dash and (i // dash) % 2:
                continue
            px, py = round(x0 + (x1 - x0) * (i / steps)), round(y0 + (y1 - y0) * (i / steps))
            if 0 <= px < 40 and 0 <= py < 32:
                expected[py // 4][px // 2] |= mapview._DOT[py % 4][px % 2]

    for x0, y0, x1, y1, dash in lines:
        cv.line(x0, y0, x1, y1, layer, dash)
        dot_by_dot(x0, y0, x1, y1, dash)
    xs, ys = [p[0] for p in trail], [p[1] for p in trail]
    cv.polyline(np.array(xs), np.array(ys), layer)  # the same as a line per neighbours
    for (x0, y0), (x1, y1) in itertools.pairwise(trail):
        dot_by_dot(x0, y0, x1, y1, 0)
    assert cv.mask.tolist() == expected
    style = mapview.STYLES[layer][1]
    assert [[st_ for _, st_ in row] for row in cv.chars()] == [
        [style if m else "" for m in row] for row in expected
    ]


# -- world to pixels --------------------------------------------------------------------------


def test_world_axes_map_to_right_and_up() -> None:
    cv = BrailleCanvas(20, 10)  # 40 x 40 pixels
    view = View(0.0, 0.0, 0.1)
    assert mapview.to_px(view, cv, 0.0, 0.0) == (20.0, 20.0)
    assert mapview.to_px(view, cv, 1.0, 0.0) == (30.0, 20.0)  # +x: 10 px right
    assert mapview.to_px(view, cv, 0.0, 1.0) == (20.0, 10.0)  # +y: 10 px up (rows go down)


def test_a_wall_lands_on_the_cells_it_crosses() -> None:
    # Wall y = 0 from x = -1 to 1 m at 0.1 m/px on a 40 x 40 px canvas: pixel row 20 (cell row 5,
    # top dot row), columns 10..30 (cells 5..15).
    wall = {"kind": "wall", "a_m": [-1.0, 0.0], "b_m": [1.0, 0.0]}
    cv = mapview.render(Scene(shapes=[wall]), View(0.0, 0.0, 0.1), 20, 10)
    rows = cv.text_rows()
    for r, row in enumerate(rows):
        lit = [c for c, ch in enumerate(row) if ch != " "]
        if r == 5:
            assert lit == list(range(5, 16))
            assert all(ord(row[c]) - BRAILLE_BASE in (0x01, 0x08, 0x09) for c in lit)
        else:
            assert lit == []


def test_a_box_is_drawn_turned_by_its_angle() -> None:
    # A 2 m x 0.2 m box turned 90 deg is a vertical bar: it covers x = -0.1..0.1, y = -1..1.
    box = {"kind": "box", "center_m": [0.0, 0.0], "size_m": [2.0, 0.2], "angle_deg": 90.0}
    cv = mapview.render(Scene(shapes=[box]), View(0.0, 0.0, 0.1), 20, 10)
    cols = {c for row in cv.text_rows() for c, ch in enumerate(row) if ch != " "}
    # x = -0.1..0.1 m is pixel columns 19..21: cells 9 and 10 only
    assert cols == {9, 10}


def test_sonar_valid_beam_stops_at_the_echo_and_invalid_beam_runs_to_max_range() -> None:
    # Robot at the origin facing +x; transducer 0 on the centre looking +x with a 1 m echo,
    # transducer 1 looking -x (pi) with no echo: a dashed red beam to max range 1.5 m.
    scene = Scene(
        true_pose=(0.0, 0.0, 0.0),
        robot_radius_m=0.05,
        transducers=[(0.0, 0.0, 0.0), (0.0, 0.0, math.pi)],
        sonar=[(1.0, True), (None, False)],
        max_range_m=1.5,
    )
    cv = mapview.render(scene, View(0.0, 0.0, 0.05), 40, 10)  # 80 x 40 px, 0.05 m/px
    green, red = mapview.STYLES["sonar_valid"][1], mapview.STYLES["sonar_invalid"][1]
    row = cv.chars()[5]  # pixel row 20 is cell row 5
    green_cols = [c for c, (_, st) in enumerate(row) if st == green]
    red_cols = [c for c, (_, st) in enumerate(row) if st == red]
    # the echo at +1 m is pixel 40 + 20 = 60, cell 30; max range -1.5 m is pixel 10, cell 5
    assert max(green_cols) == 30
    assert min(red_cols) == 5
    # solid: both top dots (0x01 | 0x08) of every cell on the beam; dashed: only every other dot
    assert all(cv.mask[5][c] & 0x09 == 0x09 for c in green_cols[1:-1])
    assert all(cv.mask[5][c] & 0x09 in (0x01, 0x08) for c in red_cols[:-3])


def test_robot_heading_line_points_where_it_faces() -> None:
    # Facing +y: the heading stroke rises above the centre, nothing of the robot below -r.
    scene = Scene(true_pose=(0.0, 0.0, math.pi / 2), robot_radius_m=0.2)
    cv = mapview.render(scene, View(0.0, 0.0, 0.02), 40, 20)  # 80 x 80 px, centre (40, 40)
    robot = mapview.STYLES["robot"][1]
    lit_rows = [r for r, row in enumerate(cv.chars()) if any(st == robot for _, st in row)]
    # radius 10 px, heading stroke to 1.4 r = 14 px up: pixel rows 26..50 -> cells 6..12
    assert min(lit_rows) == 26 // 4
    assert max(lit_rows) == 50 // 4


def test_fit_view_shows_the_whole_world() -> None:
    view = mapview.fit_view([-4.0, -2.0, 4.0, 2.0], 40, 20)  # 80 x 80 px
    assert view.center_x_m == 0.0 and view.center_y_m == 0.0
    # the wider side (8 m over 80 px) sets the scale, with 5 % margin
    assert view.m_per_px == pytest.approx(0.1 * 1.05)


# -- state --------------------------------------------------------------------------------------


def test_missing_and_late_status_says_no_data() -> None:
    s = ConsoleState()
    assert s.mode_text(0.0) == "IPC-1 no data yet"
    s.on_ipc1_status({"mode": "paused", "mode_reason": "obstacle ahead"}, 10.0)
    assert s.mode_text(10.5) == "paused (obstacle ahead)"
    late = s.mode_text(10.0 + STALE_AFTER_S + 0.1)
    assert late.startswith("IPC-1 no data since ")


def test_pose_difference_wraps_the_heading() -> None:
    s = ConsoleState()
    s.on_ipc1_status({"pose": {"x": 1.0, "y": 2.0, "heading": 3.1}}, 0.0)
    s.on_truth({"x": 0.9, "y": 2.05, "heading": -3.1}, 0.0)
    dx, dy, dh = s.pose_error()  # type: ignore[misc]
    assert (dx, dy) == pytest.approx((0.1, -0.05))
    assert dh == pytest.approx(6.2 - 2 * math.pi)  # 3.1 - (-3.1) is -0.083 rad, not 6.2


def test_trails_skip_points_closer_than_the_step() -> None:
    s = ConsoleState()
    for i in range(10):  # x = 0, 0.6, 1.2, ... 5.4 steps: kept 0, 1.2, 2.4, 3.6, 4.8
        s.on_truth({"x": i * TRAIL_MIN_STEP_M * 0.6, "y": 0.0, "heading": 0.0}, float(i))
    assert len(s.truth_trail) == 5


def test_bad_payload_fields_are_ignored_not_fatal() -> None:
    s = ConsoleState()
    s.on_ipc1_status({"pose": {"x": "a", "y": None}, "sonar": "nope", "wheels": 3}, 0.0)
    assert s.odo_pose() is None
    for fn in (panels.status_panel, panels.link_panel):
        fn(s, 0.0)  # renders without raising


def test_lost_and_returning_process_is_logged() -> None:
    s = ConsoleState()
    s.on_alive("ipc1", True)
    s.on_alive("ipc1", False)
    s.on_alive("ipc1", True)
    assert [e.split(" ", 1)[1] for e in s.events] == [
        "ipc1 LOST (liveliness token gone)",
        "ipc1 is back",
    ]


def test_events_read_as_one_line() -> None:
    line = format_event({"event": "estop", "t": 1.0, "wheel": "w2", "message": "overcurrent"})
    assert line == "estop: overcurrent, wheel w2"
    assert format_event({"event": "mission_done", "t": 3.0}) == "mission_done"


def test_an_estop_in_the_log_says_where_its_flight_record_is() -> None:
    s = ConsoleState()
    s.on_event({"event": "estop", "t": 1.0, "wheel": "w2", "message": "overcurrent"})
    s.on_event({"event": "reset", "t": 2.0})
    lines = [line.split(" ", 1)[1] for line in s.events]  # without the time stamp
    assert lines == [
        "estop: overcurrent, wheel w2",
        "  the servo's last 2 s before it: omnilab blackbox -o DIR",
        "reset",
    ]


def test_sonar_panel_shows_valid_ranges_and_no_echo(robot: Robot) -> None:
    s = ConsoleState()
    sonar = [{"range_m": 2.5, "valid": True}, {"range_m": None, "valid": False}]
    s.on_ipc1_status({"sonar": sonar}, 0.0)
    lines = panels.sonar_panel(s, 0.0, robot, width=10).plain.splitlines()
    # 2.5 m of 5 m max range is half the bar
    assert lines[0].endswith("█████·····  2.50 m")
    assert lines[1].endswith("░░░░░░░░░░ no echo")
    assert lines[2].endswith("no data")


def test_a_refused_command_shows_its_reason() -> None:
    s = ConsoleState()
    s.on_ipc1_status({"mode": "estop"}, 0.0)
    s.last_reply = "refused jog: emergency stop latched; reset first"
    text = panels.status_panel(s, 0.0).plain
    assert "E-STOP" in text
    assert "refused jog: emergency stop latched; reset first" in text


# -- parsing ------------------------------------------------------------------------------------


def test_pose_text_is_metres_and_degrees() -> None:
    p = parse_pose("1.5, -2 90")
    assert (p.x_m, p.y_m, p.heading_rad) == pytest.approx((1.5, -2.0, math.pi / 2))
    with pytest.raises(ValueError, match="three numbers"):
        parse_pose("1 2")
    with pytest.raises(ValueError, match="not numbers"):
        parse_pose("1 two 3")


def test_task_files_are_listed_once(tmp_path: Path) -> None:
    (tmp_path / "a.task").write_text("wait 1\n")
    (tmp_path / "b.txt").write_text("")
    assert task_files([tmp_path, tmp_path, tmp_path / "missing"]) == [tmp_path / "a.task"]


def test_link_panel_counts_broken_frames_and_shows_the_profile_ipc2_applies() -> None:
    s = ConsoleState()
    stats = {"frames_good": 40, "crc_errors": 7, "framing_errors": 30, "resyncs": 37, "gaps": 1}
    s.on_ipc1_status({"link": {"up": True, "state": "degraded", "stats": stats}}, 0.0)
    # IPC-2's status carries the profile it received and its injector's counters
    link2 = {"profile": "up:drop=0.5,seed=3", "faults": {"chunks_dropped": 9, "bytes_dropped": 90}}
    s.on_ipc2_status({"rate_hz": [8.0], "link": link2}, 0.0)
    lines = panels.link_panel(s, 0.0).plain.splitlines()
    assert lines[1].split() == ["frames", "40", "gaps", "1", "lost", "-"]
    assert lines[2].split() == ["crc", "7", "framing", "30", "resync", "37"]
    # whole chunks dropped: their byte count is not repeated
    assert lines[3] == "Faults up:drop=0.5,seed=3  IPC-2 tx: 9 chunks dropped"


def test_fault_line_says_none_or_unknown() -> None:
    assert panels.faults_text({"profile": "", "faults": {"chunks_dropped": 0}}) == " none"
    assert panels.faults_text(None) == " ? (no IPC-2 status)"
    flipped = {"profile": "up:ber=0.001", "faults": {"bits_flipped": 12, "bytes_dropped": 0}}
    assert panels.faults_text(flipped) == " up:ber=0.001  IPC-2 tx: 12 bits flipped"


def test_a_task_file_is_summarised_by_its_first_comment(tmp_path: Path) -> None:
    described = tmp_path / "a.task"
    described.write_text("\n# Drive a square.\n# More words.\nspeed 0.3\n")
    bare = tmp_path / "b.task"
    bare.write_text("speed 0.3\n# a comment after a command is not a description\n")
    long = tmp_path / "c.task"
    long.write_text("# " + "x" * 80 + "\n")
    assert task_summary(described) == "Drive a square."
    assert task_summary(bare) == ""
    assert task_summary(long, width=10) == "x" * 9 + "…"
    assert task_summary(tmp_path / "missing.task") == ""


# -- host states (omnilab up's hosts panel) ------------------------------------------------------


def proc(**kw: object) -> ProcessInfo:
    base: dict[str, object] = {"running": True, "pid": 7, "started_s": 100.0, "timeout_s": 20.0}
    base.update(kw)
    return ProcessInfo("ipc2", **base)  # type: ignore[arg-type]


def test_a_host_is_starting_until_its_token_then_up_then_late_past_the_timeout() -> None:
    assert host_state(proc(), None, 103.0) == ("starting", "3 s")
    assert host_state(proc(up_after_s=1.5), True, 103.0) == (
        "up",
        "pid 7, seen up 1.5 s after start",
    )
    # 20 s timeout, started at t = 100 s: at 121 s it is one second over
    kind, detail = host_state(proc(), False, 121.0)
    assert kind == "late" and "over the 20 s timeout" in detail


def test_an_exit_before_coming_up_is_failed_after_it_down_both_with_the_last_log_line() -> None:
    tail = "Traceback (most recent call last):\nValueError: bad robot\n\n"
    dead = proc(running=False, exit_code=2, log_tail=tail)
    assert host_state(dead, None, 104.0) == (
        "failed",
        "exit code 2 after 4 s: ValueError: bad robot",
    )
    dead.came_up = True
    assert host_state(dead, False, 104.0) == ("down", "exit code 2: ValueError: bad robot")


def test_a_host_that_came_up_and_lost_its_token_while_running_is_lost() -> None:
    assert host_state(proc(came_up=True), False, 110.0)[0] == "lost"


def test_without_omnilab_up_only_the_tokens_are_known() -> None:
    assert host_state(None, None, 0.0)[0] == "not seen"
    assert host_state(None, True, 0.0)[0] == "up"
    assert host_state(None, False, 0.0)[0] == "lost"
    # under omnilab up, a child not launched yet (the console comes first) is starting
    assert host_state(None, None, 0.0, supervised=True) == ("starting", "being launched")
    lines = panels.hosts_panel(ConsoleState(), 0.0).plain.splitlines()
    assert [line.split()[0] for line in lines] == ["world", "IPC-2", "IPC-1"]


def test_the_viewers_servers_line_up_with_the_hosts() -> None:
    # `omnilab up --foxglove --ros2`: five children; each line's state starts in one column.
    s = ConsoleState()
    for name in ("world", "ipc2", "ipc1", "foxglove", "ros2"):
        s.processes[name] = ProcessInfo(name, running=True, pid=1, started_s=0.0)
        s.on_alive(name, True)
    lines = panels.hosts_panel(s, 5.0).plain.splitlines()
    assert [line.split()[0] for line in lines] == ["world", "IPC-2", "IPC-1", "foxglove", "ros2"]
    assert len({line.index(" up ") for line in lines}) == 1, lines


def test_a_report_that_does_not_read_is_counted_logged_once_and_dropped() -> None:
    s = ConsoleState()
    s.on_ipc1_status({"mode": "jog", "pose": {"x": 1.0, "y": 2.0, "heading": 0.0}}, 0.0)
    for _ in range(3):
        s.on_ipc1_status({"mode": "jog", "pose": {"x": "one"}}, 0.1)
    assert s.bad_reports == 3
    assert [e.split(" ", 1)[1] for e in s.events] == [
        "IPC-1 report dropped: ipc1/status: key 'pose.x': expected a number, got string 'one'"
    ]
    assert s.odo_pose() == (1.0, 2.0, 0.0)  # the last good report stands, and goes stale
