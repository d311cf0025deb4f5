"""`omnilab fault PROFILE | --clear | --show`: break the serial line on purpose, or look at it.

PROFILE uses the shared syntax (docs/LINK.md), e.g. `up:ber=1e-4,drop=0.05 down:cut=3s@5s`.
The whole profile replaces the current one on both hosts; each host applies its own transmit
direction. The profile is checked before anything is sent, so a typo is an error naming the term.
"""

from __future__ import annotations

import argparse
import json
import time

from omnilab.errors import RunFailed, UsageError
from omnilab.robot import load_robot
from omnilab_app.cli import add_robot_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument("profile", nargs="*", help="fault profile, e.g. up:drop=0.1 down:ber=1e-3")
    parser.add_argument("--clear", action="store_true", help="restore a perfect line")
    parser.add_argument("--show", action="store_true", help="print each host's profile and stats")
    parser.add_argument(
        "--timeout", type=float, default=3.0, metavar="S", help="how long to wait for a host"
    )


def run(args: argparse.Namespace) -> int:
    # Imported here: `omnilab check` and friends must not load Zenoh.
    from link.faults import LinkFaults, parse_link_faults
    from link.keys import Keys
    from link.session import open_session
    from link.zenoh_wire import put_faults, query_stats

    text = " ".join(args.profile)
    if sum((bool(text), args.clear, args.show)) != 1:
        raise UsageError("give exactly one of PROFILE, --clear or --show")
    faults = LinkFaults() if args.clear else parse_link_faults(text, source="omnilab fault")
    robot = load_robot(args.robot, args.overrides)
    keys = Keys.of(robot.network)
    with open_session(robot.network, "console") as session:
        deadline = time.monotonic() + args.timeout
        while not list(session.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.02)
        if args.show:
            stats = query_stats(session, keys, timeout_s=max(0.2, deadline - time.monotonic()))
            if not stats:
                raise RunFailed("no host answered on link/stats (is IPC-1 or IPC-2 running?)")
            print(json.dumps(stats, indent=2, sort_keys=True))
            return 0
        if not list(session.info.peers_zid()):
            raise RunFailed(f"no omnilab process reachable within {args.timeout:g} s; nothing sent")
        put_faults(session, keys, faults)
        time.sleep(0.2)  # let the put leave before the session closes
    print(f"link faults: {faults.text()}")
    return 0
