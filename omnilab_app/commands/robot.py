"""`omnilab robot`: load and validate a robot description, print what it says."""

from __future__ import annotations

import argparse

from omnilab.robot import load_robot
from omnilab_app.cli import add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)


def run(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot, args.overrides)
    # The servo model's and the sonar filter's params belong to their plugins: building the
    # controllers and the filters validates them.
    from ipc1_control.servo import make_controllers
    from ipc2_sonar.filter import make_filters

    make_controllers(robot)
    make_filters(robot)
    print(f"{robot.name} ({robot.source}): valid")
    print(f"  body: {robot.body.mass_kg} kg, radius {robot.body.radius_m} m")
    for w in robot.wheels.wheel:
        print(
            f"  wheel {w.name}: mount {w.mount_angle_deg} deg, l = {w.distance_m} m, "
            f"drive {w.drive_direction[0]:+.3f} {w.drive_direction[1]:+.3f}"
        )
    lim = robot.limits
    print(
        f"  limits: {lim.max_speed_m_s} m/s, {lim.max_accel_m_s2} m/s^2, "
        f"{lim.max_turn_rate_deg_s} deg/s, {lim.max_turn_accel_deg_s2} deg/s^2"
    )
    print(f"  sonar: {len(robot.sonar.transducer)} transducers, {robot.sonar.max_range_m} m range")
    print(f"  servo: {robot.servo.controller} {robot.servo.params}")
    print(f"  sonar filter: {robot.sonar.filter.model} {robot.sonar.filter.params}")
    print(f"  network: robot id {robot.network.robot_id}, {robot.network.endpoints}")
    return 0
