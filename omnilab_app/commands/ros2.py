"""`omnilab ros2`: the running platform as a ROS 2 (Jazzy, rmw_zenoh) node.

Start the ROS 2 side's Zenoh router first (`ros2 run rmw_zenoh_cpp rmw_zenohd`, on
tcp/localhost:7447), then this; `ros2 topic echo /odom`, teleop_twist_keyboard on /cmd_vel
(docs/ECOSYSTEM.md). `--router` names another router; the robot description's [ros2] table has
the domain, the namespace and the node's name.
"""

from __future__ import annotations

import argparse

from omnilab.errors import UsageError
from omnilab.robot import load_robot
from omnilab_app.cli import add_duration_option, add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument(
        "--router",
        metavar="ENDPOINT",
        default=None,
        help="the ROS 2 side's Zenoh router (default: ros2.router, tcp/127.0.0.1:7447)",
    )
    add_duration_option(parser)


def run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides)
    if args.router is not None:
        overrides.append(f"ros2.router={args.router!r}".replace("'", '"'))
    robot = load_robot(args.robot, overrides)
    try:
        from ros2_bridge.process import run_ros2
    except ImportError as exc:
        raise UsageError(
            f"omnilab ros2 needs the ecosystem extras ({exc.name} is missing): "
            "pip install -e '.[ecosystem]'"
        ) from None
    return run_ros2(robot, duration_s=args.duration)
