"""`omnilab tui`: the operator console alone, against a system already running (maybe elsewhere).

The console connects to the robot's Zenoh endpoints (from the robot description, or `--set
network.*=...` for another machine) and waits for the processes to appear: nothing has to be up
first. `--demo` shows a fixed example state without any network (for a look at the screen).
"""

from __future__ import annotations

import argparse

from omnilab.robot import load_robot
from omnilab_app.cli import add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument(
        "--demo", action="store_true", help="show a fixed example state, no network"
    )


def run(args: argparse.Namespace) -> int:
    from tui.app import OmnilabConsole
    from tui.bridge import Backend, Bridge, NullBackend

    robot = load_robot(args.robot, args.overrides)
    backend: Backend
    if args.demo:
        from tui.demo import DEMO_NOW_S, demo_state

        backend = NullBackend()
        app = OmnilabConsole(robot, backend, state=demo_state(), clock=lambda: DEMO_NOW_S)
    else:
        backend = Bridge(robot)
        app = OmnilabConsole(robot, backend)
    try:
        app.run()
    finally:
        backend.close()
    return 0
