"""Benchmarks: each module measures figures next to the limit they chase, as JSON.

A benchmark module defines `run(quick: bool) -> dict` and ends with
`if __name__ == "__main__": bench_main(run, "<name>")`, so that
`python -m bench.<name> [--quick] [--json FILE]` prints and writes its result.
Benchmarks are not tests: nothing here asserts a machine-dependent time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform as _platform  # (bench.platform, a submodule, would shadow the name)
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np


def percentiles(samples: Any, qs: tuple[float, ...] = (50, 99)) -> dict[str, float]:
    """p50/p99/max of a sample array, in the samples' unit (name the unit in the caller's key);
    a fractional percentile is named with an underscore (99.9: "p99_9")."""
    arr = np.asarray(samples, dtype=float)
    names = [f"p{q:g}".replace(".", "_") for q in qs]
    if arr.size == 0:
        return {**{name: float("nan") for name in names}, "max": float("nan"), "n": 0}
    out = {name: float(np.percentile(arr, q)) for name, q in zip(names, qs, strict=True)}
    out["max"] = float(arr.max())
    out["n"] = int(arr.size)
    return out


def machine() -> dict[str, Any]:
    import os

    return {
        "python": _platform.python_version(),
        "machine": _platform.machine(),
        "cpus": os.cpu_count(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def bench_main(run: Callable[[bool], dict[str, Any]], name: str) -> None:
    parser = argparse.ArgumentParser(prog=f"python -m bench.{name}")
    parser.add_argument("--quick", action="store_true", help="short run (for smoke tests)")
    parser.add_argument("--json", metavar="FILE", default=None, help="write the result here")
    args = parser.parse_args()
    result = {"benchmark": name, "machine": machine(), **run(args.quick)}
    text = json.dumps(result, indent=2, default=float)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    sys.exit(0)


@contextlib.contextmanager
def busy_processes(n: int) -> Iterator[list[int]]:
    """`n` CPU-bound processes (`while True: pass`), killed by pid on the way out, always."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(n):
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", "while True: pass"],
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                p.kill()
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5.0)
