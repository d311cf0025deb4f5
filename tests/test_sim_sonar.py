"""The sonar model: ranges to a wall, grazing loss, max range, never itself, noise, crosstalk.

A single wall with its face at x = 1 m; the robot is placed so transducer 0 (at the chassis edge,
0.25 m ahead of the centre, beam along body +x) looks at it from a known distance and angle.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from omnilab.robot import Robot
from sim.plant import Plant
from sim.sonar import SonarModel
from sim.worldfile import SonarSim, Wall, World

FACE_X = 1.0


def wall_world(**sonar: object) -> World:
    wall = Wall(id="w", a_m=(FACE_X + 0.05, -20.0), b_m=(FACE_X + 0.05, 20.0), thickness_m=0.1)
    return World(name="wall", wall=(wall,), sonar=SonarSim(**sonar))  # type: ignore[arg-type]


def model(robot: Robot, world: World) -> tuple[Plant, SonarModel]:
    plant = Plant(robot, world)
    return plant, SonarModel(plant, robot.sonar, world.sonar)


def aim(plant: Plant, distance_m: float, angle_deg: float) -> None:
    """Put transducer 0 at perpendicular distance `distance_m` from the face, its axis
    `angle_deg` off the wall normal."""
    a = math.radians(angle_deg)
    edge = 0.25  # transducer 0 at (0.25, 0) in the body frame
    plant.place(FACE_X - distance_m - edge * math.cos(a), -edge * math.sin(a), a)


def discretisation_m(robot: Robot, rays: int, distance_m: float) -> float:
    """Rays are beam/(rays-1) apart; the one nearest the normal is at most half that off it, so
    the nearest return reads at most d (1/cos(half spacing) - 1) long."""
    half_spacing = math.radians(robot.sonar.beam_width_deg) / (rays - 1) / 2
    return distance_m * (1 / math.cos(half_spacing) - 1)


@pytest.mark.parametrize(
    ("distance_m", "angle_deg"),
    [(0.5, 0.0), (1.5, 0.0), (3.0, 0.0), (1.0, 10.0), (2.5, -12.0), (2.0, 20.0)],
)
def test_range_to_a_wall_at_known_distance_and_angle(
    robot: Robot, distance_m: float, angle_deg: float
) -> None:
    # The first echo comes from the nearest point within the cone. While the normal is inside the
    # half-beam (15 deg) that is the foot of the perpendicular: range d. At 20 deg the nearest ray
    # is the cone's edge, 5 deg off the normal: d / cos(5 deg) (incidence 5 deg < 22.5: returns).
    world = wall_world(seed=3)
    plant, sonar = model(robot, world)
    aim(plant, distance_m, angle_deg)
    half_beam = robot.sonar.beam_width_deg / 2
    off_deg = max(0.0, abs(angle_deg) - half_beam)
    expected = distance_m / math.cos(math.radians(off_deg))
    tol = 4 * robot.sonar.noise_std_m + discretisation_m(robot, world.sonar.rays, distance_m)
    echo = sonar.ping(0, 0.0)
    assert echo is not None
    r = echo * robot.sonar.speed_of_sound_m_s / 2  # echo time is 2 r / c
    assert r == pytest.approx(expected, abs=tol)
    assert sonar.echo_to_range_m(echo) == pytest.approx(r)


def test_grazing_incidence_loses_the_echo(robot: Robot) -> None:
    # Axis 40 deg off the normal: the rays span 25..55 deg, all beyond the 22.5 deg limit.
    plant, sonar = model(robot, wall_world())
    aim(plant, 1.0, 40.0)
    assert sonar.ping(0, 0.0) is None
    # The limit is configurable: at 10 deg, an axis 30 deg off (rays 15..45) is lost, while 20 deg
    # off (rays 5..35) still returns through its 5 deg ray.
    strict = dataclasses.replace(
        robot, sonar=dataclasses.replace(robot.sonar, grazing_limit_deg=10.0)
    )
    plant2, sonar2 = model(strict, wall_world())
    aim(plant2, 1.0, 30.0)
    assert sonar2.ping(0, 0.0) is None
    aim(plant2, 1.0, 20.0)  # rays 5..35: the 5 deg ray returns
    assert sonar2.ping(0, 0.0) is not None


def test_nothing_beyond_max_range(robot: Robot) -> None:
    plant, sonar = model(robot, wall_world(seed=5))
    max_r = robot.sonar.max_range_m
    aim(plant, max_r + 0.2, 0.0)
    assert sonar.ping(0, 0.0) is None
    aim(plant, max_r - 0.2, 0.0)
    echo = sonar.ping(0, 0.0)
    assert echo is not None and echo <= 2 * max_r / robot.sonar.speed_of_sound_m_s


def test_the_robot_never_sees_itself(robot: Robot) -> None:
    # No obstacle at all: every ray of every transducer starts on (or in) the robot's own circle,
    # which must be masked out, so nothing ever echoes.
    plant, sonar = model(robot, World(name="void"))
    for heading in (0.0, 1.0, 2.5):
        plant.place(0.3, -0.2, heading)
        assert [sonar.ping(i, 0.0) for i in range(8)] == [None] * 8


def test_range_noise_is_gaussian_with_the_configured_std_and_seeded(robot: Robot) -> None:
    # 400 pings at 2 m: sample std within 15 % of sigma (chi-square, far beyond 4 sigma of its
    # 3.5 % spread) and mean within 4 sigma / sqrt(400) + discretisation.
    sigma = robot.sonar.noise_std_m
    ranges = []
    for _ in range(2):
        plant, sonar = model(robot, wall_world(seed=11))
        aim(plant, 2.0, 0.0)
        ranges.append([sonar.echo_to_range_m(sonar.ping(0, k * 0.05)) for k in range(400)])
    assert ranges[0] == ranges[1]  # same seed, same noise
    r = np.array(ranges[0], dtype=float)
    assert r.std() == pytest.approx(sigma, rel=0.15)
    assert r.mean() == pytest.approx(2.0, abs=4 * sigma / 20 + discretisation_m(robot, 9, 2.0))


def test_too_near_reads_the_minimum_range(robot: Robot) -> None:
    plant, sonar = model(robot, wall_world())
    aim(plant, 0.05, 0.0)  # inside the ring-down of 0.15 m
    assert sonar.echo_to_range_m(sonar.ping(0, 0.0)) == pytest.approx(robot.sonar.min_range_m)


def test_crosstalk_a_neighbour_echo_arrives_early(robot: Robot) -> None:
    # Heading 22.5 deg: transducer 0 looks 22.5 deg and its neighbour 7 (at -45 deg) -22.5 deg off
    # the wall normal; both hear the wall (their 7.5 deg rays return). Fire 0, then 7 two
    # milliseconds later: with crosstalk, 7 hears 0's echo at 2 r0 / c - 0.002 s, earlier than
    # its own 2 r7 / c; without crosstalk, or outside the listen window (2 * 5 / c = 29 ms): own.
    c = robot.sonar.speed_of_sound_m_s
    quiet = dataclasses.replace(robot, sonar=dataclasses.replace(robot.sonar, noise_std_m=0.0))
    for crosstalk in (False, True):
        plant, sonar = model(quiet, wall_world(crosstalk=crosstalk))
        aim(plant, 0.5, 22.5)
        r0, r7 = sonar.true_range_m(0), sonar.true_range_m(7)
        assert r0 is not None and r7 is not None
        assert 2 * r0 / c - 0.002 < 2 * r7 / c  # so crosstalk is visible
        assert sonar.ping(0, 1.0) == pytest.approx(2 * r0 / c)
        e7 = sonar.ping(7, 1.002)
        assert e7 == pytest.approx(2 * r0 / c - 0.002 if crosstalk else 2 * r7 / c)
        sonar.ping(0, 2.0)
        assert sonar.ping(7, 2.0 + 0.05) == pytest.approx(2 * r7 / c)
