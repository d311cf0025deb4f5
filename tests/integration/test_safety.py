"""Safety and robustness over real processes: IPC-1 killed, a wall hit blind, bad commands, and
a slow line.
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from integration.harness import Stack

from ipc1_control.flight import FLIGHT_S
from link.client import Ipc1Client
from omnilab_app.launcher import wait_for

pytestmark = pytest.mark.integration


def _jog_until_cruising(stack: Stack, client: Ipc1Client, speed_m_s: float) -> None:
    """Hold the jog key (repeats within the deadman) until the robot moves at `speed_m_s`."""
    assert client.speed(speed_m_s)["ok"]
    deadline = time.monotonic() + 10.0
    while stack.truth.speed_m_s() < 0.9 * speed_m_s:
        assert time.monotonic() < deadline, f"never reached {speed_m_s} m/s{stack.logs()}"
        assert client.jog("forward")["ok"]
        time.sleep(0.1)


@pytest.mark.timeout(60)
def test_a_killed_ipc1_lets_the_drive_watchdog_zero_the_motors(stack: Stack) -> None:
    stack.up(roles=("sim", "ipc1"), drive_log=True)
    _jog_until_cruising(stack, stack.client, 0.3)
    t_kill = time.monotonic()
    stack.group.signal("ipc1", signal.SIGKILL)
    assert wait_for(lambda: not stack.child("ipc1").alive(), 5.0)
    # The robot coasts to rest by itself (a mission would have driven it for seconds more).
    stack.settle(timeout_s=5.0)
    drive = stack.drive
    assert drive is not None
    states = [s for m, s in drive.snapshot() if m >= t_kill - 0.5]
    # In world time: the last command applied (its cmd_seq appears) to the first state with the
    # amplifiers zeroed must be the watchdog timeout (50 ms), plus one physics step of rounding.
    last_cmd_t = None
    first_zero_t = None
    for prev, cur in itertools.pairwise(states):
        if cur.cmd_seq != prev.cmd_seq:
            last_cmd_t = cur.t
        if cur.watchdog and not prev.watchdog:
            first_zero_t = cur.t
    assert last_cmd_t is not None and first_zero_t is not None, "no command, or no watchdog"
    timeout_s = stack.robot.amplifier.watchdog_s
    period_s = stack.robot.rates.physics_period_s
    # (1e-9: the world's times are sums of 1 ms steps, so 52 ms may come out a hair above.)
    assert 0 < first_zero_t - last_cmd_t <= timeout_s + 2 * period_s + 1e-9, (
        f"watchdog {first_zero_t - last_cmd_t:.4f} s after the last command, limit {timeout_s} s"
    )
    after = [s for s in states if s.t >= first_zero_t]
    assert all(s.watchdog for s in after), "the amplifiers came back on with IPC-1 dead"


BAD_REQUESTS: list[Any] = [
    {"cmd": "fly"},  # unknown command
    {"cmd": "speed", "v": "fast"},  # wrong type
    {"cmd": "speed", "v": True},  # a bool is not a number
    {"cmd": "speed", "v": 1e308},  # huge
    {"cmd": "speed", "v": -1.0},  # out of range
    {"cmd": "pose", "x": 1e300, "y": 0.0, "heading": 0.0},  # huge
    {"cmd": "jog", "dir": "up"},  # unknown value
    {"cmd": "jog", "dir": "forward", "extra": 1},  # unknown field
    {"cmd": "start", "text": "speed 1e308\nline by 1 0\n"},  # huge, inside a task
    {"cmd": "start", "text": "fly to the moon\n"},  # parse error
    {"cmd": "start"},  # neither file nor text
    {"cmd": 7},  # command name of the wrong type
    {"cmd": "x" * 100_000},  # huge name
]
MALFORMED: list[bytes] = [
    b"",
    b"{",
    b"\xff\xfe\x00garbage",
    b"[]",
    b"null",
    b"{}",
    b"[" * 10_000,  # deeper than the JSON parser recurses
]


def _ask(session: zenoh.Session, key: str, payload: bytes | str) -> dict[str, Any] | None:
    for reply in session.get(key, payload=payload, timeout=3.0):
        if reply.ok is not None:
            result: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
            return result
        err = reply.err.payload.to_bytes().decode(errors="replace") if reply.err else ""
        return {"ok": False, "error": err}
    return None


@pytest.mark.timeout(60)
def test_bad_commands_are_refused_clearly_and_a_flood_does_not_break_the_tick(
    stack: Stack,
) -> None:
    stack.up(roles=("sim", "ipc1"))
    assert stack.session is not None
    key = stack.keys.ipc1_cmd
    for request in BAD_REQUESTS:
        reply = _ask(stack.session, key, json.dumps(request))
        assert reply is not None and reply["ok"] is False, (str(request)[:80], reply)
        assert reply.get("reason"), (str(request)[:80], reply)
    for raw in MALFORMED:
        reply = _ask(stack.session, key, raw)
        assert reply is not None and reply["ok"] is False and reply.get("reason"), (raw[:20], reply)
    assert stack.client.speed(0.3)["ok"], "a good command after the bad ones"

    # A flood: 1000 commands (good and bad) sent within one second without waiting for replies.
    replies: list[bytes] = []
    lock = threading.Lock()

    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            with lock:
                replies.append(reply.ok.payload.to_bytes())

    flood = [
        json.dumps({"cmd": "speed", "v": 0.3}) if k % 2 else json.dumps({"cmd": "nonsense", "k": k})
        for k in range(1000)
    ]
    before = stack.status()
    t_start = time.monotonic()
    for k, payload in enumerate(flood):
        stack.session.get(key, payload=payload, handler=on_reply, timeout=10.0)
        # pace to 1000 in a second: never ahead of schedule
        ahead = t_start + (k + 1) / 1000.0 - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    sent_in_s = time.monotonic() - t_start
    # How fast this test's own process can send is not what is tested (with the hosts' ticks at
    # SCHED_FIFO a busy machine slows the sender, 4 s once): what must hold is that every
    # command is answered and the tick keeps its period meanwhile. The rate is reported.
    assert sent_in_s < 30.0, f"the test could not send its flood ({sent_in_s:.2f} s)"
    stack.require(lambda: len(replies) == len(flood), 15.0, "a reply to every flooded command")
    decoded = [json.loads(r) for r in replies]
    assert sum(1 for r in decoded if r["ok"]) == 500
    assert all("unknown command 'nonsense'" in r["reason"] for r in decoded if not r["ok"])
    # The tick kept its period: servo runs grew with IPC-1's clock at 1 per ms (5 % slack for
    # the ticks a loaded machine resyncs), and the drive states kept coming.
    t_after = time.monotonic()
    stack.require(lambda: stack.reports_since(t_after + 0.5) != [], 5.0, "a report after the flood")
    after = stack.reports_since(t_after + 0.5)[0][1]
    runs = (
        after["executive"]["tasks"]["servo"]["runs"] - before["executive"]["tasks"]["servo"]["runs"]
    )
    span_s = after["t"] - before["t"]
    period_s = stack.robot.rates.servo_period_s
    assert runs >= 0.95 * span_s / period_s, f"{runs} servo ticks in {span_s:.3f} s"
    assert after["executive"]["drive_states"] > before["executive"]["drive_states"]
    assert stack.child("ipc1").alive() and stack.child("sim").alive(), stack.logs()
    assert stack.client.jog("forward")["ok"], "IPC-1 still obeys after the flood"


@pytest.mark.timeout(60)
def test_at_9600_baud_the_sonar_arrives_once_a_cycle_within_the_line_capacity(
    stack: Stack,
) -> None:
    baud = 9600
    stack.up(sets=[f"serial.baud={baud}"])
    assert stack.session is not None
    statuses: list[dict[str, Any]] = []
    sub = stack.session.declare_subscriber(
        stack.keys.ipc2_status, lambda s: statuses.append(json.loads(s.payload.to_bytes()))
    )
    try:
        stack.require(lambda: bool(statuses), 5.0, "ipc2/status")
        first = stack.link_stats("ipc1")
        t_first = time.monotonic()
        stack.require(lambda: time.monotonic() - t_first > 4.0, 6.0, "a 4 s window")
        last = stack.link_stats("ipc1")
        t_last = time.monotonic()
        ipc2 = statuses[-1]
    finally:
        sub.undeclare()
    span_s = t_last - t_first
    # A scan frame is 41 bytes of 10 bits: 42.7 ms at 9600 baud, more than a group's 30 ms
    # window, so IPC-2 sends one scan per cycle (4 groups x 30 ms = 120 ms) instead of per group.
    assert ipc2["scan_mode"] == "cycle", ipc2["scan_mode"]
    scans = (last["frames_good"] - last["heartbeats_rx"]) - (
        first["frames_good"] - first["heartbeats_rx"]
    )
    rate_hz = scans / span_s
    cycle_hz = 1.0 / ipc2["cycle_s"]
    capacity_hz = baud / 10 / 41  # scans per second the line could carry, nothing else sent
    assert rate_hz <= capacity_hz
    assert abs(rate_hz - cycle_hz) <= 0.15 * cycle_hz, (rate_hz, cycle_hz, ipc2["rate_hz"])
    # What IPC-2 shows per sensor is the acoustic cycle rate, not more than the line carries.
    assert all(abs(r - cycle_hz) <= 0.15 * cycle_hz for r in ipc2["rate_hz"]), ipc2["rate_hz"]
    assert ipc2["link"]["queue_drops"] == 0
    # The line is slower, and it shows: the bytes IPC-2 put on it stay within baud / 10 a second.
    assert (last["bytes_rx"] - first["bytes_rx"]) / span_s <= baud / 10 * 1.05
    assert stack.sonar_fresh(), stack.status().get("sonar")


# The robot at (2.5, 0) facing the east wall's inner face at x = 4.0 m: contact when the chassis
# centre reaches 4.0 - 0.25 = 3.75 m, after 1.25 m; the line asks for 2 m.
WALL_WORLD = """
name = "a wall ahead"
[start]
x_m = 2.5
y_m = 0.0
heading_deg = 0.0
[[wall]]
id = "east"
a_m = [4.05, -2.0]
b_m = [4.05, 2.0]
thickness_m = 0.1
"""
WALL_FACE_X_M = 4.0


@pytest.mark.timeout(60)
def test_driving_blind_into_a_wall_trips_the_overload_estop_which_stays_latched(
    stack: Stack, tmp_path: Path
) -> None:
    stack.up(world=WALL_WORLD)
    r_body = stack.robot.body.radius_m
    t0 = time.monotonic()
    assert stack.client.start_text("sonar off all\npose 2.5 0 0\nspeed 0.3\nline by 2 0\n")["ok"]
    estop = stack.wait_event("estop", 20.0, after_t=t0)
    # Contact: the first ground-truth sample with the chassis at the wall (2 mm of slop), by its
    # arrival time here (the same clock as IPC-1's event time).
    contact = [m for m, s in stack.truth.since(t0) if s.x + r_body >= WALL_FACE_X_M - 0.002]
    assert contact, "the robot never reached the wall"
    assert estop["t"] - contact[0] <= 0.5, f"e-stop {estop['t'] - contact[0]:.3f} s after contact"
    wheels = {w.name for w in stack.robot.wheels.wheel}
    assert estop["wheel"] in wheels and estop["wheel"] in estop["message"], estop
    # On the default floor the tyres slip at their grip: current the motion does not explain.
    assert estop["reason"] == "load", estop
    # The event carries what the trip was decided on: a sensed current above the limit, little
    # of it explained by a body at the wall (the steady slip's 2.97 A, 0.07 A explained; the
    # mean over time_s includes the spin-up), the history at least the window and time_s.
    ev = estop["evidence"]
    limit_a, ov = stack.robot.overload.load_current_limit_a, stack.robot.overload
    assert abs(ev["sensor_a"]) - max(0.0, abs(ev["explained_a"])) > limit_a, ev
    assert ev["history_s"] >= 2 * ov.window_s + ov.time_s - 0.011, ev
    stack.settle()
    time.sleep(0.5)  # the latch must hold across time, not just be observed once
    assert stack.status()["mode"] == "estop"
    assert stack.client.jog("back")["ok"] is False
    assert stack.client.start_text("line by -0.5 0")["ok"] is False
    # The flight recorder kept the servo's last FLIGHT_S before the trip: `omnilab blackbox`
    # fetches it as a user would, as JSON and a figure. The tripped wheel's currents in it are
    # the push the trip was decided on: above the load limit over the last time_s.
    out = tmp_path / "blackbox"
    done = subprocess.run(
        [sys.executable, "-m", "omnilab_app.cli", "blackbox", "-o", str(out), *stack.sets],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    (json_path,) = out.glob("blackbox-*.json")
    (png_path,) = out.glob("blackbox-*.png")
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    record = json.loads(json_path.read_text())
    assert record["t"] == estop["t"] and record["reason"] == "load", record["message"]
    dt = stack.robot.rates.servo_period_s
    cols = record["columns"]
    assert record["ticks"] == len(cols["t_s"]) == round(FLIGHT_S / dt)
    assert cols["t_s"][-1] == estop["t"]
    push = [
        i
        for i, t in zip(cols[f"current_a_{estop['wheel']}"], cols["t_s"], strict=True)
        if t > estop["t"] - ov.time_s
    ]
    assert abs(sum(push) / len(push)) > limit_a
    assert stack.client.reset()["ok"]
    stack.require(lambda: stack.status().get("mode") == "idle", 2.0, "idle after reset")
