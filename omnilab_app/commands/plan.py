"""`omnilab plan FILE --plot out.png`: draw what a task file will do before the robot does it.

Left, the planned path in the x-y plane (equal aspect, so an arc looks round), with start and end,
heading arrows and one colour per task; right, the profiles the interpolator will hand to the
servo: speed, world-frame vx / vy and turn rate over time, task boundaries marked. The figure is
drawn from the same Plans IPC-1 executes, sampled at every 10 ms period.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from omnilab.errors import UsageError
from omnilab.robot import Robot, load_robot
from omnilab_app.cli import add_robot_options
from omnilab_app.commands.check import _totals, add_start_option, start_pose

if TYPE_CHECKING:
    from missions.preview import Preview


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="task file (.task)")
    parser.add_argument(
        "--plot", metavar="PNG", default=None, help="output image (default: FILE's name .png)"
    )
    parser.add_argument(
        "--arrow-every", type=float, default=1.0, metavar="S", help="heading arrow interval [s]"
    )
    add_start_option(parser)
    add_robot_options(parser)


def run(args: argparse.Namespace) -> int:
    from missions import load_mission
    from missions.preview import preview

    robot = load_robot(args.robot, args.overrides)
    mission = load_mission(args.file, robot)
    result = preview(mission, robot, start_pose(args))
    out = Path(args.plot) if args.plot else Path(Path(args.file).with_suffix(".png").name)
    if args.arrow_every <= 0:
        raise UsageError(f"--arrow-every must be positive, got {args.arrow_every}")
    draw(result, robot, out, arrow_every_s=args.arrow_every)
    print(f"{args.file}: {_totals(result)}")
    print(f"wrote {out}")
    return 0


def sample(result: Preview) -> dict[str, np.ndarray]:
    """Every period of every plan: time, pose, world velocity, turn rate, task index."""
    t: list[float] = []
    x: list[float] = []
    y: list[float] = []
    h: list[float] = []
    vx: list[float] = []
    vy: list[float] = []
    w: list[float] = []
    task: list[int] = []
    for index, item in enumerate(result.items):
        clock = item.start_s
        for plan in item.plans:
            for k in range(plan.n_periods):
                pose = plan.pose_at(k)
                tw = plan.twist_at(k)
                c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
                t.append(clock + k * plan.period_s)
                x.append(pose.x_m)
                y.append(pose.y_m)
                h.append(pose.heading_rad)
                vx.append(c * tw.vx_m_s - s * tw.vy_m_s)
                vy.append(s * tw.vx_m_s + c * tw.vy_m_s)
                w.append(tw.omega_rad_s)
                task.append(index)
            clock += plan.duration_s
    return {
        "t": np.array(t),
        "x": np.array(x),
        "y": np.array(y),
        "heading": np.array(h),
        "vx": np.array(vx),
        "vy": np.array(vy),
        "omega": np.array(w),
        "task": np.array(task, dtype=int),
    }


def draw(result: Preview, robot: Robot, out: Path, *, arrow_every_s: float = 1.0) -> Path:
    """Write the path + profiles figure to `out` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig = plt.figure(figsize=(15, 8), dpi=110, layout="constrained")
    grid = fig.add_gridspec(3, 2, width_ratios=[1.05, 1.0])
    ax_path = fig.add_subplot(grid[:, 0])
    ax_speed = fig.add_subplot(grid[0, 1])
    ax_vxy = fig.add_subplot(grid[1, 1], sharex=ax_speed)
    ax_turn = fig.add_subplot(grid[2, 1], sharex=ax_speed)
    colours = plt.get_cmap("tab10").colors  # type: ignore[attr-defined]
    radius = robot.body.radius_m

    # --- path -----------------------------------------------------------------------------------
    start = result.start_pose
    end = result.end.pose
    ax_path.add_patch(Circle((start.x_m, start.y_m), radius, fill=False, ls=":", color="0.6"))
    ax_path.add_patch(Circle((end.x_m, end.y_m), radius, fill=False, ls=":", color="0.6"))
    motion = [i for i in result.items if i.plans]
    # One colour and one legend entry per statement line: a repeated move looks the same each pass.
    lines = sorted({i.line for i in motion})
    colour_of = {line: colours[n % len(colours)] for n, line in enumerate(lines)}
    passes = {line: sum(1 for i in motion if i.line == line) for line in lines}
    labelled: set[int] = set()
    next_arrow = 0.0
    arrows: list[tuple[float, float, float]] = []
    for item in motion:
        colour = colour_of[item.line]
        clock = item.start_s
        for plan in item.plans:
            poses = [plan.pose_at(k) for k in range(plan.n_periods + 1)]
            xs = [p.x_m for p in poses]
            ys = [p.y_m for p in poses]
            label = None
            if item.line not in labelled:
                times = f"  (x{passes[item.line]})" if passes[item.line] > 1 else ""
                label = f"L{item.line}: {item.statement}{times}"
            if plan.distance_m > 1e-9:
                ax_path.plot(xs, ys, color=colour, lw=2.2, label=label, solid_capstyle="round")
                labelled.add(item.line)
            elif plan.kind == "rotate" and plan.peak_turn_rate_rad_s > 0:
                ax_path.plot(
                    xs[:1], ys[:1], marker="o", ms=9, mfc="none", mew=2, color=colour,
                    label=label, ls="none",
                )  # fmt: skip
                labelled.add(item.line)
            for k in range(plan.n_periods + 1):
                if clock + k * plan.period_s >= next_arrow - 1e-9:
                    p = poses[k]
                    arrows.append((p.x_m, p.y_m, p.heading_rad))
                    next_arrow += arrow_every_s
            clock += plan.duration_s
    arrows.append((end.x_m, end.y_m, end.heading_rad))
    span = _span(result, radius)
    if arrows:
        a = np.array(arrows)
        length = 0.06 * span
        ax_path.quiver(
            a[:, 0], a[:, 1], np.cos(a[:, 2]) * length, np.sin(a[:, 2]) * length,
            angles="xy", scale_units="xy", scale=1.0, width=0.003, color="0.25", zorder=4,
        )  # fmt: skip
    ax_path.plot(
        start.x_m, start.y_m, "o", ms=15, mfc="none", mew=2.5, color="tab:green", zorder=5,
        label="start",
    )  # fmt: skip
    ax_path.plot(end.x_m, end.y_m, "s", color="tab:red", ms=8, zorder=6, label="end")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.grid(True, alpha=0.3)
    ax_path.set_xlabel("x [m]")
    ax_path.set_ylabel("y [m]")
    ax_path.set_title(f"planned path (arrows: heading every {arrow_every_s:g} s)")
    fig.suptitle(
        f"{Path(result.mission.source).name}: {result.duration_s:.2f} s, "
        f"{result.distance_m:.2f} m, peak {result.peak_speed_m_s:.2f} m/s, "
        f"{math.degrees(result.peak_turn_rate_rad_s):.0f} deg/s  ({robot.name})",
        fontsize=13,
    )
    handles, labels = ax_path.get_legend_handles_labels()
    if len(labels) > 16:  # a long mission: keep the legend readable (start, end stay)
        handles = [*handles[:13], handles[-2], handles[-1]]
        labels = [*labels[:12], f"... {len(labels) - 14} more", labels[-2], labels[-1]]
    ax_path.legend(handles, labels, loc="best", fontsize=8, framealpha=0.85)

    # --- profiles -------------------------------------------------------------------------------
    s = sample(result)
    t = np.append(s["t"], result.duration_s)  # step plots: each value holds for its period

    def step(ax: plt.Axes, values: np.ndarray, **kw: object) -> None:
        ax.stairs(values, t, baseline=None, **kw)  # type: ignore[arg-type]

    if len(s["t"]):
        step(ax_speed, np.hypot(s["vx"], s["vy"]), color="tab:blue", lw=1.6, label="|v|")
        step(ax_vxy, s["vx"], color="tab:orange", lw=1.4, label="vx (world)")
        step(ax_vxy, s["vy"], color="tab:purple", lw=1.4, label="vy (world)")
        step(ax_turn, np.degrees(s["omega"]), color="tab:green", lw=1.6, label="turn rate")
    limits = robot.limits
    ax_speed.axhline(limits.max_speed_m_s, color="tab:red", ls="--", lw=1, label="robot max")
    ax_turn.axhline(limits.max_turn_rate_deg_s, color="tab:red", ls="--", lw=1, label="robot max")
    ax_turn.axhline(-limits.max_turn_rate_deg_s, color="tab:red", ls="--", lw=1)
    ax_speed.set_ylabel("speed [m/s]")
    ax_vxy.set_ylabel("velocity [m/s]")
    ax_turn.set_ylabel("turn rate [deg/s]")
    ax_turn.set_xlabel("time [s]")
    ax_speed.set_title("velocity profiles (task starts marked with their line)", pad=14)
    for ax in (ax_speed, ax_vxy, ax_turn):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
        ax.set_xlim(0.0, max(result.duration_s, 1e-3))
    ax_speed.set_ylim(0.0, limits.max_speed_m_s * 1.15)
    _mark_tasks(result, (ax_speed, ax_vxy, ax_turn), colours)

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def _span(result: Preview, radius: float) -> float:
    xs = [result.start_pose.x_m, result.end.pose.x_m]
    ys = [result.start_pose.y_m, result.end.pose.y_m]
    for plan in result.plans:
        for k in range(0, plan.n_periods + 1, max(1, plan.n_periods // 20)):
            p = plan.pose_at(k)
            xs.append(p.x_m)
            ys.append(p.y_m)
    return max(max(xs) - min(xs), max(ys) - min(ys), 4 * radius)


def _mark_tasks(result: Preview, axes: tuple[object, ...], colours: object) -> None:
    """Dotted line at each task start; the top axis names the task's line number."""
    top = axes[0]
    moving = [i for i in result.items if i.plans and i.duration_s > 0]
    label_every = max(1, len(moving) // 30)  # never more than ~30 labels
    for n, item in enumerate(moving):
        for ax in axes:
            ax.axvline(item.start_s, color="0.55", ls=":", lw=0.8)  # type: ignore[attr-defined]
        if n % label_every == 0:
            top.text(  # type: ignore[attr-defined]
                item.start_s + 0.01 * result.duration_s,
                1.005,
                f"L{item.line}",
                transform=top.get_xaxis_transform(),  # type: ignore[attr-defined]
                fontsize=7,
                va="bottom",
                color="0.35",
            )
