"""Overload check (paper module g): per wheel following error, current and stall held for time_s.

Default robot: following error limit 2.0 rad, current limit 4.5 A, time 0.2 s, stall = current
>= 2.0 A with |wheel speed| < 0.5 rad/s. Updates every 1 ms servo tick.
"""

from __future__ import annotations

import math

import pytest

from ipc1_control.overload import OverloadMonitor, OverloadTrip
from omnilab.robot import Robot

DT = 0.001
QUIET = ([0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [3.0, 3.0, 3.0])  # small error, 0.5 A, turning


def feed(
    mon: OverloadMonitor, ticks: int, err: list[float], cur: list[float], vel: list[float]
) -> OverloadTrip | None:
    trip = None
    for _ in range(ticks):
        trip = mon.update(DT, err, cur, vel)
    return trip


def test_following_error_trips_after_time_s_not_before(robot: Robot) -> None:
    mon = OverloadMonitor.from_robot(robot)
    limit, hold = robot.overload.following_error_limit_rad, robot.overload.time_s
    ticks = round(hold / DT)  # 200 ticks of 1 ms = 0.2 s
    err = [0.0, -(limit + 0.5), 0.0]  # the sign of the error does not matter
    assert feed(mon, ticks - 1, err, QUIET[1], QUIET[2]) is None
    trip = mon.update(DT, err, QUIET[1], QUIET[2])
    assert trip is not None
    assert (trip.wheel, trip.wheel_index, trip.reason) == ("w2", 1, "following_error")
    assert trip.value == pytest.approx(limit + 0.5)
    assert trip.limit == limit
    assert trip.held_s == pytest.approx(hold)
    assert "w2" in trip.message and "following error" in trip.message


def test_an_interruption_restarts_the_timer(robot: Robot) -> None:
    mon = OverloadMonitor.from_robot(robot)
    hot = [0.0, 0.0, 5.0]  # above the 4.5 A limit on w3
    assert feed(mon, 150, QUIET[0], hot, QUIET[2]) is None
    assert feed(mon, 1, *QUIET) is None  # one tick below the limit
    assert feed(mon, 150, QUIET[0], hot, QUIET[2]) is None  # 150 + 150 > 200 but not in a row
    trip = feed(mon, 50, QUIET[0], hot, QUIET[2])  # 200 in a row now
    assert trip is not None and (trip.wheel, trip.reason) == ("w3", "current")


def test_stall_is_high_current_with_the_wheel_not_turning(robot: Robot) -> None:
    ov = robot.overload
    current = [0.0, -(ov.stall_current_a + 0.5), 0.0]  # still below the current limit
    assert ov.stall_current_a + 0.5 < ov.current_limit_a
    turning = [0.0, 10.0, 0.0]
    stopped = [0.0, 0.4 * ov.stall_speed_rad_s, 0.0]
    mon = OverloadMonitor.from_robot(robot)
    assert feed(mon, 1000, QUIET[0], current, turning) is None  # pulling hard while moving: fine
    trip = feed(mon, round(ov.time_s / DT), QUIET[0], current, stopped)
    assert trip is not None
    assert (trip.wheel, trip.reason) == ("w2", "stall")
    assert "stalled" in trip.message


def test_trip_is_latched_until_reset(robot: Robot) -> None:
    mon = OverloadMonitor.from_robot(robot)
    trip = feed(mon, 200, [3.0, 0.0, 0.0], QUIET[1], QUIET[2])
    assert trip is not None and trip.wheel == "w1"
    assert feed(mon, 1000, *QUIET) is trip  # back to normal: still tripped
    assert mon.tripped is trip
    mon.reset()
    assert mon.tripped is None
    assert feed(mon, 1000, *QUIET) is None
    assert feed(mon, 199, [3.0, 0.0, 0.0], QUIET[1], QUIET[2]) is None  # the full time again


def test_a_broken_measurement_counts_as_above_the_limit(robot: Robot) -> None:
    mon = OverloadMonitor.from_robot(robot)
    trip = feed(mon, 200, QUIET[0], [0.5, math.nan, 0.5], QUIET[2])
    assert trip is not None and trip.wheel == "w2" and trip.reason == "current"
