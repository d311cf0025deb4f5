"""`omnilab bench [--quick] [--json FILE] [--only NAME]`: every benchmark, one table, one JSON.

The benchmarks live in the `bench` package, installed with omnilab (pyproject's package list),
so this works outside the repository too; `python -m bench` and `make bench` run the same code
(bench/runall.py). Exit 0 when every benchmark ran, 1 when one failed (its error is in the table
and the JSON). Figures are printed next to their limits; nothing passes or fails on speed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import ModuleType


def _runall() -> ModuleType:
    """bench.runall; from the source tree next to this package if the install predates it."""
    try:
        import bench.runall as runall
    except ModuleNotFoundError:
        repo = Path(__file__).resolve().parents[2]
        if not (repo / "bench" / "runall.py").exists():
            raise
        sys.path.insert(0, str(repo))
        import bench.runall as runall
    return runall


def configure(parser: argparse.ArgumentParser) -> None:
    _runall().add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    result: int = _runall().run_all(args)
    return result
