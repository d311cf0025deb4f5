"""`omnilab sim`: the world process (the robot's hardware and its room) on Zenoh."""

from __future__ import annotations

import argparse

from omnilab.robot import load_robot
from omnilab_app.cli import add_duration_option, add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument(
        "--world", metavar="FILE", default=None, help="world file (default: the empty room)"
    )
    parser.add_argument(
        "--check", action="store_true", help="validate the world and robot, print a summary, exit"
    )
    parser.add_argument(
        "--list", action="store_true", help="list the shipped worlds and those in examples/worlds"
    )
    add_duration_option(parser)


def run(args: argparse.Namespace) -> int:
    from sim.worldfile import list_worlds, load_world

    if args.list:
        for name, path in list_worlds():
            print(f"{name:20s} {path}")
        return 0
    robot = load_robot(args.robot, args.overrides)
    world = load_world(args.world)
    if args.check:
        print(f"{world.name}: valid")
        print(f"  start: ({world.start.x_m}, {world.start.y_m}) m, {world.start.heading_deg} deg")
        print(
            f"  {len(world.wall)} walls, {len(world.box)} boxes, {len(world.circle)} circles, "
            f"{len(world.event)} events"
        )
        for ev in world.events_in_order():
            print(f"  t = {ev.at} s: {ev.action} {ev.target}")
        return 0
    from sim.process import run_world

    run_world(robot, world, duration_s=args.duration)
    return 0
