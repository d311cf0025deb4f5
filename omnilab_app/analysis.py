"""Looking at a recording: CSV export and PNG figures (matplotlib, Agg backend).

Pure functions of a loaded recording (`omnilab.recording.load_recording`: topic -> messages),
so the figures are the same whether the file came from `omnilab run`, a `record` task or a
test. Times on the figures are seconds since the recording's first message.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from omnilab.errors import UsageError
from omnilab.recording import load_recording

# -- CSV ------------------------------------------------------------------------------------------


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts and lists as dotted columns: {"pose": {"x": 1}} -> {"pose.x": 1}."""
    out: dict[str, Any] = {}
    if isinstance(value, Mapping):
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(value, (list, tuple)):
        if not value and prefix:
            out[prefix] = ""
        for i, v in enumerate(value):
            out.update(flatten(v, f"{prefix}.{i}" if prefix else str(i)))
    else:
        out[prefix or "value"] = value
    return out


def csv_name(topic: str) -> str:
    """The CSV file of a topic: '/odometry/pose' -> 'odometry.pose.csv'."""
    return topic.strip("/").replace("/", ".") + ".csv"


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return int(v)
    return v


def export_csv(path: str | Path, out_dir: str | Path) -> list[Path]:
    """One CSV per channel with a header row (the union of the flattened fields, `t` first)."""
    data = load_recording(path)
    target = Path(out_dir)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create {target}: {exc.strerror or exc}") from None
    written: list[Path] = []
    for topic in sorted(data):
        rows = [flatten(m) for m in data[topic]]
        header: dict[str, None] = {"t": None} if any("t" in r for r in rows) else {}
        for r in rows:
            for k in r:
                header.setdefault(k, None)
        file = target / csv_name(topic)
        with file.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(header))
            for r in rows:
                w.writerow([_cell(r.get(k)) for k in header])
        written.append(file)
    return written


# -- series -------------------------------------------------------------------------------------


# Faster than any motion between two samples (0.8 m/s at 10 ms is 8 mm): a jump, not travel [m].
JUMP_M = 0.2


