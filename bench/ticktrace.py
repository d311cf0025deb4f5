"""What the late ticks of a real run had in common, from the hosts' tick traces.

A host's report says how late its ticks were (percentiles, a histogram, each overrun's blame);
it cannot say what the late ones shared. Run the platform with `OMNILAB_TICK_TRACE=DIR` (for
example `OMNILAB_TICK_TRACE=/tmp/tr omnilab up`): each real host keeps every tick and every
offload stage (`omnilab.runtime.TickTrace`) and writes DIR/HOST-PID.npz when it stops. Then

    python -m bench.ticktrace DIR [--late-us 150] [--skip-s 3]

prints, per host, as JSON: the lateness figures; each task's time in the ticks it ran in; for
each set of tasks that ran together, how many ticks ran it and how many of them started late (a
task whose ticks are late more often than the others' is the suspect, or the tick's index:
`by_index_mod`, for the 10 ms tasks of a 1 kHz host); which offload work was running at the
deadline of the late ticks, beside how often it runs at any deadline (a report on the worker
holds the GIL when the tick wakes), and each offload stage's duration; and, the hosts of one
machine sharing its monotonic clock, how many of the other hosts' ticks were running at this
host's deadlines (`others_running`: on 2 cores, two real-time ticks running leave no CPU for
a third) and which (`other_host_running`). Late means more than `--late-us` past the deadline;
the first `--skip-s` seconds (start-up) are left out.
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from bench import percentiles


def load(path: Path) -> dict[str, Any]:
    """One trace file as arrays, with its task names and metadata."""
    with np.load(path) as data:
        out: dict[str, Any] = {k: data[k] for k in data.files}
    out["meta"] = json.loads(str(out["meta"]))
    return out


def _set_names(mask: int, names: list[str]) -> str:
    return "+".join(n for i, n in enumerate(names) if mask >> i & 1) or "(none)"


def analyse(
    trace: dict[str, Any],
    late_us: float = 150.0,
    skip_s: float = 3.0,
    others: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The figures described in the module docstring, for one host's trace; `others`: the
    other hosts' traces of the same run, by name."""
    deadline = trace["deadline_s"]
    # Start-up is in the trace only if its ring never wrapped (a run shorter than its size).
    wrapped = trace["meta"].get("ticks_total", deadline.size) > deadline.size
    keep = deadline >= (deadline[0] + (0.0 if wrapped else skip_s) if deadline.size else 0.0)
    deadline, late_us_all = deadline[keep], trace["late_s"][keep] * 1e6
    busy_us, ran = trace["busy_s"][keep] * 1e6, trace["ran"][keep]
    names = [str(n) for n in trace["task_names"]]
    is_late = late_us_all > late_us
    tick_s = float(trace["meta"].get("tick_s", 0.001))
    out: dict[str, Any] = {
        "host": trace["meta"].get("host"),
        "ticks": int(deadline.size),
        "window_s": float(deadline[-1] - deadline[0]) if deadline.size else 0.0,
        "late_us": percentiles(late_us_all, (50, 99, 99.9)) if deadline.size else {},
        f"late_over_{late_us:g}_us": int(is_late.sum()),
    }
    if not deadline.size:
        return out
    sets: dict[str, dict[str, Any]] = {}
    for mask in np.unique(ran):
        of = ran == mask
        sets[_set_names(int(mask), names)] = {
            "ticks": int(of.sum()),
            "late": int((of & is_late).sum()),
            "late_share": round(float((of & is_late).sum() / of.sum()), 4),
            "busy_us": percentiles(busy_us[of], (50, 99)),
        }
    out["by_task_set"] = dict(sorted(sets.items(), key=lambda kv: -kv[1]["late"]))
    task_s = trace["task_s"][keep] if "task_s" in trace else None
    if task_s is not None:
        out["task_us"] = {
            name: percentiles(task_s[ran >> np.uint64(i) & np.uint64(1) == 1, i] * 1e6, (50, 99))
            for i, name in enumerate(names[: task_s.shape[1]])
        }
    if others:
        out.update(_others_at(deadline, is_late, others))
    index = np.rint((deadline - deadline[0]) / tick_s).astype(np.int64)
    mod = 10
    out["by_index_mod"] = {
        f"{k} mod {mod}": {
            "late": int((is_late & (index % mod == k)).sum()),
            "late_p99_us": round(float(np.percentile(late_us_all[index % mod == k], 99)), 1),
        }
        for k in range(mod)
        if (index % mod == k).any()
    }
    out["offload_at_deadline"] = _offload_at(trace, deadline, is_late)
    return out


