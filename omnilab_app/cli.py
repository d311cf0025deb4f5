"""The `omnilab` command line.

Each sub-command is a module in `omnilab_app.commands` with `configure(parser)` and `run(args) ->
int`, imported only when that command runs, so `omnilab check` never loads Zenoh or pymunk. Every
`OmnilabError` becomes its message on stderr and its exit code (2 for bad input, 1 for a failed
run); nothing else is caught, so a bug still shows its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from omnilab.errors import OmnilabError

# name -> (module under omnilab_app.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "robot": ("robot", "validate a robot description and print its summary"),
    "fault": ("fault", "break the serial line on purpose (a fault profile), clear it, show stats"),
    "check": ("check", "parse and validate task files, print each task's plan summary"),
    "plan": ("plan", "plot a task file's planned path and velocity profiles to a PNG"),
    "sim": ("sim", "run the world process: the robot's hardware and its room, on Zenoh"),
    "ipc2": ("ipc2", "run the sonar host (IPC-2): sonars fired, filtered, sent to IPC-1"),
    "ipc1": ("ipc1", "run the controller host (IPC-1): servo, kinematics, missions, report"),
    "up": ("up", "start world, IPC-2 and IPC-1 and open the operator console on them"),
    "tui": ("tui", "open the operator console alone, against a running system"),
    "run": ("run", "run a task file headless on world, IPC-2 and IPC-1; exit 0 done, 1 failed"),
    "export": ("export", "write a recording's channels as CSV files, one per channel"),
    "plot": ("plot", "plot a recording: path, velocity, wheel tracking, sonar (PNG)"),
    "blackbox": ("blackbox", "fetch IPC-1's flight record of its last e-stop: JSON and a PNG"),
    "router": ("router", "a Zenoh router for a lab's discovery (network.router): hosts meet there"),
    "ros2": ("ros2", "the running platform as a ROS 2 node (rmw_zenoh): /odom, /tf, /cmd_vel ..."),
    "foxglove": ("foxglove", "serve the running platform to the Foxglove app, live (WebSocket)"),
    "bench": ("bench", "run every benchmark: figures next to their limits, a table and JSON"),
}


def add_robot_options(parser: argparse.ArgumentParser) -> None:
    """The options every command that loads the robot description takes."""
    parser.add_argument(
        "--robot",
        metavar="FILE",
        default=None,
        help="robot description (default: shipped 'default')",
    )
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="overrides",
        help="override a robot description value, e.g. --set limits.max_speed_m_s=0.5",
    )


def add_duration_option(parser: argparse.ArgumentParser) -> None:
    """`--duration S` of every long-running process: stop by itself after S seconds."""
    parser.add_argument(
        "--duration", metavar="S", type=float, default=None, help="stop after S seconds"
    )


def _selected(argv: Sequence[str]) -> str | None:
    """The sub-command named on the command line, if any (the first word that is one)."""
    for word in argv:
        if word in COMMANDS:
            return word
        if not word.startswith("-"):
            return None
    return None


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The parser; only the selected command's module is imported (and so only its deps)."""
    parser = argparse.ArgumentParser(
        prog="omnilab",
        description="Open experimental platform for a 3-DOF omnidirectional mobile robot.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    selected = _selected(argv)
    for name, (module_name, help_text) in COMMANDS.items():
        sub = subparsers.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            module = importlib.import_module(f"omnilab_app.commands.{module_name}")
            module.configure(sub)
            sub.set_defaults(_module=module)
    return parser


# The commands that start real-time hosts: their environment is checked here, at the edge,
# before any host starts (inside a host a bad value is only reported, never raised).
REALTIME_COMMANDS = frozenset({"sim", "ipc1", "ipc2", "up", "run"})


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(words)
    args = parser.parse_args(words)
    try:
        if args.command in REALTIME_COMMANDS and not getattr(args, "virtual", False):
            from omnilab.runtime import cpu_wake_latency_request

            cpu_wake_latency_request()
        code: int = args._module.run(args)
    except OmnilabError as exc:
        print(f"omnilab {args.command}: {exc.format_message()}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
