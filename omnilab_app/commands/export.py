"""`omnilab export FILE.mcap --csv DIR`: one CSV per channel, for spreadsheets and scripts."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="FILE.mcap", help="a recording (docs/RECORDING.md)")
    parser.add_argument(
        "--csv", metavar="DIR", required=True, help="directory for the CSV files (created)"
    )


def run(args: argparse.Namespace) -> int:
    from omnilab_app.analysis import export_csv

    for path in export_csv(args.recording, args.csv):
        print(path)
    return 0
