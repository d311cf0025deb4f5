"""`omnilab plot FILE.mcap -o DIR`: the figures of a run as PNGs (path, velocity, wheels, sonar)."""

from __future__ import annotations

import argparse

from omnilab.errors import UsageError

FIGURE_NAMES = ("path", "velocity", "wheels", "sonar", "blackbox")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="FILE.mcap", help="a recording (docs/RECORDING.md)")
    parser.add_argument(
        "-o", "--out", metavar="DIR", required=True, help="directory for the PNG files (created)"
    )
    parser.add_argument(
        "--only",
        metavar="NAME",
        action="append",
        default=[],
        help=f"only this figure (repeatable): {', '.join(FIGURE_NAMES)} (default: all; "
        "blackbox when the recording has an e-stop's flight record)",
    )


def run(args: argparse.Namespace) -> int:
    from omnilab_app.analysis import plot_recording

    for name in args.only:
        if name not in FIGURE_NAMES:
            raise UsageError(f"--only {name!r}: unknown figure; expected {', '.join(FIGURE_NAMES)}")
    for path in plot_recording(args.recording, args.out, args.only or None):
        print(path)
    return 0
