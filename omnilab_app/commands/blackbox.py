"""`omnilab blackbox -o DIR`: the running IPC-1's flight record of its last e-stop, as JSON and PNG.

IPC-1 keeps the servo's last seconds, every tick (ipc1_control/flight.py), and freezes them when
the robot e-stops: the duties, currents, targets and measured wheel angles that led there, and
how far the world's time was behind. This fetches that record (`blackbox` on ipc1/cmd) and
writes `DIR/blackbox-<t>.json` and a figure beside it. A recording that ran during the e-stop
has the same record on `/blackbox` (`omnilab plot --only blackbox`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from omnilab.errors import RunFailed, UsageError
from omnilab.robot import load_robot
from omnilab_app.cli import add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument(
        "-o", "--out", metavar="DIR", required=True, help="directory for the JSON and PNG (created)"
    )
    parser.add_argument(
        "--timeout", type=float, default=5.0, metavar="S", help="how long to wait for IPC-1"
    )


def run(args: argparse.Namespace) -> int:
    # Imported here: `omnilab check` and friends must not load Zenoh or matplotlib.
    from link.client import Ipc1Client
    from link.keys import Keys
    from link.session import open_session

    if not args.timeout > 0:
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create {out}: {exc.strerror or exc}") from None
    robot = load_robot(args.robot, args.overrides)
    with open_session(robot.network, "console") as session:
        client = Ipc1Client(session, Keys.of(robot.network), timeout_s=args.timeout)
        try:
            reply = client.blackbox()
        finally:
            client.close()
    if not reply.get("ok"):
        raise RunFailed(f"no flight record: {reply.get('reason', 'no reason given')}")
    record = reply["record"]
    from omnilab_app.analysis import write_flight

    json_path, png = write_flight(record, out, f"blackbox-{float(record['t']):.3f}")
    print(
        f"e-stop at {float(record['t']):.3f} s ({record.get('reason', '')}): "
        f"{record.get('message', '')}"
    )
    print(json_path)
    print(png)
    return 0
