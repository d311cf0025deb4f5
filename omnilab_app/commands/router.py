"""`omnilab router`: a Zenoh router for a lab's discovery (docs/LABNET.md, "two layouts").

With `network.router` set in the robot description, every host connects to this router alone and
learns from it where the others listen; they then connect to each other, so the router carries
discovery, not the 1 kHz drive bus or the serial line (a router that goes away stops nothing that
runs; a host that starts while it is away waits for it). Listens on `network.router`.
"""

from __future__ import annotations

import argparse
import sys

from omnilab.robot import load_robot
from omnilab_app.cli import add_duration_option, add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    add_duration_option(parser)


def run(args: argparse.Namespace) -> int:
    from link.session import open_router
    from omnilab.runtime import wait_for_stop

    robot = load_robot(args.robot, args.overrides)
    session = open_router(robot.network)
    print(f"router for robot {robot.network.robot_id} on {robot.network.router}", flush=True)
    try:
        wait_for_stop(args.duration)
    finally:
        session.close()
    print("router stopped", file=sys.stderr, flush=True)
    return 0
