"""IPC-1 executive against the world's plant, in-process on a virtual clock, 1 ms at a time.

Expected values come from the geometry of the commanded motion (targets written in the mission),
not from running the code: a line ends where `line by` says, an arc keeps its radius about the
centre the paper's construction gives, and so on.
"""

from __future__ import annotations

import itertools
import json
import math

import pytest
from ipc1_harness import Rig

from ipc1_control.bases import Mode
from ipc1_control.flight import FLIGHT_S
from ipc1_control.jog import JogCommand
from omnilab.robot import Robot
from sim.worldfile import Wall, World


def settled_rig(robot: Robot, world: World | None = None) -> Rig:
    """A rig whose sonar (empty room: no echo, fresh) has been read once, robot at rest."""
    rig = Rig(robot, world, sonar_period_s=0.05)
    rig.run(0.2)
    return rig


def test_line_2m_at_half_metre_per_second_ends_within_5mm_by_ground_truth(robot: Robot) -> None:
    rig = settled_rig(robot)
    peak = [0.0]

    def watch(r: Rig) -> None:
        tr = r.plant.truth()
        peak[0] = max(peak[0], math.hypot(tr.vx, tr.vy))

    rig.watch.append(watch)
    rig.start("speed 0.5\naccel 0.5\nline by 2 0\n")
    # Trapezoid: 1 s up, 3 s cruise, 1 s down = 5 s (2 m = 0.5 * 0.5 / 0.5 * 2 / 2 + 0.5 * 3).
    assert rig.run(7.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    rig.run(1.0)  # let the position loops settle on their final targets
    x, y, heading = rig.truth_xy()
    assert math.hypot(x - 2.0, y) < 0.005
    assert abs(heading) < math.radians(0.5)
    assert 0.45 < peak[0] < 0.55  # it really ran at the commanded 0.5 m/s
    pose = rig.c.system.pose  # the odometer agrees with the truth to within slip
    assert math.hypot(pose.x_m - x, pose.y_m - y) < 0.005


@pytest.mark.parametrize(
    ("task", "centre", "end", "end_heading_deg"),
    [
        # Translation arc (phi' = 0): centre (0, 0.6) from the start, +90 deg CCW sweep from the
        # start at angle -90 deg about the centre to angle 0: end (0.6, 0.6), heading unchanged.
        ("arc center 0 0.6 angle 90", (0.0, 0.6), (0.6, 0.6), 0.0),
        # The paper's arc with self-rotation: same path, the heading turns with the sweep.
        ("arc center 0 0.6 angle 90 rotate", (0.0, 0.6), (0.6, 0.6), 90.0),
        # Clockwise: centre (0, -0.8), start at +90 deg about it, -120 deg to -30 deg:
        # end (0.8 cos(-30), -0.8 + 0.8 sin(-30)) = (0.6928, -1.2).
        (
            "arc center 0 -0.8 angle -120",
            (0.0, -0.8),
            (0.8 * math.cos(math.radians(-30)), -1.2),
            0.0,
        ),
    ],
)
def test_arcs_follow_the_papers_geometry(
    robot: Robot,
    task: str,
    centre: tuple[float, float],
    end: tuple[float, float],
    end_heading_deg: float,
) -> None:
    rig = settled_rig(robot)
    radius = math.hypot(centre[0], centre[1])
    worst = [0.0]

    def watch(r: Rig) -> None:
        tr = r.plant.truth()
        worst[0] = max(worst[0], abs(math.hypot(tr.x - centre[0], tr.y - centre[1]) - radius))

    rig.watch.append(watch)
    rig.start(f"speed 0.4\n{task}\n")
    assert rig.run(15.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    rig.run(1.0)
    x, y, heading = rig.truth_xy()
    assert worst[0] < 0.01  # on the circle all the way (ground truth)
    assert math.hypot(x - end[0], y - end[1]) < 0.01
    assert abs(math.degrees(heading) - end_heading_deg) < 1.0


def check_flight_record(rig: Rig, estop: dict) -> None:
    """The e-stop kept the servo's last FLIGHT_S, one row per tick, ending at the trip, and
    the tripped wheel's currents in it show the push: the trip ("load" or "current") needs
    the wheel's current above its limit for time_s before it, while at constant speed in free
    space the motor only turns its own viscous friction and the floor's drag (docs/SIM.md), a
    small fraction of that limit."""
    record = rig.c.last_flight
    assert record is not None and record.t_s == estop["t"]
    dt = rig.robot.rates.servo_period_s
    cols = record.columns
    t = [v - record.t_s for v in cols["t_s"]]
    assert len(t) == round(FLIGHT_S / dt)  # the robot had run longer than that
    assert t[-1] == 0.0 and all(abs(b - a - dt) < 1e-9 for a, b in itertools.pairwise(t))
    wheel = estop["wheel"]
    current = cols[f"current_a_{wheel}"]
    time_s = rig.robot.overload.time_s
    push = [i for i, v in zip(current, t, strict=True) if v > -time_s]
    cruise = [i for i, v in zip(current, t, strict=True) if -2.0 <= v < -1.0]  # before contact
    limit = min(rig.robot.overload.load_current_limit_a, rig.robot.overload.current_limit_a)
    assert abs(sum(push) / len(push)) > limit
    assert abs(sum(cruise) / len(cruise)) < 0.2 * limit


def test_driving_into_a_wall_with_sonar_off_ends_in_an_estop_naming_the_wheel(
    robot: Robot,
) -> None:
    # A wall across the path at x = 1 m; the chassis (radius 0.25 m) touches it at x = 0.7 m.
    world = World(name="wall", wall=(Wall(id="w", a_m=(1.0, -2.0), b_m=(1.0, 2.0)),))
    rig = settled_rig(robot, world)
    rig.start("sonar off all\nspeed 0.3\nline by 2 0\n")
    assert rig.run(10.0, lambda: rig.c.system.mode is Mode.ESTOP)
    estops = [e for e in rig.c.events if e["event"] == "estop"]
    assert len(estops) == 1
    # Driving forward loads w1 and w3 (drive directions +-30 deg off the motion); w2's drive
    # direction is perpendicular to the motion, so it cannot be the one overloaded.
    assert estops[0]["wheel"] in ("w1", "w3")
    assert estops[0]["reason"] in ("following_error", "current", "load", "stall")
    assert estops[0]["wheel"] in rig.c.system.mode_reason
    x, _, _ = rig.truth_xy()
    assert x < 0.7 + 0.01  # the wall stopped it, it did not pass through
    assert rig.c.mission.phase.value == "aborted"
    check_flight_record(rig, estops[0])
    # Latched: duties stay zero, nothing moves, until an explicit reset.
    rig.run(0.5)
    assert rig.c.system.mode is Mode.ESTOP
    assert all(d == 0.0 for d in rig.c.system.wheels.duty)
    assert rig.c.last_flight is not None and rig.c.last_flight.t_s == estops[0]["t"]  # kept
    rig.c.reset(rig.clock.now())
    rig.run(0.1)
    assert rig.c.system.mode is Mode.IDLE


def test_jog_deadman_brings_the_robot_to_rest_without_a_repeat(robot: Robot) -> None:
    rig = settled_rig(robot)
    lim = robot.limits
    rig.c.jog.command(JogCommand.FORWARD)
    speeds: list[tuple[float, float]] = []

    def watch(r: Rig) -> None:
        tr = r.plant.truth()
        speeds.append((r.clock.now(), math.hypot(tr.vx, tr.vy)))

    rig.watch.append(watch)
    t0 = rig.clock.now()
    rig.run(2.0)
    # Ramp up at max_accel to jog speed (0.2 s at 1 m/s^2), hold until the deadman (0.6 s),
    # ramp down (0.2 s): moving at jog speed at 0.5 s, at rest from about 0.8 s + lag.
    at = {round(t - t0, 3): v for t, v in speeds}
    assert abs(at[0.5] - lim.jog_speed_m_s) < 0.02
    t_rest = lim.jog_deadman_s + lim.jog_speed_m_s / lim.max_accel_m_s2
    assert all(v < 0.005 for t, v in at.items() if t > t_rest + 0.3)
    assert rig.c.system.mode is Mode.IDLE
    x, y, _ = rig.truth_xy()
    # Distance: the trapezoid 0.2 * (0.6 + 0.8) / 2 ... measured from the deadman's start: the
    # ramp-up is counted within 0.6 s, so d = v (t_deadman) + v^2/(2a) - v^2/(2a) = v * 0.6.
    assert abs(x - lim.jog_speed_m_s * lim.jog_deadman_s) < 0.03
    assert abs(y) < 0.005


def test_report_snapshot_is_json_with_the_papers_fields(robot: Robot) -> None:
    published: list[dict[str, object]] = []
    rig = settled_rig(robot)
    rig.c.publish_status = published.append
    rig.start("speed 0.3\nline by 0.5 0\n")
    rig.run(0.45)
    # Every 200 ms: ticks 200..649 of the 1 ms base tick hold reports at 200, 400 and 600.
    assert len(published) == 3
    report = json.loads(json.dumps(published[-1]))
    for key in (
        "mode",
        "task",
        "pose",
        "velocity_cmd",
        "velocity_meas",
        "wheels",
        "sonar",
        "link",
        "executive",
    ):
        assert key in report
    assert report["mode"] == "mission"
    assert report["task"]["label"] == "line by 0.5 0"
    assert 0.0 < report["task"]["progress"] < 1.0
    for key in ("target_rad", "position_rad", "duty", "current_a", "following_error_rad"):
        assert len(report["wheels"][key]) == 3
    assert len(report["sonar"]) == 8
    assert report["velocity_cmd"]["vx"] > 0.0
