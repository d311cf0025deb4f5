"""A fixed, plausible console state: for snapshot tests, screenshots and `omnilab tui --demo`.

Deterministic on purpose (no clock, no randomness): the robot mid-mission in an 8 m room with a
box and a pillar, odometer 2 cm off the truth, one sonar without echo, a link with some errors.
"""

from __future__ import annotations

import math
from typing import Any

from link.report import (
    Ipc1Report,
    JogReport,
    LinkReport,
    MissionStatus,
    ReportPose,
    ReportTwist,
    SonarReport,
    TaskProgress,
    WheelsReport,
)
from tui.state import ConsoleState, TeachPoint

DEMO_NOW_S = 1000.0  # the monotonic time the demo state is "now"
DEMO_WALL_S = 1_700_000_000.0  # 2023-11-14 22:13:20 UTC, for the event log's stamps


def demo_world() -> dict[str, Any]:
    walls = [
        ("east", [4.05, -4.1], [4.05, 4.1]),
        ("north", [4.1, 4.05], [-4.1, 4.05]),
        ("west", [-4.05, 4.1], [-4.05, -4.1]),
        ("south", [-4.1, -4.05], [4.1, -4.05]),
    ]
    shapes: list[dict[str, Any]] = [
        {"id": i, "kind": "wall", "a_m": a, "b_m": b, "thickness_m": 0.1} for i, a, b in walls
    ]
    shapes.append(
        {"id": "table", "kind": "box", "center_m": [2.0, 1.5], "size_m": [1.2, 0.8], "angle_deg": 0}
    )
    shapes.append({"id": "pillar", "kind": "circle", "center_m": [-2.0, -2.0], "radius_m": 0.3})
    return {
        "name": "demo room",
        "t": 12.3,
        "robot": {"radius_m": 0.2},
        "bounds_m": [-4.1, -4.1, 4.1, 4.1],
        "shapes": shapes,
    }


def demo_state(n_sonar: int = 8) -> ConsoleState:
    s = ConsoleState()
    s.on_world(demo_world())
    # the square mission: travelled (0,0) -> (1,0) -> (1,0.55), now heading +90 deg
    for i in range(0, 101, 5):
        x = i / 100
        s.on_truth({"t": 0, "x": x, "y": 0.004 * x, "heading": 0.0}, DEMO_NOW_S - 5)
        s.on_ipc1_report(Ipc1Report(pose=ReportPose(x, 0.0, 0.0)), DEMO_NOW_S - 5)
    for i in range(0, 56, 5):
        y = i / 100
        s.on_truth({"t": 0, "x": 1.012, "y": y + 0.006, "heading": 1.56}, DEMO_NOW_S - 3)
        s.on_ipc1_report(Ipc1Report(pose=ReportPose(1.0, y, 1.5708)), DEMO_NOW_S - 3)
    s.plan_path = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)]
    s.teach_points = [TeachPoint(-1.0, 1.0, 0.0), TeachPoint(-2.5, 2.5, math.pi / 2)]
    ranges = [3.45, 2.9, None, 4.38, 0.52, 3.6, 3.05, 2.85]
    sonar = tuple(
        SonarReport(range_m=r, valid=r is not None, age_s=0.03)
        for r in (ranges[i % len(ranges)] for i in range(n_sonar))
    )
    report = Ipc1Report(
        t=12.2,
        mode="mission",
        mission=MissionStatus(
            state="running",
            source="examples/square.task",
            task_index=2,
            task_count=8,
            task="move 1 0",
        ),
        task=TaskProgress(
            index=2, label="move 1 0", periods_done=137, periods_total=250, progress=0.548
        ),
        pose=ReportPose(1.0, 0.55, 1.5708),
        velocity_cmd=ReportTwist(0.4, 0.0, 0.0),
        velocity_meas=ReportTwist(0.398, -0.002, 0.001),
        wheels=WheelsReport(
            names=("w1", "w2", "w3"),
            target_rad=(1.0, 2.0, 3.0),
            position_rad=(1.0, 2.0, 3.0),
            velocity_rad_s=(-8.66, 8.66, 0.0),
            duty=(-0.31, 0.30, 0.01),
            current_a=(-0.42, 0.41, 0.02),
            following_error_rad=(0.0012, -0.0009, 0.0001),
        ),
        sonar=sonar,
        link=LinkReport(
            up=True,
            state="up",
            age_s=0.012,
            stats={
                "frames_good": 1523,
                "crc_errors": 3,
                "framing_errors": 1,
                "gaps": 2,
                "lost_frames": 2,
                "resyncs": 3,
                "heartbeat_age_s": 0.041,
                "rtt_s": 0.0031,
            },
        ),
        jog=JogReport(0.2, "stop"),
        executive={"late_p99_s": 3.8e-5, "late_max_s": 6.1e-4, "overruns": 0},
    )
    s.on_ipc1_report(report, DEMO_NOW_S)
    s.on_truth(
        {"t": 12.2, "x": 1.012, "y": 0.556, "heading": 1.5621, "vx": 0, "vy": 0.4, "omega": 0},
        DEMO_NOW_S,
    )
    ipc2_link = {"profile": "up:ber=0.0001", "faults": {"chunks_dropped": 0, "bits_flipped": 41}}
    s.on_ipc2_status(
        {"rate_hz": [11.6] * n_sonar, "stats": {}, "scan_id": 140, "link": ipc2_link}, DEMO_NOW_S
    )
    for name in ("world", "ipc1", "ipc2"):
        s.on_alive(name, True)
    for i, text in enumerate(
        (
            "mission started: square.task",
            "task_done: move 1 0",
            "task_done: rotate 90",
            "link faults up 'ber=1e-4' down 'none': ok",
        )
    ):
        s.log(text, wall_s=DEMO_WALL_S + i)
    s.last_reply = "start: ok"
    return s
