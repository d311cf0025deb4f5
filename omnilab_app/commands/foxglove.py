"""`omnilab foxglove`: the running platform on a Foxglove WebSocket server, live.

Open the Foxglove app, "Open connection", "Foxglove WebSocket", ws://127.0.0.1:8765, and the
layout docs/foxglove-layout.json (docs/ECOSYSTEM.md). Listens on 127.0.0.1 unless --host says
otherwise; the platform can be started before or after it.
"""

from __future__ import annotations

import argparse

from omnilab.errors import UsageError
from omnilab.robot import load_robot
from omnilab_app.cli import add_duration_option, add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument(
        "--port", metavar="PORT", type=int, default=8765, help="WebSocket port (default 8765)"
    )
    parser.add_argument(
        "--host", metavar="ADDR", default="127.0.0.1", help="address to listen on (loopback)"
    )
    add_duration_option(parser)


def run(args: argparse.Namespace) -> int:
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: a port is 0..65535 (0: any free one)")
    robot = load_robot(args.robot, args.overrides)
    try:
        from foxglove_live.server import run_foxglove
    except ImportError as exc:
        raise UsageError(
            f"omnilab foxglove needs the ecosystem extras ({exc.name} is missing): "
            "pip install -e '.[ecosystem]'"
        ) from None
    return run_foxglove(robot, host=args.host, port=args.port, duration_s=args.duration)
