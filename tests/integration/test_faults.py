"""Faults during a mission, over real processes: a noisy line, a cut line, IPC-2 killed, hung.

The world is the empty 8 m room (inner faces at +-4 m) with the robot at the origin facing +x;
the mission drives 2.5 m along +x at 0.3 m/s (about 9 s), so the front transducer keeps at least
4 - 2.75 = 1.25 m of free range, far beyond the stop distance 0.3^2 / (2 x 0.5) + 0.15 = 0.24 m:
every pause in these tests comes from the fault, not from the room.
"""

from __future__ import annotations

import math
import signal
import time
from typing import Any

import pytest
from integration.harness import Stack

pytestmark = pytest.mark.integration

MISSION = "pose 0 0 0\nspeed 0.3\nline by 2.5 0\n"
END_X_M = 2.5
# One line by odometer: on a quiet machine a few mm (roller slip, the 2.5 mm in-position band);
# each fault adds a braking stop at the plan's deceleration and a restart, and a loaded machine
# makes the servo catch up harder, so slip of 1-2 % of the 2.5 m was seen: 5 cm.
POS_TOL_M = 0.05
DOWN_WITHIN_S = 0.5  # the bound for a cut line and a killed IPC-2
WALL_M = 4.0  # inner faces of the empty room


def _start_and_cruise(stack: Stack) -> float:
    """Start the mission and wait until the robot cruises (true speed near 0.3 m/s)."""
    t0 = time.monotonic()
    assert stack.client.start_text(MISSION)["ok"]
    stack.require(lambda: stack.truth.speed_m_s() > 0.25, 10.0, "the robot cruising")
    return t0


def _completes_at_the_end(stack: Stack, t0: float, timeout_s: float = 30.0) -> None:
    stack.wait_event("mission_done", timeout_s, after_t=t0)
    end = stack.settle()
    assert abs(end.x - END_X_M) < POS_TOL_M and abs(end.y) < POS_TOL_M, (end.x, end.y)


def _implausible(report: dict[str, Any], x_m: float, y_m: float, r_body_m: float) -> list[str]:
    """Valid sensor-base readings the room's geometry cannot produce, with the robot at (x, y).

    Heading stays 0 on this mission. Transducer i sits on the chassis edge at angle 45 i deg.
    - 0 (front) and 4 (back) face the east/west walls squarely: range = 4 - r - (+-x).
    - 2 (left) and 6 (right) face the north/south walls squarely: range = 4 - r -+ y.
    - every reading is at least the distance from its transducer to the nearest wall.
    Tolerance 0.2 m: a reading may be up to max_age 0.5 s old at 0.3 m/s (0.15 m), plus the
    filter and range noise (5 mm).
    """
    tol = 0.2
    bad: list[str] = []
    squarely = {
        0: WALL_M - r_body_m - x_m,
        4: WALL_M - r_body_m + x_m,
        2: WALL_M - r_body_m - y_m,
        6: WALL_M - r_body_m + y_m,
    }
    for i, s in enumerate(report.get("sonar", [])):
        if not s.get("valid") or s.get("range_m") is None:
            continue
        r = float(s["range_m"])
        a = math.radians(45.0 * i)
        sx, sy = x_m + r_body_m * math.cos(a), y_m + r_body_m * math.sin(a)
        nearest = min(WALL_M - sx, WALL_M + sx, WALL_M - sy, WALL_M + sy)
        if r < nearest - tol:
            bad.append(f"sonar {i}: {r:.3f} m, nearest wall {nearest:.3f} m")
        if i in squarely and abs(r - squarely[i]) > tol:
            bad.append(f"sonar {i}: {r:.3f} m, the wall is at {squarely[i]:.3f} m")
    return bad


