"""Recordings: channels, schemas and fields as docs/RECORDING.md says; export and plot files.

The recording is synthesized from known trajectories: a 1 m square driven by translation only
(four LinePlans from missions.planning) as /plan, the same poses shifted by a known offset
as /odometry and /truth, reports at 200 ms, sonar scans, link stats and events. Every expected
value below follows from what was written, not from reading the code's output back.
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from missions.planning import LinePlan, MotionLimits
from omnilab.geometry import Pose2D
from omnilab.recording import (
    CHANNELS,
    FOXGLOVE_CHANNELS,
    Recorder,
    channels_of,
    event_record,
    load_recording,
    merge_recordings,
    messages_for,
    pose_record,
    read_recording,
)
from omnilab_app.analysis import export_csv, flatten, plot_recording
from omnilab_app.cli import main

DOCS = Path(__file__).resolve().parent.parent / "docs" / "RECORDING.md"
PERIOD_S = 0.010
T0_S = 1000.0  # a monotonic-clock-like start time
ODO_OFFSET_M = (0.004, -0.003)  # odometry = plan + this (a drift we put in on purpose)
TRUTH_OFFSET_M = (-0.002, 0.001)
N_SONAR = 8


def square_poses() -> list[Pose2D]:
    """Plan poses every 10 ms around a 1 m square, by translation (heading stays 0)."""
    limits = MotionLimits(0.4, 0.5, math.radians(60), math.radians(120))
    corners = [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)]
    pose = Pose2D(0.0, 0.0, 0.0)
    out = [pose]
    for goal in corners:
        plan = LinePlan(pose, goal, 0.0, 0.0, limits, PERIOD_S)
        out += [plan.pose_at(k) for k in range(1, plan.n_periods + 1)]
        pose = plan.end
    return out


class Synth:
    """What a synthetic run wrote, so the tests can compare against it."""

    def __init__(self, path: Path):
        self.path = path
        self.poses = square_poses()
        self.t_end_s = T0_S + (len(self.poses) - 1) * PERIOD_S
        self.n_reports = 0
        self.n_scans = 0
        self.events: list[dict[str, Any]] = []
        rec = Recorder(flush_period_s=0.01)
        rec.start(path)
        rec.write(
            "world",
            T0_S,
            {
                "name": "test",
                "bounds_m": [-1, -1, 2, 2],
                "shapes": [
                    {"id": "w", "kind": "wall", "a_m": [-0.5, -0.5], "b_m": [1.5, -0.5]},
                    {"id": "b", "kind": "box", "center_m": [0.5, 0.5], "size_m": [0.3, 0.2]},
                    {"id": "c", "kind": "circle", "center_m": [1.4, 1.4], "radius_m": 0.1},
                ],
            },
        )
        for k, p in enumerate(self.poses):
            t = T0_S + k * PERIOD_S
            rec.write("plan", t, pose_record(t, p.x_m, p.y_m, p.heading_rad))
            rec.write(
                "odometry",
                t,
                pose_record(t, p.x_m + ODO_OFFSET_M[0], p.y_m + ODO_OFFSET_M[1], p.heading_rad),
            )
            rec.write(
                "truth",
                t,
                pose_record(t, p.x_m + TRUTH_OFFSET_M[0], p.y_m + TRUTH_OFFSET_M[1], p.heading_rad),
            )
            if k % 10 == 0:  # a scan every 100 ms: sensor i sees 0.5 + 0.1 i m, sensor 7 none
                ranges: list[float | None] = [0.5 + 0.1 * i for i in range(N_SONAR - 1)] + [None]
                valid = [True] * (N_SONAR - 1) + [False]
                rec.write("sonar", t, {"scan_id": k // 10, "ranges_m": ranges, "valid": valid})
                self.n_scans += 1
            if k % 20 == 0:  # a report every 200 ms
                rec.write("report", t, self.report(t, k))
                self.n_reports += 1
        for t, event in (
            (T0_S + 1.0, {"event": "pause", "cause": "obstacle", "task_index": 0}),
            (T0_S + 1.5, {"event": "resume", "why": "clear", "task_index": 0}),
            (T0_S + 1.5, {"event": "replan", "task_index": 0}),
            (T0_S + 9.0, {"event": "estop", "reason": "operator", "message": "operator stop"}),
        ):
            record = {**event, "t": t}
            self.events.append(record)
            rec.write("events", t, record)
        assert rec.close(5.0)
        self.recorder = rec

    def report(self, t: float, k: int) -> dict[str, Any]:
        p = self.poses[k]
        target = [0.01 * k, -0.02 * k, 0.01 * k]
        return {
            "t": t,
            "mode": "mission",
            "pose": {"x": p.x_m, "y": p.y_m, "heading": p.heading_rad},
            "wheels": {
                "names": ["w1", "w2", "w3"],
                "target_rad": target,
                "position_rad": [v - 0.001 for v in target],
                "following_error_rad": [0.001] * 3,
            },
            "sonar": [{"range_m": 1.0, "valid": True, "age_s": 0.05}] * N_SONAR,
            "link": {
                "up": True,
                "state": "up",
                "age_s": 0.02,
                "stats": {"frames_good": k, "crc_errors": 0},
            },
        }


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Synth:
    return Synth(tmp_path_factory.mktemp("rec") / "square.mcap")


def test_channels_and_schema_names(synth: Synth) -> None:
    channels = channels_of(synth.path)
    n = len(synth.poses)
    expected = {
        "/plan": ("omnilab.Pose2D", n),
        "/odometry": ("omnilab.Pose2D", n),
        "/truth": ("omnilab.Pose2D", n),
        "/report": ("omnilab.Report", synth.n_reports),
        "/link": ("omnilab.LinkStats", synth.n_reports),  # one per report
        "/sonar": ("omnilab.SonarScan", synth.n_scans),
        "/events": ("omnilab.Event", 4),
        "/world": ("omnilab.World", 1),
        # Foxglove mirrors: one transform per pose of each of the three pose channels.
        "/tf": ("foxglove.FrameTransform", 3 * n),
        "/log": ("foxglove.Log", 4),
        "/scene": ("foxglove.SceneUpdate", 1),
    }
    assert channels == expected
    assert synth.recorder.dropped == 0 and synth.recorder.failed == 0


def test_pose_channels_have_exactly_t_x_y_heading(synth: Synth) -> None:
    data = load_recording(synth.path)
    for topic, (ox, oy) in (
        ("/plan", (0.0, 0.0)),
        ("/odometry", ODO_OFFSET_M),
        ("/truth", TRUTH_OFFSET_M),
    ):
        msgs = data[topic]
        assert all(set(m) == {"t", "x", "y", "heading"} for m in msgs)
        for k in (0, len(msgs) // 3, len(msgs) - 1):
            p = synth.poses[k]
            assert msgs[k]["t"] == pytest.approx(T0_S + k * PERIOD_S, abs=1e-9)
            assert msgs[k]["x"] == pytest.approx(p.x_m + ox, abs=1e-12)
            assert msgs[k]["y"] == pytest.approx(p.y_m + oy, abs=1e-12)
    # The square closes: the last plan pose is the origin.
    assert data["/plan"][-1]["x"] == pytest.approx(0.0, abs=1e-9)
    assert data["/plan"][-1]["y"] == pytest.approx(0.0, abs=1e-9)


def test_log_time_is_the_record_time(synth: Synth) -> None:
    for m in read_recording(synth.path, topics=["/odometry", "/events"]):
        assert m.t_s == pytest.approx(m.data["t"], abs=1e-6)


def test_events_sonar_link_fields(synth: Synth) -> None:
    data = load_recording(synth.path)
    events = data["/events"]
    assert [e["kind"] for e in events] == ["pause", "resume", "replan", "estop"]
    for e, written in zip(events, synth.events, strict=True):
        assert set(e) >= {"t", "kind", "text"}
        assert e["t"] == written["t"]
        assert e["fields"] == {k: v for k, v in written.items() if k not in ("event", "t")}
    assert "operator stop" in events[3]["text"] and events[3]["text"].startswith("estop")
    scans = data["/sonar"]
    assert scans[0]["ranges_m"] == [0.5 + 0.1 * i for i in range(N_SONAR - 1)] + [None]
    assert scans[0]["valid"] == [True] * (N_SONAR - 1) + [False]
    link = data["/link"]
    assert set(link[0]) >= {"t", "up", "state", "stats"}
    assert link[-1]["stats"]["frames_good"] == 20 * (synth.n_reports - 1)
    # Foxglove levels: e-stop is ERROR (4), pause WARNING (3), resume INFO (2).
    assert [m["level"] for m in data["/log"]] == [3, 2, 3, 4]


def test_foxglove_transform_carries_the_heading_as_a_yaw_quaternion() -> None:
    # A rotation by h about +z is the unit quaternion (0, 0, sin(h/2), cos(h/2)).
    msgs = dict(
        messages_for("truth", 2.5, pose_record(2.5, 1.0, 2.0, math.pi / 2), pose_mirrors=True)
    )
    tf = msgs["/tf"]
    assert tf["timestamp"] == {"sec": 2, "nsec": 500_000_000}
    assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "truth"
    assert tf["translation"] == {"x": 1.0, "y": 2.0, "z": 0.0}
    r = tf["rotation"]
    assert (r["x"], r["y"]) == (0.0, 0.0)
    assert r["z"] == pytest.approx(math.sqrt(0.5)) and r["w"] == pytest.approx(math.sqrt(0.5))
    assert msgs["/truth/pose"]["pose"]["orientation"] == r


def test_event_record_from_an_executive_event() -> None:
    rec = event_record(3.0, {"event": "task_failed", "t": 3.0, "task_index": 2, "message": "x"})
    assert rec == {
        "t": 3.0,
        "kind": "task_failed",
        "text": "task_failed: x [task_index=2]",
        "fields": {"task_index": 2, "message": "x"},
    }


def test_write_only_buffers_and_a_full_queue_drops(tmp_path: Path) -> None:
    # A writer thread that flushes only at stop: what `write` queued must all arrive then, and
    # records beyond max_queue are counted as dropped, never blocking the caller.
    rec = Recorder(flush_period_s=1000.0, max_queue=10, foxglove=False)
    path = tmp_path / "q.mcap"
    rec.start(path)
    for k in range(15):
        rec.write("odometry", float(k), pose_record(float(k), k, 0.0, 0.0))
    assert rec.dropped == 5
    assert rec.close(5.0)
    xs = [m["x"] for m in load_recording(path)["/odometry"]]
    assert xs == list(range(10))
    rec.write("odometry", 99.0, pose_record(99.0, 0, 0, 0))  # inactive: ignored, no error
    assert rec.dropped == 5


def test_non_finite_values_become_null_and_bad_records_are_counted(tmp_path: Path) -> None:
    rec = Recorder(flush_period_s=0.01)
    path = tmp_path / "nan.mcap"
    rec.start(path)
    rec.write("report", 1.0, {"t": 1.0, "link": {"up": True, "age_s": math.inf, "stats": {}}})
    rec.write("odometry", 1.0, {"t": 1.0, "x": 0.0})  # no y/heading: cannot be a pose
    assert rec.close(5.0)
    data = load_recording(path)
    assert data["/report"][0]["link"]["age_s"] is None
    assert data["/link"][0]["age_s"] is None
    assert rec.failed == 1


def test_start_on_an_impossible_path_is_a_usage_error(tmp_path: Path) -> None:
    from omnilab.errors import UsageError

    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(UsageError, match="cannot record to"):
        Recorder().start(blocker / "sub" / "x.mcap")


def test_second_recording_after_stop(tmp_path: Path) -> None:
    rec = Recorder(flush_period_s=0.01)
    for i in range(2):
        rec.start(tmp_path / f"{i}.mcap")
        rec.write("odometry", 1.0, pose_record(1.0, float(i), 0.0, 0.0))
        rec.stop()
    assert rec.wait_closed(5.0)
    for i in range(2):
        assert load_recording(tmp_path / f"{i}.mcap")["/odometry"][0]["x"] == float(i)


def test_merge_keeps_every_message_in_time_order(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for path, times in ((a, (1.0, 3.0)), (b, (2.0, 4.0))):
        rec = Recorder(flush_period_s=0.01, foxglove=False)
        rec.start(path)
        for t in times:
            rec.write("truth" if path == a else "odometry", t, pose_record(t, t, 0.0, 0.0))
        assert rec.close(5.0)
    out = tmp_path / "m.mcap"
    assert merge_recordings([a, b], out) == 4
    merged = list(read_recording(out))
    assert [(m.topic, m.t_s) for m in merged] == [
        ("/truth", 1.0),
        ("/odometry", 2.0),
        ("/truth", 3.0),
        ("/odometry", 4.0),
    ]
    assert channels_of(out)["/truth"] == ("omnilab.Pose2D", 2)


def test_docs_name_every_channel_and_field() -> None:
    text = DOCS.read_text()
    for spec in [*CHANNELS.values(), *FOXGLOVE_CHANNELS.values()]:
        assert f"`{spec.topic}`" in text, spec.topic
        assert f"`{spec.schema_name}`" in text, spec.schema_name
        for field in spec.schema.get("properties", {}):
            # Each field is listed in the channel's section as `field`.
            section = text.split(f"`{spec.topic}`", 1)[1]
            assert re.search(rf"`{re.escape(field)}`", section), (spec.topic, field)


def test_export_csv_one_file_per_channel_with_header(synth: Synth, tmp_path: Path) -> None:
    out = tmp_path / "csv"
    files = export_csv(synth.path, out)
    names = {f.name for f in files}
    assert names == {t.strip("/").replace("/", ".") + ".csv" for t in channels_of(synth.path)}
    with (out / "odometry.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "x", "y", "heading"]
    assert len(rows) == 1 + len(synth.poses)
    k = 57
    p = synth.poses[k]
    assert float(rows[1 + k][1]) == pytest.approx(p.x_m + ODO_OFFSET_M[0], abs=1e-12)
    with (out / "sonar.csv").open() as f:
        sonar = list(csv.DictReader(f))
    assert len(sonar) == synth.n_scans
    assert float(sonar[0]["ranges_m.1"]) == pytest.approx(0.6)
    assert sonar[0]["ranges_m.7"] == "" and sonar[0]["valid.7"] == "0"
    with (out / "events.csv").open() as f:
        header = next(csv.reader(f))
    assert header[:3] == ["t", "kind", "text"]


def test_flatten_names_nested_fields() -> None:
    assert flatten({"t": 1, "pose": {"x": 2}, "r": [3, None]}) == {
        "t": 1,
        "pose.x": 2,
        "r.0": 3,
        "r.1": None,
    }


def test_plot_writes_four_nontrivial_pngs(synth: Synth, tmp_path: Path) -> None:
    files = plot_recording(synth.path, tmp_path / "fig")
    assert [f.name for f in files] == [
        "square_path.png",
        "square_velocity.png",
        "square_wheels.png",
        "square_sonar.png",
    ]
    for f in files:
        data = f.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 20_000, f  # a real figure, not an empty canvas


def test_cli_export_and_plot(synth: Synth, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["export", str(synth.path), "--csv", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "truth.csv").exists()
    assert main(["plot", str(synth.path), "-o", str(tmp_path / "p"), "--only", "path"]) == 0
    assert [p.name for p in (tmp_path / "p").iterdir()] == ["square_path.png"]
    capsys.readouterr()


def test_cli_bad_recording_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["export", str(tmp_path / "none.mcap"), "--csv", str(tmp_path)]) == 2
    assert "cannot read recording" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["plot", str(junk), "-o", str(tmp_path)]) == 2
    assert "junk.mcap" in capsys.readouterr().err
    assert main(["plot", str(junk), "-o", str(tmp_path), "--only", "nope"]) == 2


def test_json_schemas_are_valid_json_with_titles(synth: Synth) -> None:
    from mcap.reader import make_reader

    with synth.path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    for schema in summary.schemas.values():
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data)["title"] == schema.name
    for channel in summary.channels.values():
        assert channel.message_encoding == "json"


def test_ipc1_taps_record_odometry_plan_wheels_and_scans(tmp_path: Path) -> None:
    # A stand-in for the executive: the taps read its bases, they never drive it.
    from types import SimpleNamespace

    import numpy as np

    from ipc1_control.bases import SonarReading
    from ipc1_control.taps import PRIO_RECORD, Ipc1Taps

    limits = MotionLimits(0.4, 0.5, math.radians(60), math.radians(120))
    plan = LinePlan(Pose2D(0.0, 0.0, 0.0), (1.0, 0.0), 0.0, 0.0, limits, PERIOD_S)
    interp = SimpleNamespace(plan=plan, k=37, done=False)
    wheels = SimpleNamespace(
        target_rad=np.array([1.0, 2.0, 3.0]),
        position_rad=np.array([0.9, 2.1, 3.0]),
        velocity_rad_s=np.zeros(3),
        duty=np.array([0.1, -0.1, 0.0]),
    )
    listeners: list[Any] = []
    readings = (SonarReading(1.25, True, 5.0, 9), SonarReading(math.inf, False, 5.0, 9))
    c = SimpleNamespace(
        system=SimpleNamespace(pose=Pose2D(0.3, -0.1, 0.2), wheels=wheels),
        interpolator=interp,
        sensor=SimpleNamespace(readings=readings),
        add_scan_listener=listeners.append,
    )
    tasks: list[tuple[str, float, int]] = []
    sched = SimpleNamespace(
        add_periodic=lambda name, period, fn, priority: tasks.append((name, period, priority))
    )
    rec = Recorder(flush_period_s=0.01, foxglove=False)
    taps = Ipc1Taps(c, rec)  # type: ignore[arg-type]
    taps.install(sched, PERIOD_S)  # type: ignore[arg-type]
    assert tasks == [("record", PERIOD_S, PRIO_RECORD)]
    assert listeners == [taps.scan]  # registered with the executive, nothing replaced
    taps.period_task(SimpleNamespace(t=5.0))  # not recording: nothing queued, no error
    path = tmp_path / "taps.mcap"
    rec.start(path)
    taps.period_task(SimpleNamespace(t=5.0))
    taps.period_task(SimpleNamespace(t=5.01))  # the plan did not move on: no second /plan
    listeners[0](9, 5.5)  # the executive stored scan 9 at t = 5.5 s
    assert rec.close(5.0)
    data = load_recording(path)
    assert data["/odometry"] == [
        {"t": 5.0, "x": 0.3, "y": -0.1, "heading": 0.2},
        {"t": 5.01, "x": 0.3, "y": -0.1, "heading": 0.2},
    ]
    expected = plan.pose_at(37)
    assert data["/plan"] == [
        {"t": 5.0, "x": expected.x_m, "y": expected.y_m, "heading": expected.heading_rad}
    ]
    assert data["/wheels"][0]["target_rad"] == [1.0, 2.0, 3.0]
    assert data["/wheels"][0]["position_rad"] == [0.9, 2.1, 3.0]
    assert data["/sonar"] == [
        {"t": 5.5, "scan_id": 9, "ranges_m": [1.25, None], "valid": [True, False]}
    ]


def test_pose_mirrors_only_when_asked(tmp_path: Path) -> None:
    # Off by default (they double the writer's work at 10 ms; /tf carries the same poses).
    assert [t for t, _ in messages_for("odometry", 1.0, pose_record(1.0, 0, 0, 0))] == [
        "/odometry",
        "/tf",
    ]
    rec = Recorder(flush_period_s=0.01, pose_mirrors=True)
    rec.start(tmp_path / "m.mcap")
    for name in ("odometry", "plan", "truth"):
        rec.write(name, 1.0, pose_record(1.0, 0.5, 0.0, 0.0))
    assert rec.close(5.0)
    channels = channels_of(tmp_path / "m.mcap")
    for name in ("odometry", "plan", "truth"):
        assert channels[f"/{name}/pose"] == ("foxglove.PoseInFrame", 1)


def test_an_odometer_set_mid_run_is_a_jump_not_travel() -> None:
    from omnilab_app.analysis import PoseSeries

    # 10 ms samples at 0.3 m/s (3 mm apart), then `pose 0 0 0` moves the odometer back 2 m.
    xs = [-2.0 + 0.003 * k for k in range(5)] + [0.0, 0.003]
    series = PoseSeries.of(
        [{"t": 0.01 * k, "x": x, "y": 0.0, "heading": 0.0} for k, x in enumerate(xs)]
    )
    assert series.jumps().tolist() == [5]
    x, _y = series.drawable()
    assert len(x) == len(xs) + 1 and math.isnan(x[5])  # the line is broken at the reset
