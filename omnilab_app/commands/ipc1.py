"""`omnilab ipc1`: the controller host (IPC-1) on Zenoh: servo, kinematics, missions, report."""

from __future__ import annotations

import argparse

from omnilab.robot import load_robot
from omnilab_app.cli import add_duration_option, add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    add_duration_option(parser)


def run(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot, args.overrides)
    from ipc1_control.host import run_ipc1
    from omnilab.recording import Recorder

    recorder = Recorder(metadata={"source": "omnilab ipc1", "robot": robot.name})
    try:
        run_ipc1(robot, duration_s=args.duration, recorder=recorder)
    finally:
        recorder.close(10.0)  # a recording still open at exit is finished, never left torn
    return 0