@pytest.mark.timeout(90)
def test_a_noisy_line_counts_its_errors_and_never_lets_a_corrupted_reading_in(
    stack: Stack,
) -> None:
    stack.up()
    before = stack.link_stats("ipc1")
    stack.faults("ber=1e-4,drop=0.05,dup=0.01,reorder=0.01,delay=10ms,jitter=5ms")
    t0 = _start_and_cruise(stack)
    _completes_at_the_end(stack, t0, timeout_s=40.0)
    after = stack.link_stats("ipc1")
    assert after, stack.logs()
    # At ~33 scans/s and 10 heartbeats/s (~18 kbit/s up), ber 1e-4 flips ~2 bits a second and
    # drop 0.05 loses one chunk in 20: over ~10 s both must have been seen and counted.
    assert after["crc_errors"] > before.get("crc_errors", 0), after
    assert after["gaps"] > before.get("gaps", 0), after
    assert after["frames_good"] > before.get("frames_good", 0) + 100, after
    # Every report of the run: no valid reading that the room cannot produce. A corrupted frame
    # let through would put random ranges in the sensor base (a 16-bit field: mostly beyond any
    # wall, or much nearer than one).
    r_body = stack.robot.body.radius_m
    checked = 0
    problems: list[str] = []
    samples = stack.truth.since(t0 - 1.0)
    for arrived, report in stack.reports_since(t0):
        near = [s for m, s in samples if m <= arrived]
        if not near:
            continue
        pose = near[-1]
        problems += [
            f"t={report['t']:.2f}: {p}" for p in _implausible(report, pose.x, pose.y, r_body)
        ]
        checked += sum(1 for s in report.get("sonar", []) if s.get("valid"))
    assert checked > 50, f"only {checked} valid readings checked"
    assert not problems, "\n".join(problems[:20])


@pytest.mark.timeout(90)
def test_a_cut_line_pauses_the_motion_which_resumes_by_itself_when_it_returns(
    stack: Stack,
) -> None:
    stack.up()
    t0 = _start_and_cruise(stack)
    t_cut = time.monotonic()
    stack.faults("cut=2s")
    down = stack.wait_event("link_down", 5.0, after_t=t_cut)
    assert down["t"] - t_cut <= DOWN_WITHIN_S, f"link down {down['t'] - t_cut:.3f} s after the cut"
    stack.wait_pause("cannot see", 5.0, after_t=t_cut)
    # The line returns 2 s after the cut; the motion resumes without any command from us.
    up = stack.wait_event("link_up", 10.0, after_t=t_cut)
    assert up["t"] - t_cut >= 2.0 - 0.1, f"link up {up['t'] - t_cut:.3f} s after a 2 s cut"
    stack.wait_event("resume", 10.0, after_t=up["t"])
    _completes_at_the_end(stack, t0)


@pytest.mark.timeout(120)
def test_a_killed_ipc2_is_seen_at_once_and_a_restarted_one_is_picked_up(stack: Stack) -> None:
    stack.up()
    ipc1_pid = stack.child("ipc1").pid
    t0 = _start_and_cruise(stack)
    t_kill = time.monotonic()
    stack.group.signal("ipc2", signal.SIGKILL)
    down = stack.wait_event("link_down", 5.0, after_t=t_kill)
    assert down["t"] - t_kill <= DOWN_WITHIN_S, f"link down {down['t'] - t_kill:.3f} s after"
    # Paused because it cannot see: a pause event, or, when the mission was paused already (a
    # drive hold of a loaded machine just before the kill), the pause's cause in the report.
    stack.require(
        lambda: (
            stack.find("pause", after_t=t_kill, cause="cannot see") is not None
            or (stack.status().get("mission", {}).get("cause") == "cannot see")
        ),
        5.0,
        "the mission paused: cannot see",
    )
    stack.settle()
    t_restart = time.monotonic()
    stack.start("ipc2")
    stack.wait_event("link_up", 30.0, after_t=t_restart)
    _completes_at_the_end(stack, t0, timeout_s=40.0)
    assert stack.child("ipc1").alive() and stack.child("ipc1").pid == ipc1_pid, stack.logs()


@pytest.mark.timeout(120)
def test_a_hung_ipc2_is_detected_within_the_lease_and_recovers_on_sigcont(stack: Stack) -> None:
    stack.up()
    lease_s = stack.robot.network.lease_s
    t0 = _start_and_cruise(stack)
    t_stop = time.monotonic()
    stack.group.signal("ipc2", signal.SIGSTOP)
    try:
        down = stack.wait_event("link_down", 5.0, after_t=t_stop)
        assert down["t"] - t_stop <= lease_s, f"hang seen {down['t'] - t_stop:.3f} s after"
        stack.wait_pause("cannot see", 5.0, after_t=t_stop)
        # Hung for longer than the lease, so Zenoh drops the session too before it comes back.
        stack.require(lambda: time.monotonic() - t_stop > 2 * lease_s, 5.0, "hung 2 leases")
    finally:
        stack.group.signal("ipc2", signal.SIGCONT)
    t_cont = time.monotonic()
    stack.wait_event("link_up", 20.0, after_t=t_cont)
    _completes_at_the_end(stack, t0, timeout_s=40.0)
    assert stack.child("ipc2").alive(), stack.logs()
