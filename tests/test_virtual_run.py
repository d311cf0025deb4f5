"""The virtual-clock run: world, IPC-2 and IPC-1 in one process (omnilab_app/virtual.py).

Scenario tests of the whole stack, deterministic for a seed: the obstacle pause, a cut line, a
wall with the sonars off, a faulty line, a slow line. Expected values come from the world files,
the robot description and the line's arithmetic, written next to each assertion.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from ipc1_control.flight import FLIGHT_S
from link.frames import Message, SonarScan
from omnilab.errors import RunFailed
from omnilab.recording import load_recording
from omnilab.robot import Robot, load_robot
from omnilab_app.analysis import plot_recording
from omnilab_app.virtual import VirtualRun, run_virtual
from sim.worldfile import Box, Wall, World, load_world

REPO = Path(__file__).resolve().parent.parent
SHORT = "speed 0.3\naccel 0.5\nline by 0.6 0\n"  # 0.6 m: 2.6 s of trapezoid


def _records(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """topic -> [(log_time, publish_time, data)] in file order: what must not depend on the host."""
    out: dict[str, list[tuple[int, int, bytes]]] = {}
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, message.data)
            )
    return out


def _metadata(path: Path) -> list[dict[str, str]]:
    with path.open("rb") as f:
        return [dict(m.metadata) for m in make_reader(f).iter_metadata()]


# -- determinism -----------------------------------------------------------------------------------


def test_same_seed_same_recording_byte_for_byte(robot: Robot, tmp_path: Path) -> None:
    """Two runs with one seed, faults and noise on: identical messages on every channel; the
    only thing allowed to differ is the wall-clock metadata (and the wall time itself)."""
    faults = "ber=1e-4,drop=0.02,jitter=2ms"
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    sa = run_virtual(robot, World(name="room"), SHORT, seed=7, faults=faults, record=a)
    sb = run_virtual(robot, World(name="room"), SHORT, seed=7, faults=faults, record=b)
    assert sa.completed and sb.completed, (sa.result, sb.result)
    ra, rb = _records(a), _records(b)
    # Every channel of a real run is there.
    for topic in ("/report", "/events", "/sonar", "/odometry", "/plan", "/truth", "/world"):
        assert ra.get(topic), f"no {topic} in the recording"
    assert "/link" in ra and "/tf" in ra
    assert ra.keys() == rb.keys()
    for topic in ra:
        assert ra[topic] == rb[topic], f"{topic} differs between two runs with the same seed"
    assert sa.link["ipc1"]["crc_errors"] > 0  # the faults did act (ber 1e-4 on ~2 kB)
    da, db = sa.to_dict(), sb.to_dict()
    for k in ("wall_s", "speedup"):
        da.pop(k), db.pop(k)
    da.pop("record"), db.pop("record")
    assert da == db
    meta = _metadata(a)
    assert meta and meta[0]["seed"] == "7" and "started_utc" in meta[0]


def test_another_seed_another_run(robot: Robot) -> None:
    """Seed drives the sonar noise (std robot.sonar.noise_std_m) and the fault injectors."""
    assert robot.sonar.noise_std_m > 0
    world = load_world("obstacle_pause")  # walls in range of every transducer: echoes to compare

    def scans(seed: int) -> list[tuple[int, ...]]:
        run = VirtualRun(robot, world, seed=seed, faults="drop=0.05")
        seen: list[tuple[int, ...]] = []
        handler = run.ipc1_link.on_message

        def spy(msg: Message) -> None:
            if isinstance(msg, SonarScan):
                seen.append(msg.ranges_mm)
            if handler is not None:
                handler(msg)

        run.ipc1_link.on_message = spy
        for _ in range(1500):
            run.step()
        return seen

    a, a2, b = scans(1), scans(1), scans(2)
    assert a == a2
    assert len(a) > 20 and a != b


def test_the_one_loop_runs_each_periodic_task_on_its_own_ticks(
    robot: Robot, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The one loop keeps a task list per phase of the schedule's cycle (the lcm of the tasks'
    `every`); a periodic task must still run at exactly the ticks i with (i - offset) % every ==
    0, as `Scheduler` runs it, and the same with the cycle too long for a table (one list)."""
    import omnilab_app.virtual as virtual

    def runs(max_cycle: int) -> dict[str, int]:
        monkeypatch.setattr(virtual, "MAX_SCHEDULE_CYCLE", max_cycle)
        run = VirtualRun(robot, World(name="room"), seed=1)
        for _ in range(1234):  # not a whole number of the longest periods (200, 500 ticks)
            run.step()
        out = {}
        for host in (run.world_sched, run.ipc2_sched, run.ipc1_sched):
            for task in host._tasks:
                if task.flag is None and task.next_due is None:  # periodic, always due
                    expected = sum(1 for i in range(1234) if (i - task.offset) % task.every == 0)
                    assert task.runs == expected, (task.name, task.every, task.offset)
                    out[task.name] = task.runs
        return out

    table, one_list = runs(10_000), runs(1)
    assert table == one_list
    assert any(n < 1234 // 100 for n in table.values())  # slow tasks were among them


# -- scenarios -------------------------------------------------------------------------------------


def _box_gap_m(x: float, y: float, box: Box, radius_m: float) -> float:
    """Distance from the robot's round chassis to an axis-aligned box (negative: overlap)."""
    (cx, cy), (sx, sy) = box.center_m, box.size_m
    dx = max(abs(x - cx) - sx / 2, 0.0)
    dy = max(abs(y - cy) - sy / 2, 0.0)
    return math.hypot(dx, dy) - radius_m


def test_obstacle_pause_world_pauses_replans_completes_without_contact(robot: Robot) -> None:
    """examples/worlds/obstacle_pause.toml: a box appears on the 4 m line at 3 s and goes at 8 s.

    The robot starts at (-2, 0) (the odometer is set there, as `omnilab run` does) and drives
    `line to 2 0`; it must stop short of the box (stop distance v^2/2a + margin, never touching
    it), wait, replan from where it stopped once the box is gone and end at (2, 0)."""
    world = load_world("obstacle_pause")
    box = next(e.box for e in world.event if e.box is not None)
    assert box.angle_deg == 0.0  # _box_gap_m assumes an axis-aligned box
    run = VirtualRun(robot, world, seed=1)
    run.boot()
    run.start_mission("speed 0.3\naccel 0.5\nline to 2 0\n")
    gaps: list[float] = []

    def watch(r: VirtualRun) -> bool:
        if 3.0 <= r.world.plant.t < 8.0:  # while the box is in the room
            tr = r.world.plant.truth()
            gaps.append(_box_gap_m(tr.x, tr.y, box, robot.body.radius_m))
        return False

    s = run.run(timeout_s=60.0, until=watch)
    assert s.completed, s.text()
    assert s.pauses >= 1 and s.replans >= 1, s.text()
    pause = next(e for e in s.events if e["event"] == "pause")
    assert pause["cause"] == "obstacle" and 3.0 <= pause["t"] < 8.0
    assert min(gaps) > 0.05, f"came within {min(gaps):.3f} m of the box"
    # Ends on the target: within 2 cm and 2 deg of (2, 0, 0) in truth.
    assert math.hypot(s.truth["x"] - 2.0, s.truth["y"]) < 0.02, s.text()
    assert abs(s.truth["heading"]) < math.radians(2.0)
    assert s.estops == 0


def test_cut_line_pauses_and_resumes_by_itself(robot: Robot) -> None:
    """`cut=2s@3s` while driving: no valid frame for serial.down_timeout_s -> link down ->
    "cannot see" pause; frames again after 5 s -> link up -> resume after the hold, complete."""
    s = run_virtual(
        robot,
        World(name="room"),
        "speed 0.3\naccel 0.5\nline by 2.4 0\n",
        seed=2,
        faults="cut=2s@3s",
    )
    assert s.completed, s.text()
    kinds = [(e["event"], e["t"]) for e in s.events]
    down = next(t for k, t in kinds if k == "link_down")
    up = next(t for k, t in kinds if k == "link_up" and t > down)
    # Down within down_timeout_s (+ a heartbeat period for the last frame before the cut) of 3 s.
    timeout = robot.serial.down_timeout_s
    assert 3.0 < down <= 3.0 + timeout + robot.serial.heartbeat_period_s + 0.02
    assert 5.0 <= up < 5.3  # the first heartbeat or scan after the cable is back
    pause = next(e for e in s.events if e["event"] == "pause")
    assert pause["cause"] == "cannot see" and down <= pause["t"] < up
    resume = next(e for e in s.events if e["event"] == "resume")
    assert resume["t"] > up
    assert math.hypot(s.truth["x"] - 2.4, s.truth["y"]) < 0.02, s.text()


def test_wall_with_sonar_off_estops_naming_the_wheel(robot: Robot, tmp_path: Path) -> None:
    """Sonars off, a wall 0.8 m ahead, a 2 m line: the chassis (r 0.25 m) hits the wall, the
    wheels stall, the overload check trips and the e-stop event names a wheel; exit code 1.
    The recording has the e-stop's flight record (/blackbox), which `omnilab plot` draws."""
    world = World(name="wall ahead", wall=(Wall(id="w", a_m=(0.8, -2.0), b_m=(0.8, 2.0)),))
    rec = tmp_path / "wall.mcap"
    mission = "sonar off all\nspeed 0.3\naccel 0.5\nline by 2 0\n"
    s = run_virtual(robot, world, mission, seed=3, record=rec)
    assert not s.completed and s.exit_code == 1
    assert s.estops == 1, s.text()
    estop = next(e for e in s.events if e["event"] == "estop")
    assert estop["wheel"] in [w.name for w in robot.wheels.wheel]
    assert estop["wheel"] in s.result
    # Stopped at the wall: centre at 0.8 - thickness/2 - radius = 0.5 m, give or take slop.
    assert 0.40 < s.truth["x"] < 0.56, s.text()
    (box,) = load_recording(rec)["/blackbox"]  # one e-stop, one flight record
    assert box["t"] == estop["t"] and box["wheels"] == [w.name for w in robot.wheels.wheel]
    assert box["ticks"] == round(FLIGHT_S / robot.rates.servo_period_s)
    assert box["columns"]["t_s"][-1] == estop["t"]
    figures = plot_recording(rec, tmp_path / "fig")
    assert tmp_path / "fig" / "wall_blackbox.png" in figures


def test_faulty_line_completes_counts_errors_and_stores_only_what_was_sent(
    robot: Robot,
) -> None:
    """ber=1e-4,drop=0.05,dup=0.01,reorder=0.01,delay=10ms,jitter=5ms: the mission completes;
    CRC errors and gaps are counted; every scan IPC-1 stores is exactly one IPC-2 sent."""
    faults = "ber=1e-4,drop=0.05,dup=0.01,reorder=0.01,delay=10ms,jitter=5ms"
    run = VirtualRun(robot, load_world("obstacle_pause"), seed=4, faults=faults)
    sent: dict[int, SonarScan] = {}
    send = run.sonar.send

    def spy_send(scan: SonarScan) -> Any:
        sent[scan.scan_id] = scan
        return send(scan)

    run.sonar.send = spy_send
    delivered: list[SonarScan] = []
    mismatched: list[str] = []
    handler = run.ipc1_link.on_message

    def spy_rx(msg: Message) -> None:
        if handler is not None:
            handler(msg)
        if isinstance(msg, SonarScan):
            delivered.append(msg)
            if sent.get(msg.scan_id) != msg:
                mismatched.append(f"scan {msg.scan_id}: {msg} vs {sent.get(msg.scan_id)}")
            for i, r in enumerate(run.controller.sensor.readings):
                stored = (msg.valid_mask >> i) & 1 and r.valid
                if stored and abs(r.range_m - msg.ranges_mm[i] / 1000) > 1e-9:
                    mismatched.append(f"sensor {i}: base {r.range_m} vs scan {msg}")

    run.ipc1_link.on_message = spy_rx
    run.boot()
    run.start_mission("speed 0.3\naccel 0.5\nline by 1 0\n")
    s = run.run(timeout_s=60.0)
    assert s.completed, s.text()
    link = s.link["ipc1"]
    assert link["crc_errors"] > 0 and link["gaps"] > 0, link
    injected = run.ipc2_link.stats.faults  # what IPC-2's transmitter did to the up direction
    assert injected["duplicated"] > 0 and injected["reordered"] > 0, injected
    assert len(delivered) > 30 and not mismatched, mismatched[:3]
    assert len(delivered) < len(sent)  # drop=0.05 of chunks lost some scans


def _scans_in(robot: Robot, seconds: float) -> tuple[int, VirtualRun]:
    run = VirtualRun(robot, load_world("obstacle_pause"), seed=5)
    for _ in range(round(seconds / run.dt_s)):
        run.step()
    return run.ipc1_link.stats.frames_good - run.ipc1_link.stats.heartbeats_rx, run


def test_9600_baud_still_delivers_sonar_slower(robot: Robot) -> None:
    """At 9600 baud a scan takes 39 B x 10 bit / 9600 = 40.6 ms, more than half the 29 ms
    window, so IPC-2 sends one scan per cycle instead of one per group ('auto' scan mode):
    the scan count over the same time drops by the number of groups per cycle."""
    slow = load_robot(None, ["serial.baud=9600"])
    n_fast, fast_run = _scans_in(robot, 3.0)
    n_slow, slow_run = _scans_in(slow, 3.0)
    assert fast_run.sonar.scan_mode == "group" and slow_run.sonar.scan_mode == "cycle"
    groups = len(slow_run.sonar.schedule.groups)
    assert groups > 1
    assert n_slow > 10
    assert n_slow == pytest.approx(n_fast / groups, abs=2)
    readings = slow_run.controller.sensor.readings
    assert all(math.isfinite(r.t_s) for r in readings)  # every transducer reached IPC-1


# -- the command line ------------------------------------------------------------------------------


def test_cli_virtual_run_exit_codes_and_summary(tmp_path: Path) -> None:
    """`omnilab run TASK --virtual`: exit 0 and summary.json with the speed-up; a wall e-stop
    (task failure) is RunFailed, the CLI's exit 1."""
    import json

    from omnilab_app.cli import main

    task = tmp_path / "short.task"
    task.write_text(SHORT)
    out = tmp_path / "run"
    assert main(["run", str(task), "--virtual", "--run-dir", str(out), "--seed", "1"]) == 0
    data = json.loads((out / "summary.json").read_text())
    assert data["completed"] and data["virtual"] and data["speedup"] > 0
    assert data["difference"]["distance_m"] < 0.01
    world = tmp_path / "wall.toml"
    world.write_text('name = "wall"\n[[wall]]\nid = "w"\na_m = [0.8, -2]\nb_m = [0.8, 2]\n')
    bad = tmp_path / "bad.task"
    bad.write_text("sonar off all\nspeed 0.3\nline by 2 0\n")
    args = ["run", str(bad), "--virtual", "--world", str(world), "--run-dir", str(out)]
    assert main(args) == RunFailed.exit_code


@pytest.mark.parametrize(
    "faults",
    [
        "ber=1e-4,drop=0.05,dup=0.01,reorder=0.01,garbage=0.001,delay=10ms,jitter=5ms",
        "cut=1s@2s",  # the line goes down: the sequence restarts, the peer's count tells
    ],
)
def test_every_frame_sent_is_received_or_counted_lost(robot: Robot, faults: str) -> None:
    """Per direction, at each heartbeat: frames the peer says it sent = distinct good frames +
    frames counted lost (a rejected frame leaves a gap too). The faults must have done
    something (frames lost, duplicated, reordered), and the bookkeeping still balances."""
    run = VirtualRun(robot, World(name="room"), seed=6, faults=faults)
    run.boot()
    run.start_mission("speed 0.3\naccel 0.5\nline by 1.2 0\n")
    s = run.run(timeout_s=60.0)
    assert s.completed, s.text()
    for name, ep in (("ipc1", run.ipc1_link), ("ipc2", run.ipc2_link)):
        st = ep.stats
        assert st.heartbeats_rx > 10 and st.frames_unaccounted == 0, (name, st)
        assert st.lost_frames > 0, (name, st)  # the faults did reach this direction
    if "dup" in faults:  # duplicated and held-back chunks (byte runs, not whole frames)
        injected = run.ipc2_link.stats.faults
        assert injected["duplicated"] > 0 and injected["reordered"] > 0, injected
