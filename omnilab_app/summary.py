"""The end of a run, one way for both runs: `omnilab run` (three processes) and `--virtual`.

Both build a `RunSummary` with `make_summary` and print it with `print_summary`, and both name
the failure with `ending_failure`, so a mission that fails the same way ends with the same line
in either run (an e-stop aborts the mission first and announces itself after, so the first
failing event is not the cause: the most severe one is).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from omnilab.geometry import wrap_angle

# Failure events, most severe first: an e-stop is the cause of the mission_aborted it brings.
FAIL_EVENTS = ("estop", "task_failed", "mission_aborted")
LINK_KEYS = (
    "frames_good",
    "crc_errors",
    "framing_errors",
    "gaps",
    "lost_frames",
    "duplicates",
    "reordered",
    "resyncs",
    "retransmits",
    "commands_failed",
)
EXIT_DONE = 0
EXIT_FAILED = 1
# Facts only a virtual clock has: left out of a real run's summary.json.
VIRTUAL_ONLY = ("simulated_s", "wall_s", "speedup", "seed", "recording_dropped")


def ending_failure(events: Iterable[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The failure that ended a run: the most severe failure event, the first of equals."""
    failures = [e for e in events if e.get("event") in FAIL_EVENTS]
    if not failures:
        return None
    return min(failures, key=lambda e: FAIL_EVENTS.index(str(e.get("event"))))


def failure_result(event: Mapping[str, Any]) -> str:
    """The summary's result line for a failure event: `estop: overload on wheel w1: ...`."""
    kind = str(event.get("event"))
    return f"{kind}: {event.get('message') or event.get('reason') or kind}"