def _running_at(trace: dict[str, Any], at: np.ndarray) -> np.ndarray:
    """Whether one of `trace`'s ticks was running (woken, not done) at each time in `at`."""
    start = trace["deadline_s"] + trace["late_s"]
    end = start + trace["busy_s"]
    order = np.argsort(start)
    start, end = start[order], end[order]
    j = np.searchsorted(start, at, side="right") - 1
    return (j >= 0) & (end[np.maximum(j, 0)] > at)


def _others_at(
    deadline: np.ndarray, is_late: np.ndarray, others: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    running = {name: _running_at(t, deadline) for name, t in others.items() if t["busy_s"].size}
    count = np.sum(list(running.values()), axis=0) if running else np.zeros(deadline.size)
    return {
        "others_running": {
            str(k): {"ticks": int((count == k).sum()), "late": int(((count == k) & is_late).sum())}
            for k in range(len(running) + 1)
        },
        "other_host_running": {
            name: {
                "share_of_late": round(float((r & is_late).sum() / max(1, is_late.sum())), 4),
                "share_of_all": round(float(r.sum() / deadline.size), 4),
            }
            for name, r in running.items()
        },
    }


def _offload_at(trace: dict[str, Any], deadline: np.ndarray, is_late: np.ndarray) -> dict[str, Any]:
    """Per offloaded work: at how many late deadlines and at what share of all deadlines one
    of its stages was running, and its stages' durations."""
    stage_names = [str(n) for n in trace["stage_names"]]
    which, start, end = trace["stage_name"], trace["stage_start_s"], trace["stage_end_s"]
    if not start.size:
        return {}
    order = np.argsort(start)
    which, start, end = which[order], start[order], end[order]
    # The last stage that began at or before each deadline, and whether it was still running.
    j = np.searchsorted(start, deadline, side="right") - 1
    running = (j >= 0) & (end[np.maximum(j, 0)] > deadline)
    out: dict[str, Any] = {}
    for k, name in enumerate(stage_names):
        at = running & (which[np.maximum(j, 0)] == k)
        spans_us = (end - start)[which == k] * 1e6
        out[name] = {
            "at_late_deadlines": int((at & is_late).sum()),
            "share_of_late": round(float((at & is_late).sum() / max(1, is_late.sum())), 4),
            "share_of_all": round(float(at.sum() / deadline.size), 4),
            "stage_us": percentiles(spans_us, (50, 90)),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.ticktrace", description=__doc__)
    parser.add_argument("folder", type=Path, help="where the hosts wrote HOST-PID.npz")
    parser.add_argument("--late-us", type=float, default=150.0, help="late beyond this [us]")
    parser.add_argument("--skip-s", type=float, default=3.0, help="start-up left out [s]")
    args = parser.parse_args(argv)
    files = sorted(args.folder.glob("*.npz"))
    if not files:
        print(f"python -m bench.ticktrace: no *.npz tick traces in {args.folder}", file=sys.stderr)
        return 2
    traces: dict[str, dict[str, Any]] = {}
    for f in files:
        try:
            traces[f.name] = load(f)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:  # cut short, say
            print(
                f"python -m bench.ticktrace: {f}: not a tick trace ({exc}); left out",
                file=sys.stderr,
            )
    result = {
        name: analyse(trace, args.late_us, args.skip_s, _neighbours(name, traces))
        for name, trace in traces.items()
    }
    print(json.dumps(result, indent=2, default=float))
    return 0


def _neighbours(name: str, traces: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The other traces whose time spans overlap `name`'s (the same run), by host name, or by
    file name where one host left more than one (a restart)."""
    own = traces[name]["deadline_s"]
    if not own.size:
        return {}
    hosts = [t["meta"].get("host") for t in traces.values()]
    out: dict[str, dict[str, Any]] = {}
    for other, t in traces.items():
        span = t["deadline_s"]
        if other == name or not span.size or span[-1] < own[0] or span[0] > own[-1]:
            continue
        host = t["meta"].get("host")
        out[host if host and hosts.count(host) == 1 else other] = t
    return out


if __name__ == "__main__":
    sys.exit(main())
