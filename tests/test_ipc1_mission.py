"""The mission runner: obstacle pause and replan, operator pause, "cannot see", sensor control.

In-process: the world's plant and its sonar model on one virtual clock; the sonar readings go
straight into the sensor base every 50 ms (bypassing IPC-2 and the line), the obstacles come and
go as timed world events, exactly as a world file would script them.
"""

from __future__ import annotations

import math
from typing import Any

from ipc1_harness import Rig

from ipc1_control.executive import Controller
from omnilab.robot import Robot
from sim.worldfile import Box, Event, World

HOLD_S = 1.0  # mission.HOLD_S: clear this long before resuming


def events(rig: Rig, name: str) -> list[dict[str, Any]]:
    return [e for e in rig.c.events if e["event"] == name]


def box_world(
    center: tuple[float, float], size: tuple[float, float], t_in: float, t_out: float
) -> World:
    box = Box(id="b", center_m=center, size_m=size)
    return World(
        name="box",
        event=(Event(at=t_in, action="add", box=box), Event(at=t_out, action="remove", id="b")),
    )


def test_box_in_the_path_stops_short_resumes_replans_and_completes(robot: Robot) -> None:
    # The box's near face is at x = 1.85 m; it appears at 2 s (robot near x = 0.6 m), goes at 6 s.
    world = box_world((2.0, 0.0), (0.3, 0.6), 2.0, 6.0)
    rig = Rig(robot, world, sonar_period_s=0.05)
    rig.run(0.2)
    closest = [math.inf]

    def watch(r: Rig) -> None:
        if "b" in r.plant.obstacles:
            x, _, _ = r.truth_xy()
            closest[0] = min(closest[0], 1.85 - (x + robot.body.radius_m))

    rig.watch.append(watch)
    rig.start("speed 0.4\naccel 0.5\nline by 3 0\n")
    assert rig.run(15.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    pauses = events(rig, "pause")
    assert [p["cause"] for p in pauses] == ["obstacle"]
    # Stop distance at 0.4 m/s: v^2 / (2 a) + margin = 0.16 + 0.15 m, measured from the front
    # sonar (on the chassis edge); braking takes v^2 / (2 a) of it, so the chassis ends about
    # the margin short of the box. It must never touch it.
    assert 0.05 < closest[0] < robot.limits.stop_margin_m + 0.1
    resume = events(rig, "resume")
    assert len(resume) == 1 and resume[0]["t"] >= 6.0 + HOLD_S - 0.05  # waited for clear + hold
    replan = events(rig, "replan")
    assert len(replan) == 1
    # The remainder was planned from where it stopped: about 3 - 1.45 m left.
    assert 1.2 < replan[0]["plan"]["distance_m"] < 1.8
    rig.run(0.5)
    x, y, _ = rig.truth_xy()
    assert math.hypot(x - 3.0, y) < 0.01


def test_sideways_motion_stops_for_a_box_at_the_side(robot: Robot) -> None:
    # `move 0 1.5` is pure left motion in the body frame; the box is to the left at y = 1.2 m
    # (near face 1.05 m), so only the left-looking sonar (index 2, 90 deg) can see it.
    world = box_world((0.0, 1.2), (0.6, 0.3), 0.5, 4.0)
    rig = Rig(robot, world, sonar_period_s=0.05)
    rig.run(0.2)
    rig.start("speed 0.3\nmove 0 1.5\n")
    assert rig.run(4.0, lambda: rig.c.mission.paused)
    assert rig.c.mission.cause is not None and rig.c.mission.cause.value == "obstacle"
    assert rig.c.mission.covering_sensors(math.pi / 2) == [2]
    assert rig.run(15.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    assert [p["cause"] for p in events(rig, "pause")] == ["obstacle"]
    rig.run(0.5)
    x, y, _ = rig.truth_xy()
    assert math.hypot(x, y - 1.5) < 0.01


def test_a_box_beside_a_forward_motion_does_not_stop_it(robot: Robot) -> None:
    # The box lies along the left of the path, 0.2 m from the chassis' side: the left sonar
    # sees it at about 0.2 m on the way, but the robot moves forward, which only the front
    # sonar covers.
    world = World(name="side", box=(Box(id="b", center_m=(0.8, 0.6), size_m=(0.6, 0.3)),))
    rig = Rig(robot, world, sonar_period_s=0.05)
    rig.run(0.2)
    left = [math.inf]

    def watch(r: Rig) -> None:
        reading = r.c.sensor.reading(2)
        if reading.valid:
            left[0] = min(left[0], reading.range_m)

    rig.watch.append(watch)
    rig.start("speed 0.3\nline by 1.6 0\n")
    assert rig.run(10.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    assert left[0] < 0.25  # it was seen, well inside the stop distance
    assert events(rig, "pause") == []


def test_operator_pause_brakes_within_limits_and_resume_replans(robot: Robot) -> None:
    rig = Rig(robot, sonar_period_s=0.05)
    rig.run(0.2)
    speeds: list[float] = []
    rig.watch.append(lambda r: speeds.append(math.hypot(r.plant.truth().vx, r.plant.truth().vy)))
    rig.start("speed 0.4\naccel 0.5\nline by 2 0\n")
    rig.run(2.0)
    assert abs(speeds[-1] - 0.4) < 0.02
    rig.c.mission.pause(rig.clock.now())
    n0 = len(speeds)
    rig.run(3.0)
    assert rig.c.mission.paused and rig.c.mission.cause is not None
    assert rig.c.mission.cause.value == "operator"
    braking = speeds[n0:]
    assert braking[-1] < 0.005  # at rest, and it stays there until resumed
    # From 0.4 m/s at 0.5 m/s^2 the rest takes 0.8 s; allow the servo's lag, not a slam stop.
    t_rest = next(i for i, v in enumerate(braking) if v < 0.01) * robot.rates.servo_period_s
    assert 0.7 < t_rest < 1.1
    rig.c.mission.resume(rig.clock.now())
    assert rig.run(10.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    assert len(events(rig, "replan")) == 1
    rig.run(0.5)
    x, y, _ = rig.truth_xy()
    assert math.hypot(x - 2.0, y) < 0.01


def test_stale_sonar_is_cannot_see_and_resumes_by_itself(robot: Robot) -> None:
    rig = Rig(robot, sonar_period_s=0.05)
    rig.run(0.2)
    rig.start("speed 0.3\nline by 1.5 0\n")
    rig.run(1.0)
    every = rig.sonar_every
    rig.sonar_every = None  # IPC-2 goes silent
    assert rig.run(1.5, lambda: rig.c.mission.paused)
    assert rig.c.mission.cause is not None and rig.c.mission.cause.value == "cannot see"
    rig.run(2.0)
    assert rig.c.mission.paused  # still waiting: no data, no motion
    rig.sonar_every = every  # data back
    assert rig.run(15.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    assert [p["cause"] for p in events(rig, "pause")] == ["cannot see"]
    rig.run(0.5)
    x, _, _ = rig.truth_xy()
    assert abs(x - 1.5) < 0.01


class FakeEndpoint:
    """A serial endpoint whose SENSOR_CTRL is never acknowledged (IPC-2 unplugged)."""

    state = "up"

    def __init__(self, ok: bool) -> None:
        self.ok = ok
        self.sent: list[Any] = []
        self.on_message: Any = None

    class _Stats:
        def to_dict(self) -> dict[str, Any]:
            return {"frames_good": 1}

    @property
    def stats(self) -> FakeEndpoint._Stats:
        return FakeEndpoint._Stats()

    def send_reliable(self, cmd: Any, on_done: Any = None) -> int:
        self.sent.append(cmd)
        on_done(self.ok, "ok" if self.ok else "no ACK after 6 tries")
        return 1


def test_sensor_control_waits_for_the_ack_and_a_failure_fails_the_task(robot: Robot) -> None:
    for ok in (True, False):
        rig = Rig(robot, sonar_period_s=0.05)
        ep = FakeEndpoint(ok)
        rig.c = Controller(robot, rig.drive, endpoint=ep)
        rig.sched = type(rig.sched)(rig.clock, rig.dt)
        rig.c.install(rig.sched)
        rig.run(0.2)
        rig.start("sonar off 0 4\nwait 0.1\n")
        assert rig.run(2.0, rig.mission_over)
        (cmd,) = ep.sent
        assert cmd.enable_mask == 0b11101110  # all eight on, then 0 and 4 off
        if ok:
            assert rig.c.mission.phase.value == "done"
        else:
            assert rig.c.mission.phase.value == "failed"
            (failed,) = events(rig, "task_failed")
            assert "<string>:1:1" in failed["message"]
            assert (
                "sensor control 'sonar off 0 4' failed: no ACK after 6 tries" in failed["message"]
            )
