"""Text of each status panel, as pure functions of the console state (rich Text, no Textual).

Kept apart from the widgets so the wording (what a refused command, a stale stream, a dead
process look like) is unit-testable and the widgets stay one line each.
"""

from __future__ import annotations

import math
from typing import Any

from rich.text import Text

from omnilab.robot import Robot
from tui import mapview
from tui.state import HOST_NAMES, ConsoleState, fmt_num, host_state

MODE_STYLE = {
    "idle": "bold white",
    "jog": "bold cyan",
    "mission": "bold green",
    "paused": "bold yellow",
    "estop": "bold white on red",
}


HOSTS = ("world", "ipc2", "ipc1")  # the order `omnilab up` starts them in


def _d(obj: Any, *path: str) -> Any:
    for p in path:
        if not isinstance(obj, dict):
            return None
        obj = obj.get(p)
    return obj


def status_panel(state: ConsoleState, now_s: float) -> Text:
    """Mode, task and progress, poses (odometer, truth, difference), velocities."""
    t = Text()
    report = state.fresh_report(now_s)
    mode = report.mode if report else ""
    t.append("Mode  ", style="bold")
    t.append(f" {state.mode_text(now_s)} ", style=MODE_STYLE.get(mode, "bold red"))
    t.append(f"   jog {fmt_num(report.jog.speed_m_s if report else None, '{:.2f}')} m/s")
    if report and report.recording:
        t.append("  REC", style="bold red")
    t.append("\n")
    if report and report.mission.source:
        mission, task = report.mission, report.task
        idx, count = mission.task_index, mission.task_count
        source = (mission.source or "").rsplit("/", 1)[-1]
        t.append(f"Task  {mission.state} {source}")
        if idx >= 0:
            t.append(f"  [{min(idx + 1, count)}/{count}]")
        t.append("\n")
        t.append(f"      {task.label or mission.task or ''}")
        bar = round(max(0.0, min(1.0, task.progress)) * 20)
        t.append("  " + "█" * bar + "·" * (20 - bar) + f" {100 * task.progress:3.0f}%")
        t.append("\n")
        if mission.message:
            t.append(f"      {mission.message}\n", style="yellow")
    else:
        t.append("Task  none\n")
    t.append(f"{'':6}{'x [m]':>9}{'y [m]':>9}{'hdg [°]':>9}\n", style="bold")
    odo, tru, err = state.odo_pose(), state.true_pose(), state.pose_error()
    if not state.ipc1.fresh(now_s):
        odo = None
    if not state.truth.fresh(now_s):
        tru, err = None, None
    for name, p in (("odom", odo), ("truth", tru), ("diff", err)):
        if p is None:
            t.append(f"{name:6}{'-':>9}{'-':>9}{'-':>9}\n")
        else:
            t.append(f"{name:6}{p[0]:+9.3f}{p[1]:+9.3f}{math.degrees(p[2]):+9.1f}\n")
    t.append(f"{'':6}{'vx m/s':>9}{'vy m/s':>9}{'ω °/s':>9}\n", style="bold")
    for name, v in (
        ("cmd", report.velocity_cmd if report else None),
        ("meas", report.velocity_meas if report else None),
    ):
        vx, vy = (v.vx, v.vy) if v else (None, None)
        om = math.degrees(v.omega) if v else None
        t.append(
            f"{name:6}{fmt_num(vx, '{:+9.3f}'):>9}{fmt_num(vy, '{:+9.3f}'):>9}"
            f"{fmt_num(om, '{:+9.1f}'):>9}\n"
        )
    if state.last_reply:
        style = "bold red" if state.last_reply.startswith("refused") else "green"
        t.append(state.last_reply, style=style)
    return t


def wheels_panel(state: ConsoleState, now_s: float) -> Text:
    """Per wheel: target and measured speed, duty, current, following error."""
    report = state.fresh_report(now_s)
    if report is None:
        return Text("wheels: " + state.ipc1.since_text(), style="dim")
    w = report.wheels
    t = Text()
    t.append(f"{'wheel':6}{'ω rad/s':>9}{'duty':>8}{'I [A]':>8}{'err mrad':>10}\n", style="bold")
    for i, name in enumerate(w.names):

        def at(key: str, i: int = i) -> float | None:
            v: tuple[float, ...] = getattr(w, key)
            return v[i] if i < len(v) else None

        err = at("following_error_rad")
        t.append(
            f"{name!s:6}{fmt_num(at('velocity_rad_s'), '{:+.2f}'):>9}"
            f"{fmt_num(at('duty'), '{:+.2f}'):>8}{fmt_num(at('current_a'), '{:+.2f}'):>8}"
            f"{fmt_num(None if err is None else 1000 * err, '{:+.1f}'):>10}\n"
        )
    t.rstrip()  # no blank last line: the side column is tight at 48 rows
    return t