@dataclass(frozen=True)
class PoseSeries:
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray

    @classmethod
    def of(cls, messages: Sequence[Mapping[str, Any]]) -> PoseSeries:
        rows = [
            (m["t"], m["x"], m["y"], m["heading"])
            for m in messages
            if all(isinstance(m.get(k), (int, float)) for k in ("t", "x", "y", "heading"))
        ]
        arr = np.array(rows, dtype=float).reshape(-1, 4)
        return cls(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3])

    def __len__(self) -> int:
        return len(self.t_s)

    def jumps(self, gap_m: float = JUMP_M) -> np.ndarray:
        """Indices i where the pose jumped between samples i-1 and i (an odometer set by `pose`)."""
        if len(self) < 2:
            return np.zeros(0, dtype=int)
        step = np.hypot(np.diff(self.x_m), np.diff(self.y_m))
        return np.flatnonzero(step > gap_m) + 1

    def drawable(self, gap_m: float = JUMP_M) -> tuple[np.ndarray, np.ndarray]:
        """x, y with a NaN at each jump, so a plot does not draw the jump as travel."""
        cut = self.jumps(gap_m)
        return np.insert(self.x_m, cut, np.nan), np.insert(self.y_m, cut, np.nan)

    def speed(self, window_s: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t mid, speed [m/s], yaw rate [rad/s]) by differences across about `window_s`.

        A 10 ms sample is taken at the tick's scheduled time, and a late tick catches up with
        the next one: single-step differences of a loaded run's odometry spike; a 50 ms base
        (5 samples) shows the profile. Coarser series (reports) use their own spacing.
        """
        if len(self) < 2:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        step = float(np.median(np.diff(self.t_s)))
        k = max(1, round(window_s / step)) if step > 0 else 1
        k = min(k, len(self) - 1)
        dt = self.t_s[k:] - self.t_s[:-k]
        ok = dt > 1e-9
        dx = (self.x_m[k:] - self.x_m[:-k])[ok]
        dy = (self.y_m[k:] - self.y_m[:-k])[ok]
        dh = np.unwrap(self.heading_rad)
        dh = (dh[k:] - dh[:-k])[ok]
        mid = ((self.t_s[k:] + self.t_s[:-k]) / 2)[ok]
        return mid, np.hypot(dx, dy) / dt[ok], dh / dt[ok]

    def at(self, t_s: float) -> tuple[float, float] | None:
        """Position at `t_s` (linear interpolation), None outside the series."""
        if len(self) == 0 or t_s < self.t_s[0] - 0.5 or t_s > self.t_s[-1] + 0.5:
            return None
        return float(np.interp(t_s, self.t_s, self.x_m)), float(np.interp(t_s, self.t_s, self.y_m))


@dataclass(frozen=True)
class Marks:
    """What the figures mark: pause intervals, e-stops, replans (times in s)."""

    pauses: list[tuple[float, float]]
    estops: list[float]
    replans: list[float]

    @classmethod
    def of(cls, events: Sequence[Mapping[str, Any]], t_end_s: float) -> Marks:
        pauses: list[tuple[float, float]] = []
        estops: list[float] = []
        replans: list[float] = []
        start: float | None = None
        for e in events:
            kind, t = e.get("kind"), float(e.get("t", 0.0))
            if kind == "pause" and start is None:
                start = t
            elif kind in ("resume", "mission_aborted", "mission_done") and start is not None:
                pauses.append((start, t))
                start = None
            elif kind == "estop":
                estops.append(t)
            elif kind == "replan":
                replans.append(t)
        if start is not None:
            pauses.append((start, t_end_s))
        return cls(pauses, estops, replans)


def _gapped(t: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """Insert NaN where samples stop for a while (a plan waiting), so no line bridges the gap."""
    if len(t) < 3:
        return (t, *ys)
    dt = np.diff(t)
    gap = np.flatnonzero(dt > 10 * float(np.median(dt)))
    if gap.size == 0:
        return (t, *ys)
    t2 = np.insert(t, gap + 1, (t[gap] + t[gap + 1]) / 2)
    return (t2, *(np.insert(np.asarray(y, dtype=float), gap + 1, np.nan) for y in ys))


def _t0(data: Mapping[str, Sequence[Mapping[str, Any]]]) -> float:
    ts = [float(m["t"]) for msgs in data.values() for m in msgs[:1] if "t" in m]
    return min(ts) if ts else 0.0


def _t_end(data: Mapping[str, Sequence[Mapping[str, Any]]]) -> float:
    ts = [float(m["t"]) for msgs in data.values() for m in msgs[-1:] if "t" in m]
    return max(ts) if ts else 0.0


# -- figures ------------------------------------------------------------------------------------


def _mark(ax: Any, marks: Marks, t0: float) -> None:
    """Pauses as shaded spans, e-stops as red lines, replans as dotted lines."""
    for i, (a, b) in enumerate(marks.pauses):
        ax.axvspan(a - t0, b - t0, color="orange", alpha=0.2, label="pause" if i == 0 else None)
    for i, t in enumerate(marks.estops):
        ax.axvline(t - t0, color="red", lw=1.5, label="e-stop" if i == 0 else None)
    for i, t in enumerate(marks.replans):
        ax.axvline(t - t0, color="purple", lw=0.8, ls=":", label="replan" if i == 0 else None)


def _draw_world(ax: Any, world: Mapping[str, Any]) -> None:
    from matplotlib.patches import Circle, Polygon

    first = True
    for s in world.get("shapes", []):
        kind = s.get("kind")
        label = "obstacles (at the start)" if first else None
        if kind == "wall":
            (ax_, ay), (bx, by) = s["a_m"], s["b_m"]
            ax.plot([ax_, bx], [ay, by], color="0.25", lw=3, label=label, solid_capstyle="butt")
        elif kind == "box":
            (cx, cy), (sx, sy) = s["center_m"], s["size_m"]
            a = math.radians(float(s.get("angle_deg", 0.0)))
            c, sn = math.cos(a), math.sin(a)
            corners = [
                (cx + c * u - sn * v, cy + sn * u + c * v)
                for u, v in (
                    (-sx / 2, -sy / 2),
                    (sx / 2, -sy / 2),
                    (sx / 2, sy / 2),
                    (-sx / 2, sy / 2),
                )
            ]
            ax.add_patch(Polygon(corners, closed=True, color="0.55", label=label))
        elif kind == "circle":
            (cx, cy), r = s["center_m"], float(s["radius_m"])
            ax.add_patch(Circle((cx, cy), r, color="0.55", label=label))
        else:
            continue
        first = False


def _heading_ticks(ax: Any, p: PoseSeries, color: str, every_s: float = 1.0) -> None:
    """Short arrows showing the heading along a path, one per `every_s`."""
    if len(p) < 2:
        return
    t_next = p.t_s[0]
    idx = []
    for i, t in enumerate(p.t_s):
        if t >= t_next:
            idx.append(i)
            t_next = t + every_s
    idx.append(len(p) - 1)
    ii = np.array(idx)
    ax.quiver(
        p.x_m[ii],
        p.y_m[ii],
        np.cos(p.heading_rad[ii]),
        np.sin(p.heading_rad[ii]),
        color=color,
        angles="xy",
        scale_units="width",
        scale=40,
        width=0.003,
        alpha=0.8,
    )


def plot_path(data: Mapping[str, Sequence[Mapping[str, Any]]], out: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 7))
    world = data.get("/world")
    if world:
        _draw_world(ax, world[-1])
    styles = (
        ("/odometry", "odometry (IPC-1)", "tab:green", "-", 1.5),
        ("/truth", "truth (world)", "black", "-", 1.0),
        ("/plan", "plan", "tab:blue", "--", 1.5),  # last: on top
    )
    series: dict[str, PoseSeries] = {}
    for topic, label, color, ls, lw in styles:
        if data.get(topic):
            p = PoseSeries.of(data[topic])
            series[topic] = p
            ax.plot(*p.drawable(), ls, color=color, lw=lw, label=label)
            _heading_ticks(ax, p, color)
    ref = series.get("/truth") or series.get("/odometry")
    if ref is not None and len(ref):
        ax.plot(ref.x_m[0], ref.y_m[0], "o", color="tab:green", ms=8, label="start")
        ax.plot(ref.x_m[-1], ref.y_m[-1], "s", color="tab:red", ms=8, label="end")
        marks = Marks.of(data.get("/events", []), _t_end(data))
        for i, (a, _) in enumerate(marks.pauses):
            xy = ref.at(a)
            if xy:
                ax.plot(*xy, "D", color="orange", ms=8, label="pause" if i == 0 else None)
        for i, t in enumerate(marks.estops):
            xy = ref.at(t)
            if xy:
                ax.plot(*xy, "X", color="red", ms=11, label="e-stop" if i == 0 else None)
    if "/odometry" in series and "/truth" in series:
        o, tr = series["/odometry"], series["/truth"]
        dx = o.x_m[-1] - tr.x_m[-1]
        dy = o.y_m[-1] - tr.y_m[-1]
        title = f"Path: final odometry - truth = {1000 * math.hypot(dx, dy):.1f} mm"
        if len(o.jumps()):
            title += " (the odometer was set during the run)"
        ax.set_title(title)
    else:
        ax.set_title("Path")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_velocity(data: Mapping[str, Sequence[Mapping[str, Any]]], out: Path) -> Path:
    import matplotlib.pyplot as plt

    t0 = _t0(data)
    marks = Marks.of(data.get("/events", []), _t_end(data))
    fig, (ax_v, ax_w) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for topic, label, color, ls in (
        ("/odometry", "odometry", "tab:green", "-"),
        ("/truth", "truth", "black", "-"),
        ("/plan", "plan", "tab:blue", "--"),  # last: on top
    ):
        if not data.get(topic):
            continue
        msgs = data[topic]
        if all(isinstance(m.get(k), (int, float)) for m in msgs for k in ("vx", "vy", "omega")):
            # The world's own velocity: exact, where differences of receive times would jitter.
            t = np.array([float(m["t"]) for m in msgs])
            v = np.array([math.hypot(m["vx"], m["vy"]) for m in msgs])
            w = np.array([float(m["omega"]) for m in msgs])
        else:
            t, v, w = PoseSeries.of(msgs).speed()
        lw = 1.6 if topic == "/plan" else 1.1
        t, v, w = _gapped(t, v, w)
        ax_v.plot(t - t0, v, ls, color=color, lw=lw, label=label)
        ax_w.plot(t - t0, np.degrees(w), ls, color=color, lw=lw, label=label)
    for ax in (ax_v, ax_w):
        _mark(ax, marks, t0)
        ax.grid(True, alpha=0.3)
    ax_v.set_ylabel("speed [m/s]")
    ax_w.set_ylabel("yaw rate [deg/s]")
    ax_w.set_xlabel("time [s]")
    ax_v.set_title("Velocity profile against the plan")
    ax_v.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _wheel_rows(
    data: Mapping[str, Sequence[Mapping[str, Any]]],
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(names, t, target, position) from /wheels (10 ms) or, failing that, /report (200 ms)."""
    rows: list[tuple[float, list[float], list[float]]] = []
    names: list[str] = []
    for m in data.get("/wheels", []):
        rows.append((float(m["t"]), list(m["target_rad"]), list(m["position_rad"])))
    if not rows:
        for m in data.get("/report", []):
            w = m.get("wheels")
            if isinstance(w, Mapping) and w.get("target_rad") and w.get("position_rad"):
                rows.append((float(m["t"]), list(w["target_rad"]), list(w["position_rad"])))
                names = list(w.get("names", names))
    n = min((min(len(a), len(b)) for _, a, b in rows), default=0)
    names = (names or [f"wheel {i + 1}" for i in range(n)])[:n]
    t = np.array([r[0] for r in rows])
    target = np.array([r[1][:n] for r in rows]).reshape(-1, n)
    position = np.array([r[2][:n] for r in rows]).reshape(-1, n)
    return names, t, target, position


