"""Run every benchmark, print one table of figures next to their limits, write all as JSON.

`omnilab bench` and `python -m bench` (what `make bench` runs) both come here. A module with
`run(quick) -> dict` runs in this process; one without (its own `main`, e.g. bench.link,
bench.virtual) runs as `python -m bench.NAME [--quick] --json TMP` and its JSON is read back. A
benchmark that fails is reported in the table and the JSON, and the others still run.
Nothing here asserts a time: these are measurements, not tests.
"""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from bench import machine

# In order of cost: the in-process cores first, the real-process runs last.
ALL = (
    "planning",
    "servo_step",
    "ipc1_tick",
    "sim",
    "link",
    "drive",
    "floor",
    "sonar",
    "virtual",
    "system",
    "flood",
    "platform",
    "viewers",
    "console",
)
# Run only when named (`omnilab bench soak --minutes 30`): they take as long as they are told.
ON_REQUEST = ("soak",)


def run_one(name: str, quick: bool, **options: Any) -> dict[str, Any]:
    """One benchmark's result (or {"error": ...}), with its wall time; `options` go to its
    `run` (the soak's `minutes`)."""
    t0 = time.monotonic()
    try:
        module = importlib.import_module(f"bench.{name}")
        run = getattr(module, "run", None)
        if callable(run):
            result: dict[str, Any] = run(quick, **options)
        else:
            result = _subprocess(name, quick)
    except Exception as exc:  # a broken benchmark must not hide the others' figures
        result = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    result["bench_wall_s"] = time.monotonic() - t0
    return result


def _subprocess(name: str, quick: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{name}.json"
        argv = [sys.executable, "-m", f"bench.{name}", "--json", str(out)]
        if quick:
            argv.append("--quick")
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=900)
        if proc.returncode != 0 or not out.exists():
            tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-15:])
            raise RuntimeError(f"python -m bench.{name} exited {proc.returncode}:\n{tail}")
        data: dict[str, Any] = json.loads(out.read_text())
        return data


def rows(name: str, result: dict[str, Any]) -> Iterator[tuple[str, str, str, str]]:
    """(benchmark, figure, value, limit) rows for the table."""
    if "error" in result:
        yield name, "error", result["error"].splitlines()[0][:60], ""
        return
    figures = result.get("figures")
    if isinstance(figures, dict):  # bench.system's explicit figures
        for label, f in figures.items():
            mark = {True: " ok", False: " OVER", None: ""}[f.get("ok")]
            limit = "" if f.get("limit") is None else f"{_fmt(f['limit'])} {f['unit']}"
            yield (
                name,
                label,
                f"{_fmt(f.get('value'))} {f['unit']}{mark}",
                f"{limit} ({f['limit_text']})",
            )
        return
    if name == "virtual" and isinstance(result.get("speedup"), dict):
        s = result["speedup"]
        target = result.get("target_speedup", 20.0)
        yield name, "speed-up (wall)", f"{_fmt(s.get('speedup_wall'))}x", f"at least {target}x"
        yield name, "speed-up (CPU)", f"{_fmt(s.get('speedup_cpu'))}x", f"at least {target}x"
        return
    # Other modules: one row per dict that holds a `limit...` key: its numbers, then the limit.
    for path, d in _dicts(result, name):
        limits = {k: v for k, v in d.items() if "limit" in k}
        if not limits:
            continue
        values: list[str] = []
        for k, v in d.items():
            if "limit" in k or isinstance(v, bool):
                continue
            if isinstance(v, (int, float)):
                values.append(f"{k}={_fmt(v)}")
            elif isinstance(v, dict) and {"p50", "p99"} <= v.keys():
                values.append(f"{k}: p50 {_fmt(v['p50'])} p99 {_fmt(v['p99'])}")
        limit_text = "; ".join(f"{k}={_fmt(v)}" for k, v in limits.items())
        label = path.split(".", 1)[1] if "." in path else path
        yield name, label, ", ".join(values[:5]), limit_text


def _dicts(obj: Any, path: str) -> Iterator[tuple[str, dict[str, Any]]]:
    if isinstance(obj, dict):
        yield path, obj
        for k, v in obj.items():
            yield from _dicts(v, f"{path}.{k}")
    elif isinstance(obj, list) and len(obj) <= 8:
        for i, v in enumerate(obj):
            yield from _dicts(v, f"{path}[{i}]")


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.4g}"
    return str(v)


def print_table(results: dict[str, dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="omnilab benchmarks (figures next to their limits)")
    for col in ("benchmark", "figure", "value", "limit"):
        table.add_column(col, overflow="fold")
    for name, result in results.items():
        for row in rows(name, result):
            table.add_row(*row)
    # A pipe or a file gets a wide table; a terminal its own width.
    Console(width=None if sys.stdout.isatty() else 160).print(table)


def main(argv: Sequence[str] | None = None, prog: str = "python -m bench") -> int:
    import argparse

    parser = argparse.ArgumentParser(prog=prog, description=__doc__)
    add_arguments(parser)
    return run_all(parser.parse_args(argv))


def add_arguments(parser: Any) -> None:
    parser.add_argument("--quick", action="store_true", help="short runs (a smoke test)")
    parser.add_argument("--json", metavar="FILE", default=None, help="write every result here")
    parser.add_argument(
        "--only", metavar="NAME", action="append", choices=ALL, help="run only these (repeat)"
    )
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"run only these: {', '.join(ALL + ON_REQUEST)} ({', '.join(ON_REQUEST)}: only so)",
    )
    parser.add_argument(
        "--minutes", type=float, default=None, help="how long the soak runs (default 30, quick 2)"
    )


def run_all(args: Any) -> int:
    names = [*(getattr(args, "names", None) or []), *(args.only or [])] or list(ALL)
    unknown = [n for n in names if n not in ALL + ON_REQUEST]
    if unknown:
        print(
            f"unknown benchmark {unknown[0]!r}; known: {', '.join(ALL + ON_REQUEST)}",
            file=sys.stderr,
        )
        return 2
    results: dict[str, dict[str, Any]] = {}
    for name in names:
        print(f"bench {name}{' (quick)' if args.quick else ''} ...", file=sys.stderr, flush=True)
        options = (
            {"minutes": args.minutes} if name == "soak" and getattr(args, "minutes", None) else {}
        )
        results[name] = run_one(name, args.quick, **options)
    print_table(results)
    doc = {"machine": machine(), "quick": bool(args.quick), "results": results}
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float) + "\n")
    failed = [n for n, r in results.items() if "error" in r]
    if failed:
        print(f"benchmarks that failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
