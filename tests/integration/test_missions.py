"""Missions over the whole platform: the shipped examples, and an obstacle from a world event.

Each test starts the world, IPC-2 and IPC-1 as real processes on free loopback ports.
"""

from __future__ import annotations

import math
import time

import pytest
from integration.harness import Stack, angle_diff_rad, box_clearance_m

from omnilab_app.launcher import wait_for

pytestmark = pytest.mark.integration

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"

# Final poses from the geometry written in each example's own comments (world = odometer frame:
# the robot is placed at the pose each file sets before it starts).
#   square: four times 1 m forward and +90 deg: back at the start, facing +x.
#   figure8: two full circles meeting at the origin, heading fixed: back at (0, 0), facing +x.
#   arc_translate: quarter circle to (1, 1), mirrored quarter to (2, 0); heading fixed at 0.
#   arc_rotate: from (0, 0) facing +y, half a circle about (-0.8, 0) to (-1.6, 0) facing -y,
#     then a full circle (heading turns 360 deg back to -y).
#   goto_tour: ends with `goto 0 0 0`.
# start pose (x, y, heading_deg), expected end (x, y, heading_deg), time bound [s] (path length
# over speed, plus ramps and settling, times two for a loaded machine).
CASES = {
    "square.task": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 60.0),
    "figure8.task": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 60.0),
    "arc_translate.task": ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 40.0),
    "arc_rotate.task": ((0.0, 0.0, 90.0), (-1.6, 0.0, -90.0), 60.0),
    "goto_tour.task": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 60.0),
}
# Ground truth against the plan's end: the odometer closes the loop, so what remains is wheel
# slip on the omni rollers and the servo's in-position band (0.05 rad at the wheel = 2.5 mm):
# a few centimetres after 3-6 m of driving.
POS_TOL_M = 0.06
HEADING_TOL_DEG = 3.0

# A room with the robot placed inside for each example (the 8 m empty room is too small for
# arc_rotate's -2.6 m leftmost point only if it starts off-centre: start at the origin fits all).
ROOM = """
name = "examples room"
[start]
x_m = 0.0
y_m = 0.0
heading_deg = 0.0
[[wall]]
id = "east"
a_m = [5.05, -5.1]
b_m = [5.05, 5.1]
[[wall]]
id = "north"
a_m = [5.1, 5.05]
b_m = [-5.1, 5.05]
[[wall]]
id = "west"
a_m = [-5.05, 5.1]
b_m = [-5.05, -5.1]
[[wall]]
id = "south"
a_m = [-5.1, -5.05]
b_m = [5.1, -5.05]
"""


@pytest.mark.timeout(200)
def test_the_examples_missions_complete_at_their_planned_end_pose(stack: Stack) -> None:
    stack.up(world=ROOM)
    failures: list[str] = []
    for name, (start, end, bound_s) in CASES.items():
        x0, y0, h0 = start
        stack.edit({"op": "place", "x_m": x0, "y_m": y0, "heading_deg": h0})
        stack.settle()
        t0 = time.monotonic()
        reply = stack.client.start_file(str(EXAMPLES / name))
        assert reply["ok"], (name, reply)
        stack.require(
            lambda t0=t0: (
                stack.find("mission_done", after_t=t0) is not None
                or stack.find("mission_aborted", after_t=t0) is not None
                or stack.find("task_failed", after_t=t0) is not None
            ),
            bound_s,
            f"{name} finished",
        )
        done = stack.find("mission_done", after_t=t0)
        assert done is not None, (name, [e for e in stack.events if e.get("t", 0) >= t0][-5:])
        truth = stack.settle()
        err_m = math.hypot(truth.x - end[0], truth.y - end[1])
        err_deg = math.degrees(abs(angle_diff_rad(truth.heading, math.radians(end[2]))))
        if err_m > POS_TOL_M or err_deg > HEADING_TOL_DEG:
            failures.append(
                f"{name}: ended at ({truth.x:.3f}, {truth.y:.3f}, "
                f"{math.degrees(truth.heading):.1f} deg), expected {end}: {err_m * 1e3:.0f} mm, "
                f"{err_deg:.1f} deg"
            )
    assert not failures, "\n".join(failures)
    for role in ("sim", "ipc2", "ipc1"):
        assert stack.child(role).alive(), stack.logs()