def link_panel(state: ConsoleState, now_s: float) -> Text:
    """Serial link state and statistics (IPC-1 side), IPC-2 sonar rates, executive jitter,
    and, under `omnilab up`, each child process."""
    t = Text()
    report = state.fresh_report(now_s)
    stats = report.link.stats if report else {}
    lstate = (report.link.state or "?") if report else "no data"
    up = report is not None and report.link.up
    t.append("Link  ", style="bold")
    t.append(f" {lstate} ", style="bold black on green" if up else "bold white on red")
    rtt = _d(stats, "rtt_s")
    hb = _d(stats, "heartbeat_age_s")
    t.append(
        f" rtt {fmt_num(None if rtt is None else rtt * 1000, '{:.1f}')} ms"
        f"  hb age {fmt_num(None if hb is None else hb * 1000, '{:.0f}')} ms\n"
    )
    # A lost chunk inside a frame breaks that frame (crc or framing error, then a resync); only
    # a frame lost whole shows as a sequence gap. Both kinds are counted here, at IPC-1.
    t.append(
        f"      frames {fmt_num(_d(stats, 'frames_good'), '{:.0f}')}"
        f"  gaps {fmt_num(_d(stats, 'gaps'), '{:.0f}')}"
        f"  lost {fmt_num(_d(stats, 'lost_frames'), '{:.0f}')}\n"
        f"      crc {fmt_num(_d(stats, 'crc_errors'), '{:.0f}')}"
        f"  framing {fmt_num(_d(stats, 'framing_errors'), '{:.0f}')}"
        f"  resync {fmt_num(_d(stats, 'resyncs'), '{:.0f}')}\n"
    )
    ipc2 = state.ipc2.data if state.ipc2.fresh(now_s) else None
    t.append("Faults", style="bold")
    t.append(faults_text(_d(ipc2, "link")) + "\n")
    rates = _d(ipc2, "rate_hz")
    t.append("IPC-2 ", style="bold")
    if isinstance(rates, list):
        t.append("sonar Hz " + " ".join(fmt_num(r, "{:.1f}") for r in rates) + "\n")
    else:
        t.append(state.ipc2.since_text() + "\n", style="red")
    ex = report.executive if report else {}
    t.append("Exec  ", style="bold")
    if ex:
        p99 = _d(ex, "late_p99_s")
        mx = _d(ex, "late_max_s")
        t.append(
            f"late p99 {fmt_num(None if p99 is None else p99 * 1e6, '{:.0f}')} us"
            f"  max {fmt_num(None if mx is None else mx * 1e6, '{:.0f}')} us"
            f"  overruns {fmt_num(_d(ex, 'overruns'), '{:.0f}')}\n"
        )
    else:
        t.append("-\n")
    t.append("Alive ", style="bold")
    # Launch order, whether or not the supervisor has been polled yet: the line must not change
    # its order when the first poll fills state.processes.
    names = [n for n in HOSTS if n in state.processes or not state.processes]
    names += [n for n in state.processes if n not in HOSTS]
    for name in names:
        alive = state.alive.get(name, False)
        proc = state.processes.get(name)
        if proc is not None and not proc.running:
            label, style = f"{name} DOWN(exit {proc.exit_code})", "bold white on red"
        elif alive:
            label, style = name, "bold black on green"
        else:
            label, style = f"{name} ?", "bold black on yellow"
        t.append(f" {label} ", style=style)
        t.append(" ")
    return t


HOST_STYLE = {
    "up": "bold black on green",
    "starting": "bold black on yellow",
    "late": "bold white on red",
    "lost": "bold white on red",
    "failed": "bold white on red",
    "down": "bold white on red",
    "not seen": "bold black on yellow",
}
HOST_LABEL = {"world": "world", "ipc2": "IPC-2", "ipc1": "IPC-1"}


