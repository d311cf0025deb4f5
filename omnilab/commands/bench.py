"""`omnilab bench [--quick] [--json FILE] [--only NAME]`: every benchmark, one table, one JSON.

The benchmarks live in the `bench` package (installed with omnilab, so this works outside the
repository too); `python -m bench` and `make bench` run the same code (bench/runall.py).
Exit 0 when every benchmark ran, 1 when one failed (its error is in the table and the JSON).
Figures are printed next to their limits; nothing here passes or fails on a machine's speed.
"""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    from bench.runall import add_arguments

    add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from bench.runall import run_all

    return run_all(args)