@dataclass
class RunSummary:
    """What a run ended with: summary.json's fields (docs/RUN.md), in either run."""

    completed: bool
    result: str  # why it ended: "mission completed", "estop: ...", "timeout: ..."
    task_file: str
    duration_s: float | None  # from mission_start to the end [s] (simulated in a virtual run)
    odometer: dict[str, float]  # IPC-1's odometer at the end {x [m], y [m], heading [rad]}
    truth: dict[str, float]  # the world's ground truth at the end
    difference: dict[str, float]  # odometer - truth {x_m, y_m, distance_m, heading_rad}
    distance_m: float  # odometer path length [m]
    pauses: int
    replans: int
    estops: int
    link: dict[str, dict[str, Any]]  # role -> state and counters of that end of the line
    run_dir: str | None = None
    record: str | None = None
    blackbox: str | None = None  # the e-stop's flight record (JSON, a PNG beside it), if any
    virtual: bool = False
    faults: str = ""  # the fault profile given (--faults), "" for none
    exit_code: int = EXIT_FAILED
    simulated_s: float = 0.0  # all simulated time, start-up included [s]
    wall_s: float = 0.0  # wall-clock time of the same [s]
    speedup: float = 0.0  # simulated_s / wall_s
    seed: int | None = None
    recording_dropped: int = 0
    events: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, as summary.json (events left out: they are in the recording)."""
        out = dataclasses.asdict(self)
        out.pop("events")
        if not self.virtual:
            for key in VIRTUAL_ONLY:
                out.pop(key)
        return out

    def text(self) -> str:
        """A few lines for logs and tests (the command line prints `print_summary`'s table)."""
        o, t, d = self.odometer, self.truth, self.difference
        lines = [f"{'completed' if self.completed else 'NOT completed'}: {self.result}"]
        if self.virtual:
            lines.append(
                f"simulated {self.simulated_s:.2f} s in {self.wall_s:.2f} s wall: "
                f"{self.speedup:.1f}x real time (virtual clock)"
            )
        lines += [
            f"odometer x {o['x']:+.4f} m, y {o['y']:+.4f} m, heading "
            f"{math.degrees(o['heading']):+.2f} deg",
            f"truth    x {t['x']:+.4f} m, y {t['y']:+.4f} m, heading "
            f"{math.degrees(t['heading']):+.2f} deg",
            f"odometer - truth {d['distance_m'] * 1000:.1f} mm, "
            f"{math.degrees(d['heading_rad']):+.2f} deg; distance {self.distance_m:.3f} m",
            f"pauses {self.pauses}, replans {self.replans}, e-stops {self.estops}",
        ]
        for role, stats in self.link.items():
            lines.append(f"link at {role}: " + ", ".join(f"{k} {v}" for k, v in stats.items()))
        return "\n".join(lines)


def _pose(x: float, y: float, heading: float) -> dict[str, float]:
    return {"x": x, "y": y, "heading": heading}


def make_summary(
    *,
    completed: bool,
    result: str,
    task_file: str,
    duration_s: float | None,
    odometer: tuple[float, float, float],
    truth: tuple[float, float, float],
    distance_m: float,
    events: list[dict[str, Any]],
    mission_replans: int,
    link_stats: Mapping[str, Mapping[str, Any]],
    **extra: Any,
) -> RunSummary:
    """A run's summary from what both runs know at the end: poses as (x [m], y [m], heading
    [rad]), the events seen, the mission's replan count, each end's link statistics; `extra`
    sets the remaining fields (run_dir, record, virtual, faults, the virtual clock's facts)."""
    kinds = [e.get("event") for e in events]
    dx, dy = odometer[0] - truth[0], odometer[1] - truth[1]
    return RunSummary(
        completed=completed,
        result=result,
        task_file=task_file,
        duration_s=duration_s,
        odometer=_pose(*odometer),
        truth=_pose(*truth),
        difference={
            "x_m": dx,
            "y_m": dy,
            "distance_m": math.hypot(dx, dy),
            "heading_rad": wrap_angle(odometer[2] - truth[2]),
        },
        distance_m=distance_m,
        pauses=kinds.count("pause"),
        replans=max(kinds.count("replan"), mission_replans),
        estops=kinds.count("estop"),
        link={
            role: {k: s.get(k) for k in ("state", *LINK_KEYS) if k in s}
            for role, s in sorted(link_stats.items())
        },
        events=list(events),
        exit_code=EXIT_DONE if completed else EXIT_FAILED,
        **extra,
    )


def print_summary(summary: RunSummary) -> None:
    """The summary as the command line's table (rich), with the virtual clock's line if any."""
    from rich.console import Console
    from rich.table import Table

    def num(v: Any, fmt: str) -> str:
        return format(v, fmt) if isinstance(v, (int, float)) and math.isfinite(v) else "-"

    def deg(v: Any) -> Any:
        return math.degrees(v) if isinstance(v, (int, float)) else None

    def pose(p: dict[str, Any]) -> str:
        x, y, h = num(p.get("x"), ".4f"), num(p.get("y"), ".4f"), num(deg(p.get("heading")), ".2f")
        return f"x {x} m, y {y} m, heading {h} deg"

    s, d = summary, summary.difference
    table = Table(title="omnilab run", show_header=False)
    table.add_column("what", style="bold")
    table.add_column("value")
    style = "green" if s.completed else "red"
    table.add_row("result", f"[{style}]{s.result}[/{style}]")
    table.add_row("task file", s.task_file)
    table.add_row("duration", f"{num(s.duration_s, '.2f')} s")
    table.add_row("odometer pose", pose(s.odometer))
    table.add_row("true pose", pose(s.truth))
    table.add_row(
        "odometer - truth",
        f"{num(1000 * d['distance_m'], '.1f')} mm (dx {num(1000 * d['x_m'], '.1f')}, "
        f"dy {num(1000 * d['y_m'], '.1f')} mm), heading {num(deg(d['heading_rad']), '.2f')} deg",
    )
    table.add_row("distance", f"{num(s.distance_m, '.3f')} m")
    table.add_row("pauses / replans / e-stops", f"{s.pauses} / {s.replans} / {s.estops}")
    for role, stats in s.link.items():
        table.add_row(f"link at {role}", ", ".join(f"{k} {v}" for k, v in stats.items()))
    table.add_row("logs", str(s.run_dir))
    if s.blackbox:
        table.add_row("flight record", f"{s.blackbox} (the servo's last 2 s before the e-stop)")
    if s.record:
        table.add_row("recording", s.record)
    out = Console(file=sys.stdout, width=120)
    out.print(table)
    if s.virtual:
        print(
            f"virtual clock: {s.simulated_s:.2f} s simulated in {s.wall_s:.2f} s wall, "
            f"{s.speedup:.1f}x real time (seed {s.seed})"
        )
