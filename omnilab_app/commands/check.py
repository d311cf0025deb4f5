"""`omnilab check FILE...`: parse, validate and dry-run-plan task files, print what each task does.

Exit 0 when every file is valid, 2 when any is not; each problem goes to stderr as
`file:line:col: message`, the form editors and CI annotate, so a student fixes it in one go.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING

from omnilab.errors import UsageError
from omnilab.geometry import Pose2D
from omnilab.robot import Robot, load_robot
from omnilab_app.cli import add_robot_options

if TYPE_CHECKING:
    from missions.preview import Preview


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help="task files (.task)")
    add_start_option(parser)
    parser.add_argument(
        "--quiet", "-q", action="store_true", help="print only problems and one line per file"
    )
    add_robot_options(parser)


def add_start_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--start",
        nargs=3,
        type=float,
        metavar=("X", "Y", "HEADING"),
        default=None,
        help="start pose for the preview: m, m, deg (default 0 0 0)",
    )


def start_pose(args: argparse.Namespace) -> Pose2D | None:
    if args.start is None:
        return None
    x, y, h = args.start
    return Pose2D(x, y, math.radians(h))


def run(args: argparse.Namespace) -> int:
    from missions import load_mission
    from missions.preview import preview

    robot = load_robot(args.robot, args.overrides)
    failed = 0
    for name in args.files:
        try:
            mission = load_mission(name, robot)
            result = preview(mission, robot, start_pose(args))
        except UsageError as exc:  # SourceError included: file:line:col: message
            print(exc.format_message(), file=sys.stderr)
            failed += 1
            continue
        if args.quiet:
            print(f"{name}: valid, {_totals(result)}")
        else:
            print_preview(result, robot)
    return 2 if failed else 0


def _totals(result: Preview) -> str:
    tasks = len(result.items)
    return (
        f"{tasks} task{'s' if tasks != 1 else ''}, {result.duration_s:.2f} s, "
        f"{result.distance_m:.3f} m, peak {result.peak_speed_m_s:.3f} m/s, "
        f"{math.degrees(result.peak_turn_rate_rad_s):.1f} deg/s"
    )


def print_preview(result: Preview, robot: Robot) -> None:
    """The per-task table and the totals, with rich."""
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 120), highlight=False)
    table = Table(
        title=f"{result.mission.source}: valid ({robot.name})", title_justify="left", box=None
    )
    for header, justify in [
        ("line", "right"),
        ("pass", "left"),
        ("statement", "left"),
        ("kind", "left"),
        ("start s", "right"),
        ("time s", "right"),
        ("dist m", "right"),
        ("peak m/s", "right"),
        ("peak deg/s", "right"),
        ("note", "left"),
    ]:
        table.add_column(header, justify=justify)  # type: ignore[arg-type]
    for item in result.items:
        moving = bool(item.plans)
        table.add_row(
            str(item.line),
            item.passes,
            item.statement,
            item.kind,
            f"{item.start_s:.2f}",
            f"{item.duration_s:.2f}" if moving else "",
            f"{item.distance_m:.3f}" if moving else "",
            f"{item.peak_speed_m_s:.3f}" if moving else "",
            f"{math.degrees(item.peak_turn_rate_rad_s):.1f}" if moving else "",
            item.note,
        )
    console.print(table)
    end = result.end.pose
    console.print(
        f"total: {_totals(result)}; ends at ({end.x_m:.3f}, {end.y_m:.3f}) m, "
        f"{math.degrees(end.heading_rad):.1f} deg"
    )
    for item in result.skipped:
        console.print(f"note: line {item.line} '{item.statement}' {item.note}")