def plot_wheels(data: Mapping[str, Sequence[Mapping[str, Any]]], out: Path) -> Path:
    import matplotlib.pyplot as plt

    t0 = _t0(data)
    marks = Marks.of(data.get("/events", []), _t_end(data))
    names, t, target, position = _wheel_rows(data)
    fig, (ax_a, ax_e) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
    for i, name in enumerate(names):
        c = colors[i % len(colors)]
        ax_a.plot(t - t0, target[:, i], "--", color=c, lw=1.0, label=f"{name} target")
        ax_a.plot(t - t0, position[:, i], "-", color=c, lw=1.2, label=f"{name} measured")
        ax_e.plot(t - t0, 1000 * (target[:, i] - position[:, i]), color=c, lw=1.2, label=name)
    for ax in (ax_a, ax_e):
        _mark(ax, marks, t0)
        ax.grid(True, alpha=0.3)
    ax_a.set_ylabel("wheel angle [rad]")
    ax_e.set_ylabel("following error [mrad]")
    ax_e.ticklabel_format(axis="y", useOffset=False)
    ax_e.set_xlabel("time [s]")
    src = "/wheels" if data.get("/wheels") else "/report"
    ax_a.set_title(f"Wheel tracking ({src})" if names else "Wheel tracking: no wheel data")
    if names:
        ax_a.legend(loc="upper left", fontsize=7, ncol=len(names))
        ax_e.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_sonar(data: Mapping[str, Sequence[Mapping[str, Any]]], out: Path) -> Path:
    import matplotlib.pyplot as plt

    t0 = _t0(data)
    marks = Marks.of(data.get("/events", []), _t_end(data))
    scans = list(data.get("/sonar", []))
    if not scans:  # fall back on the report's sonar section
        for m in data.get("/report", []):
            if isinstance(m.get("sonar"), list):
                scans.append(
                    {
                        "t": m["t"],
                        "ranges_m": [s.get("range_m") for s in m["sonar"]],
                        "valid": [bool(s.get("valid")) for s in m["sonar"]],
                    }
                )
    n = max((len(s.get("ranges_m", [])) for s in scans), default=0)
    fig, ax = plt.subplots(figsize=(9, 5))
    cmap = plt.get_cmap("tab10")
    for i in range(n):
        t, r, bad_t = [], [], []
        for s in scans:
            ranges, valid = s.get("ranges_m", []), s.get("valid", [])
            if i >= len(ranges):
                continue
            ok = i < len(valid) and valid[i] and isinstance(ranges[i], (int, float))
            if ok:
                t.append(float(s["t"]) - t0)
                r.append(float(ranges[i]))
            else:
                bad_t.append(float(s["t"]) - t0)
                t.append(float(s["t"]) - t0)
                r.append(math.nan)  # a gap in the line where there is no valid echo
        ax.plot(t, r, ".-", color=cmap(i), ms=2.5, lw=0.8, label=f"sonar {i}")
        if bad_t:
            ax.plot(bad_t, [-0.05 - 0.04 * i] * len(bad_t), "|", color=cmap(i), ms=4)
    _mark(ax, marks, t0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("range [m] (ticks below 0: no valid echo)")
    ax.set_title("Sonar ranges" if n else "Sonar ranges: no sonar data")
    ax.grid(True, alpha=0.3)
    if n:
        ax.legend(loc="upper right", fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_flight(record: Mapping[str, Any], out: Path) -> Path:
    """IPC-1's flight record of an e-stop (ipc1_control/flight.py): per wheel the duty, the
    motor current and the following error, and the world's lag, over the time to the e-stop."""
    import matplotlib.pyplot as plt

    cols = record.get("columns") or {}
    wheels = [str(w) for w in record.get("wheels", [])]
    t = np.asarray(cols.get("t_s", []), dtype=float) - float(record.get("t", 0.0))
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    ax_d, ax_i, ax_e, ax_l = axes
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
    for k, w in enumerate(wheels):
        c = colors[k % len(colors)]
        ax_d.plot(t, cols.get(f"duty_{w}", []), color=c, lw=1.0, label=w)
        ax_i.plot(t, cols.get(f"current_a_{w}", []), color=c, lw=1.0, label=w)
        target = np.asarray(cols.get(f"target_rad_{w}", []), dtype=float)
        position = np.asarray(cols.get(f"position_rad_{w}", []), dtype=float)
        if len(target) == len(position) == len(t):
            ax_e.plot(t, 1000 * (target - position), color=c, lw=1.0, label=w)
    ax_l.plot(t, cols.get("lag_ticks", []), color="tab:gray", lw=1.0, label="world lag")
    held = np.asarray(cols.get("controller_dt_s", []), dtype=float) == 0.0
    if len(held) == len(t) and held.any():
        ax_l.plot(t[held], np.zeros(int(held.sum())), "|", color="tab:red", ms=6, label="held")
    for ax, label in zip(
        axes, ("duty", "motor current [A]", "following error [mrad]", "ticks"), strict=True
    ):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.axvline(0.0, color="red", lw=1.0, ls="--")
        ax.legend(loc="upper left", fontsize=7, ncol=max(1, len(wheels)))
    ax_l.set_xlabel("time to the e-stop [s]")
    reason, message = record.get("reason", ""), record.get("message", "")
    ax_d.set_title(f"Flight record of an e-stop ({reason})\n{message}", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_flight(record: Mapping[str, Any], out_dir: Path, stem: str) -> tuple[Path, Path]:
    """A flight record (ipc1_control/flight.py, as a dict) as `out_dir/stem.json` and its
    figure `out_dir/stem.png`: what `omnilab blackbox` and an `omnilab run` that ended in an
    e-stop leave."""
    import matplotlib

    matplotlib.use("Agg")
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / f"{stem}.json"
    json_path.write_text(json.dumps(record) + "\n")
    return json_path, plot_flight(record, out_dir / f"{stem}.png")


def plot_blackbox(data: Mapping[str, Sequence[Mapping[str, Any]]], out: Path) -> Path:
    """The last e-stop's flight record in a recording (`/blackbox`)."""
    records = data.get("/blackbox", [])
    if not records:
        raise UsageError("the recording has no /blackbox: no e-stop happened while it ran")
    return plot_flight(records[-1], out)


FIGURES = {
    "path": plot_path,
    "velocity": plot_velocity,
    "wheels": plot_wheels,
    "sonar": plot_sonar,
    "blackbox": plot_blackbox,
}


def plot_recording(
    path: str | Path, out_dir: str | Path, which: Iterable[str] | None = None
) -> list[Path]:
    """Write the figures of a recording as PNGs into `out_dir`; return their paths. By default
    every figure, the flight record only when an e-stop left one."""
    import matplotlib

    matplotlib.use("Agg")
    data = load_recording(path)
    if not data:
        raise UsageError(f"{path}: the recording has no messages")
    target = Path(out_dir)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create {target}: {exc.strerror or exc}") from None
    stem = Path(path).stem
    if which is None:
        which = [name for name in FIGURES if name != "blackbox" or data.get("/blackbox")]
    return [FIGURES[name](data, target / f"{stem}_{name}.png") for name in which]
