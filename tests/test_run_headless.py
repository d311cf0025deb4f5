"""`omnilab run` over real processes and real Zenoh on free loopback ports.

An example mission runs to its end with and without a fault profile on the serial line; the
expected end pose and path length come from the task file's geometry (two quarter arcs of
radius 1 m: length pi m, from (0, 0) to (2, 0)), not from a previous run. Every run is checked
to leave no process behind: the children carry the runner's own robot id on their command
lines (`network.robot_id="run-<pid>"`), so `pgrep` finds any that survived.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omnilab.recording import channels_of, load_recording
from omnilab_app.analysis import plot_recording
from omnilab_app.launcher import wait_for

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "arc_translate.task"
ARC_END_M = (2.0, 0.0)  # arc_translate.task: quarter arc up to (1, 1), quarter arc down to (2, 0)
ARC_LENGTH_M = math.pi  # two quarter circles of radius 1 m
# On a quiet machine the run ends within a millimetre (odometer - truth 0.3 mm measured). These
# tests run beside other suites on 2 cores: the 1 kHz loops then miss deadlines, the servo jerks
# and the tyres slip, which the odometer cannot see. 5 cm is 1.6 % of the 3.14 m path: beyond it
# something is wrong, not just slow.
END_TOLERANCE_M = 0.05
ODO_TRUTH_TOLERANCE_M = 0.05


def survivors(runner_pid: int) -> list[str]:
    """Command lines of any process started for this runner that is still there."""
    out = subprocess.run(
        ["pgrep", "-af", f'robot_id="run-{runner_pid}"'], capture_output=True, text=True
    ).stdout
    return [line for line in out.splitlines() if line.strip()]


def omnilab_run(
    tmp_path: Path, *args: str, timeout_s: float = 150.0
) -> tuple[subprocess.CompletedProcess[str], dict, int]:
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "omnilab_app.cli", "run", *args, "--run-dir", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:  # the runner hung: kill it (its children die with it)
            proc.kill()
            proc.communicate()
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    summary_file = run_dir / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    assert wait_for(lambda: not survivors(proc.pid), 5.0), survivors(proc.pid)
    return done, summary, proc.pid


def check_arc_summary(summary: dict) -> None:
    truth, odo = summary["truth"], summary["odometer"]
    assert math.hypot(truth["x"] - ARC_END_M[0], truth["y"] - ARC_END_M[1]) < END_TOLERANCE_M
    assert summary["difference"]["distance_m"] < ODO_TRUTH_TOLERANCE_M
    assert math.hypot(odo["x"] - truth["x"], odo["y"] - truth["y"]) == pytest.approx(
        summary["difference"]["distance_m"]
    )
    assert summary["distance_m"] == pytest.approx(ARC_LENGTH_M, rel=0.02)
    # The planned duration: 3.14 m at 0.3 m/s plus the ramps (omnilab check: 12.18 s).
    assert 11.0 < summary["duration_s"] < 16.0
    assert summary["estops"] == 0


@pytest.mark.timeout(170)
def test_example_runs_to_completion_and_records(tmp_path: Path) -> None:
    rec = tmp_path / "arc.mcap"
    done, summary, _ = omnilab_run(tmp_path, str(EXAMPLE), "--record", str(rec), "--timeout", "60")
    assert done.returncode == 0, done.stderr
    assert summary["completed"] is True and summary["result"] == "mission completed"
    check_arc_summary(summary)
    assert "mission completed" in done.stdout and "odometer - truth" in done.stdout
    for role in ("ipc1", "ipc2"):
        assert summary["link"][role]["crc_errors"] == 0  # a perfect line
    for log in ("world.log", "ipc1.log", "ipc2.log"):
        assert (tmp_path / "run" / log).stat().st_size > 0
    # The recording: IPC-1's channels (record command) merged with the world's truth and map.
    channels = channels_of(rec)
    for topic, schema in (
        ("/truth", "omnilab.Pose2D"),
        ("/odometry", "omnilab.Pose2D"),
        ("/plan", "omnilab.Pose2D"),
        ("/wheels", "omnilab.Wheels"),
        ("/sonar", "omnilab.SonarScan"),
        ("/report", "omnilab.Report"),
        ("/events", "omnilab.Event"),
        ("/link", "omnilab.LinkStats"),
        ("/world", "omnilab.World"),
        ("/tf", "foxglove.FrameTransform"),
        ("/log", "foxglove.Log"),
    ):
        assert channels[topic][0] == schema, topic
    data = load_recording(rec)
    duration = summary["duration_s"]
    # 10 ms channels: at least 80 % of duration / 10 ms messages (a loaded machine drops few).
    for topic in ("/truth", "/odometry", "/plan"):
        assert len(data[topic]) > 0.8 * duration / 0.010, topic
    # The plan's last pose is the task's end (2, 0): each task is planned from the odometer pose
    # at its start, so the nominal end moves by the tracking error then (well under 1 mm).
    assert (data["/plan"][-1]["x"], data["/plan"][-1]["y"]) == pytest.approx(ARC_END_M, abs=1e-3)
    # Reports every 200 ms over the whole run.
    assert len(data["/report"]) > 0.8 * duration / 0.200
    kinds = [e["kind"] for e in data["/events"]]
    assert "mission_start" in kinds and "mission_done" in kinds
    assert data["/truth"][-1]["x"] == pytest.approx(summary["truth"]["x"], abs=0.005)
    figures = plot_recording(rec, tmp_path / "fig")
    assert all(f.stat().st_size > 20_000 for f in figures)


@pytest.mark.timeout(170)
def test_example_completes_through_a_faulty_line(tmp_path: Path) -> None:
    done, summary, _ = omnilab_run(
        tmp_path,
        str(EXAMPLE),
        "--faults",
        "ber=1e-4,drop=0.05",
        "--seed",
        "3",
        "--timeout",
        "60",
    )
    assert done.returncode == 0, done.stderr
    check_arc_summary(summary)
    # ~13 s of scans and heartbeats: ~2e5 bits at ber 1e-4 and hundreds of chunks at 5 % loss,
    # so IPC-1 must have seen corrupted or missing frames (and recovered from them).
    ipc1 = summary["link"]["ipc1"]
    damage = ipc1["crc_errors"] + ipc1["framing_errors"] + ipc1["gaps"] + ipc1["lost_frames"]
    assert damage > 0, ipc1
    assert ipc1["frames_good"] > 100


@pytest.mark.timeout(120)
def test_timeout_fails_with_exit_1_and_stops_everything(tmp_path: Path) -> None:
    task = tmp_path / "long.task"
    task.write_text("speed 0.2\nline by 3 0\n")  # 15 s of driving: far beyond the timeout
    done, summary, _ = omnilab_run(tmp_path, str(task), "--timeout", "1.5")
    assert done.returncode == 1, done.stderr
    assert "timeout" in done.stderr
    assert summary["completed"] is False and summary["result"].startswith("timeout")


@pytest.mark.timeout(120)
def test_a_failed_task_is_exit_1(tmp_path: Path) -> None:
    # Valid to parse (a teach file is read when the task runs), fails on IPC-1 at run time.
    task = tmp_path / "fail.task"
    task.write_text("line by 0.2 0\nteach replay nowhere.jsonl\n")
    done, summary, _ = omnilab_run(tmp_path, str(task), "--timeout", "30")
    assert done.returncode == 1, done.stderr
    assert summary["result"].startswith("task_failed"), summary["result"]
    assert "nowhere.jsonl" in summary["result"] and "nowhere.jsonl" in done.stderr
    # The first task ran: 0.2 m along +x (omnilab check: ends at (0.200, 0.000)).
    assert summary["truth"]["x"] == pytest.approx(0.2, abs=END_TOLERANCE_M)


def test_an_estop_is_reported_as_the_estop_not_the_abort_it_causes() -> None:
    # Controller.trigger_estop aborts the mission (mission_aborted) and then emits estop.
    import threading
    from types import SimpleNamespace

    from link.report import Ipc1Report
    from omnilab_app.commands.run import wait_mission

    aborted = {"event": "mission_aborted", "t": 5.0, "reason": "emergency stop: overload"}
    estop = {"event": "estop", "t": 5.0, "reason": "stall", "message": "overload on wheel w1"}
    report = Ipc1Report.from_dict({"t": 5.2, "mission": {"state": "aborted"}})
    run = SimpleNamespace(
        events=[{"event": "mission_start", "t": 1.0}, aborted, estop],
        _lock=threading.Lock(),
        check_children=lambda: None,
        client=SimpleNamespace(report=lambda: report),
    )
    completed, why, final = wait_mission(run, timeout_s=5.0)  # type: ignore[arg-type]
    assert (completed, why, final) == (False, "estop: overload on wheel w1", report)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_a_signalled_runner_leaves_no_process(tmp_path: Path, sig: signal.Signals) -> None:
    # SIGTERM unwinds through the runner's finally; SIGKILL runs nothing in the runner, and the
    # children's PR_SET_PDEATHSIG must take them down.
    task = tmp_path / "long.task"
    task.write_text("speed 0.2\nline by 3 0\n")
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "omnilab_app.cli", "run", str(task), "--run-dir", str(run_dir)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert wait_for(lambda: len(survivors(proc.pid)) == 3, 20.0), survivors(proc.pid)
        time.sleep(0.5)
    finally:
        proc.send_signal(sig)
        code = proc.wait(15)
    assert wait_for(lambda: not survivors(proc.pid), 10.0), survivors(proc.pid)
    assert code == (130 if sig == signal.SIGTERM else -signal.SIGKILL)


def test_bad_inputs_are_exit_2_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from omnilab_app.cli import main

    assert main(["run", str(tmp_path / "missing.task")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.task"
    bad.write_text("speed 0.3\nline bye 1 0\n")
    assert main(["run", str(bad)]) == 2
    assert f"{bad}:2:" in capsys.readouterr().err  # file:line:col of the error
    assert main(["run", str(EXAMPLE), "--faults", "ber=2"]) == 2
    assert "--faults" in capsys.readouterr().err
    assert main(["run", str(EXAMPLE), "--world", str(tmp_path / "nowhere.toml")]) == 2
    capsys.readouterr()
    assert main(["run", str(EXAMPLE), "--timeout", "0"]) == 2
    assert "--timeout" in capsys.readouterr().err
    # A task file that records itself and --record would want two recordings from IPC-1.
    selfrec = REPO / "examples" / "sensors_and_record.task"
    assert main(["run", str(selfrec), "--record", str(tmp_path / "x.mcap")]) == 2
    assert f"{selfrec}:3: record start" in capsys.readouterr().err