def hosts_panel(state: ConsoleState, now_s: float, width: int = 90) -> Text:
    """One line per host: its state (starting, up, failed...) and why, e.g. the last log line
    of one that exited; from `omnilab up`'s children, or only liveliness under `omnilab tui`."""
    t = Text()
    names = list(state.processes) or list(HOST_NAMES)
    column = max(6, *(len(HOST_LABEL.get(n, n)) + 1 for n in names))  # foxglove, ros2 too
    for i, name in enumerate(names):
        proc = state.processes.get(name)
        kind, detail = host_state(proc, state.alive.get(name), now_s, state.supervised)
        t.append(f"{HOST_LABEL.get(name, name):{column}}", style="bold")
        t.append(f" {kind:8} ", style=HOST_STYLE.get(kind, "bold"))
        room = max(0, width - 11 - column)
        if len(detail) > room:
            detail = detail[: max(0, room - 1)] + "…"
        t.append(f" {detail}", style="red" if kind in ("failed", "down", "late", "lost") else "")
        if i < len(names) - 1:
            t.append("\n")
    return t


INJECTED = (  # the fault injector's counters on IPC-2's transmitter, as the panel names them
    ("chunks_dropped", "chunks dropped"),
    ("bytes_dropped", "bytes dropped"),
    ("bits_flipped", "bits flipped"),
    ("garbage_bytes", "garbage bytes"),
    ("duplicated", "dup"),
    ("reordered", "reordered"),
    ("cut_bytes", "bytes cut"),
)


def faults_text(ipc2_link: Any) -> str:
    """The fault profile as IPC-2 applies it, and what its transmitter injected so far.

    Taken from IPC-2's own status (not from what the console sent), so the line confirms the
    profile arrived. IPC-2 receives the whole profile (both directions) and applies "up".
    """
    if not isinstance(ipc2_link, dict) or "profile" not in ipc2_link:
        return " ? (no IPC-2 status)"
    text = f" {ipc2_link.get('profile') or 'none'}"
    counters = ipc2_link.get("faults")
    if isinstance(counters, dict):
        done = [
            f"{int(counters[key])} {label}"
            for key, label in INJECTED
            if isinstance(counters.get(key), (int, float)) and counters[key] > 0
        ]
        if counters.get("chunks_dropped"):  # whole chunks dropped: their bytes say no more
            done = [d for d in done if not d.endswith("bytes dropped")]
        if done:
            text += "  IPC-2 tx: " + ", ".join(done[:2])
    return text


def sonar_panel(state: ConsoleState, now_s: float, robot: Robot, width: int = 30) -> Text:
    """Eight range bars: length = range / max range; green when valid, red 'no echo' when not."""
    t = Text()
    report = state.fresh_report(now_s)
    sonar = report.sonar if report else ()
    max_r = robot.sonar.max_range_m
    n = len(robot.sonar.transducer)
    for i in range(n):
        ang = robot.sonar.transducer[i].angle_deg
        t.append(f"S{i} {ang:+5.0f}° ", style="bold")
        if i >= len(sonar):
            t.append("·" * width + "  no data\n", style="dim")
            continue
        rng, valid = sonar[i].range_m, sonar[i].valid
        if valid and rng is not None:
            fill = round(max(0.0, min(1.0, rng / max_r)) * width)
            t.append("█" * fill, style="green")
            t.append("·" * (width - fill), style="grey30")
            t.append(f" {rng:5.2f} m\n")
        else:
            t.append("░" * width, style="red")
            label = "no echo" if rng is None else f"{rng:.2f} m ✗"
            t.append(f" {label}\n", style="red")
    t.rstrip()
    return t


def events_panel(state: ConsoleState, lines: int) -> Text:
    t = Text()
    for line in list(state.events)[-lines:]:
        alarm = ("estop", "LOST", "DOWN", "FAILED")
        style = "bold red" if any(word in line for word in alarm) else ""
        t.append(line + "\n", style=style)
    return t


def scene_of(state: ConsoleState, robot: Robot, now_s: float) -> mapview.Scene:
    """The map's content from the state: world shapes, poses, sonar beams, paths, teach points."""
    world = state.world or {}
    shapes = world.get("shapes") if isinstance(world.get("shapes"), list) else []
    report = state.fresh_report(now_s)
    readings = [(r.range_m, r.valid) for r in report.sonar] if report else []
    return mapview.Scene(
        shapes=shapes or [],
        robot_radius_m=robot.body.radius_m,
        odo_pose=state.odo_pose() if report else None,
        true_pose=state.true_pose() if state.truth.fresh(now_s) else None,
        transducers=[(tr.x_m, tr.y_m, tr.angle_rad) for tr in robot.sonar.transducer],
        sonar=readings,
        max_range_m=robot.sonar.max_range_m,
        plan_path=state.plan_path,
        odo_trail=list(state.odo_trail),
        truth_trail=list(state.truth_trail),
        teach_points=[(p.x_m, p.y_m) for p in state.teach_points],
    )
