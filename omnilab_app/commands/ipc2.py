"""`omnilab ipc2`: the sonar host (IPC-2) on Zenoh. Exit code 3: the world was not reachable."""

from __future__ import annotations

import argparse

from omnilab.robot import load_robot
from omnilab_app.cli import add_duration_option, add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument(
        "--scan-every",
        choices=("group", "cycle", "auto"),
        default="auto",
        help="send a SONAR_SCAN after every group or every full cycle (auto: per group when a "
        "scan takes under half a listening window on the line, else per cycle)",
    )
    parser.add_argument(
        "--world-timeout",
        metavar="S",
        type=float,
        default=10.0,
        help="give up with exit code 3 if the world is not seen within S seconds (default 10)",
    )
    add_duration_option(parser)


def run(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot, args.overrides)
    from ipc2_sonar.host import run_ipc2

    run_ipc2(
        robot,
        scan_mode=args.scan_every,
        world_timeout_s=args.world_timeout,
        duration_s=args.duration,
    )
    return 0