# The obstacle scenario's world: the robot at (-2, 0) facing +x in the empty 8 m room. A box
# appears by a world event at world time APPEAR_S on the line ahead (near face at x = 0) and
# leaves at LEAVE_S. The mission starts at world time APPEAR_S - LEAD_S so the robot is cruising
# when the box appears (`at` is world time since the world started; the stack needs a few seconds
# to come up, hence the margin).
APPEAR_S = 14.0
LEAVE_S = APPEAR_S + 8.0
LEAD_S = 2.0
BOX_CENTER = (0.2, 0.0)
BOX_SIZE = (0.4, 0.6)
OBSTACLE_WORLD = f"""
name = "box appears, box leaves"
[start]
x_m = -2.0
y_m = 0.0
heading_deg = 0.0
[[wall]]
id = "east"
a_m = [4.05, -4.1]
b_m = [4.05, 4.1]
[[wall]]
id = "north"
a_m = [4.1, 4.05]
b_m = [-4.1, 4.05]
[[wall]]
id = "west"
a_m = [-4.05, 4.1]
b_m = [-4.05, -4.1]
[[wall]]
id = "south"
a_m = [-4.1, -4.05]
b_m = [4.1, -4.05]
[[event]]
at = {APPEAR_S}
action = "add"
box = {{ id = "intruder", center_m = [{BOX_CENTER[0]}, {BOX_CENTER[1]}], size_m = [{BOX_SIZE[0]}, \
{BOX_SIZE[1]}] }}
[[event]]
at = {LEAVE_S}
action = "remove"
id = "intruder"
"""


@pytest.mark.timeout(90)
def test_an_obstacle_from_a_world_event_pauses_the_mission_which_replans_and_completes(
    stack: Stack,
) -> None:
    stack.up(world=OBSTACLE_WORLD)
    truth = stack.truth
    assert truth.latest is not None and truth.latest.t < APPEAR_S - LEAD_S - 0.5, (
        f"the stack took until world time {truth.latest and truth.latest.t:.1f} s to come up; "
        f"the box appears at {APPEAR_S} s"
    )
    stack.require(
        lambda: truth.latest is not None and truth.latest.t >= APPEAR_S - LEAD_S, 20.0, "start time"
    )
    t0 = time.monotonic()
    # 3.5 m along +x from (-2, 0): through where the box stands while it is there.
    assert stack.client.start_text("pose -2 0 0\nspeed 0.3\nline by 3.5 0\n")["ok"]
    pause = stack.wait_pause("obstacle", LEAVE_S - APPEAR_S + LEAD_S + 5.0, after_t=t0)
    # The pause came while the box was there (world time between the two events).
    stopped = stack.settle()
    assert APPEAR_S <= stopped.t < LEAVE_S, f"paused at world time {stopped.t:.2f}"
    done = stack.wait_event("mission_done", 40.0, after_t=t0)
    assert stack.find("replan", after_t=pause["t"]) is not None
    assert done["t"] > pause["t"]
    end = stack.settle()
    assert abs(end.x - 1.5) < 0.02 and abs(end.y) < 0.02, (end.x, end.y)
    # No contact: the true gap between the chassis and the box stayed positive while it stood.
    gaps = [
        box_clearance_m(s.x, s.y, stack.robot.body.radius_m, BOX_CENTER, BOX_SIZE)
        for _, s in truth.since(t0)
        if APPEAR_S <= s.t < LEAVE_S
    ]
    assert gaps, "no ground truth while the box stood"
    assert min(gaps) > 0.0, f"touched the box: min gap {min(gaps):.3f} m"
    assert wait_for(lambda: all(stack.child(r).alive() for r in ("sim", "ipc2", "ipc1")), 1.0)
