"""The console's own costs: what each process imports at start, how soon `omnilab up` shows the
console and the robot, and the console's CPU idle and on a mission.

Figures, each next to the limit it chases (issue #11, item 4 and the console's share of item 2):
- import time of each process's entry modules (world, IPC-1, IPC-2, the console), each in a
  fresh interpreter, the best of a few tries, and which heavy libraries each one loads;
- `omnilab up` in a detached tmux (omnilab_app/tmux.py, 160x48, free loopback ports): wall time from
  the command to its console's first frame (the map's legend on screen), to the robot shown
  (IPC-1's odometer in the status panel) and to every process alive;
- the `omnilab up` process's own CPU (the console: utime + stime of all its threads, from
  /proc/<pid>/stat) over a window idle and while examples/square.task runs, in cores, next to
  the console's share of the 0.5-core budget; the three hosts' CPU over the same windows.
The screen is not polled during a CPU window (tmux's capture costs the console nothing, but the
poller's own CPU would be on this 2-core machine). The 1-minute load average is recorded at
each step: the figures are the OS scheduler's on a shared machine.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench import bench_main

HEAVY = ("scipy", "filterpy", "textual", "zenoh", "pymunk", "matplotlib", "mcap", "lark", "numpy")
# The modules each process imports before its loop runs (its command's run()).
ENTRY: dict[str, tuple[str, ...]] = {
    "world": ("omnilab_app.commands.sim", "sim.worldfile", "sim.process"),
    "ipc1": ("omnilab_app.commands.ipc1", "ipc1_control.host", "omnilab.recording"),
    "ipc2": ("omnilab_app.commands.ipc2", "ipc2_sonar.host"),
    "console": ("omnilab_app.commands.up", "tui.app", "tui.bridge"),
}
CONSOLE_IDLE_LIMIT_CORES = 0.08  # the console's share of the 0.5-core platform budget
FIRST_FRAME_LIMIT_S = 1.0  # "at once"
ROBOT_SHOWN_LIMIT_S = 5.0
CLK_TCK = os.sysconf("SC_CLK_TCK")


def import_cost(modules: tuple[str, ...], tries: int = 3) -> dict[str, Any]:
    """Wall time of importing `modules` in a fresh interpreter (best of `tries`), and the heavy
    libraries they pulled in."""
    probe = (
        "import sys, time; t = time.perf_counter(); "
        + "; ".join(f"import {m}" for m in modules)
        + "; dt = time.perf_counter() - t; "
        + f"print(dt, *[m for m in {HEAVY!r} if m in sys.modules])"
    )
    best, loaded = float("inf"), []
    for _ in range(tries):
        out = subprocess.run(
            [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True
        ).stdout.split()
        if float(out[0]) < best:
            best, loaded = float(out[0]), out[1:]
    return {"import_s": best, "heavy_loaded": loaded}


def cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads) [s]; 0 when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def cpu_window(pids: dict[str, int], seconds: float) -> dict[str, float]:
    """Each process's CPU over the next `seconds`, in cores."""
    c0 = {n: cpu_s(p) for n, p in pids.items()}
    t0 = time.monotonic()
    time.sleep(seconds)
    dt = time.monotonic() - t0
    return {n: round((cpu_s(p) - c0[n]) / dt, 4) for n, p in pids.items()}


def _roles(up_pid: int) -> dict[str, int]:
    """The children of `omnilab up` by role (python -m omnilab_app.cli ROLE ...)."""
    from omnilab_app.tmux import children

    out = {}
    for kid in children(up_pid):
        try:
            argv = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if len(argv) > 3:
            out[argv[3].decode()] = kid
    return out


def up_session(window_s: float) -> dict[str, Any]:
    """`omnilab up` in tmux: time to the first frame and the robot, then CPU idle and on a
    mission."""
    from omnilab_app.launcher import loopback_overrides, wait_for
    from omnilab_app.tmux import ALIVE, REPO, Tmux, children, odometer_x, running, up_argv
    from tui.screens import task_files

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        tmux = Tmux("-bench")
        kids: list[int] = []
        try:
            t0 = time.monotonic()
            # PYTHONPATH passes on: a copy of the tree can be measured against the same checkout
            env = {k: v for k, v in os.environ.items() if k == "PYTHONPATH"}
            tmux.start(up_argv(work / "run", loopback_overrides()), work, env)
            marks: dict[str, float] = {}
            deadline = t0 + 90.0
            screen = ""
            while time.monotonic() < deadline and len(marks) < 3:
                screen = tmux.screen()
                now = time.monotonic() - t0
                if "m per 10 cells" in screen:
                    marks.setdefault("first_frame_s", now)
                if odometer_x(screen) is not None:
                    marks.setdefault("robot_shown_s", now)
                if ALIVE.search(screen):
                    marks.setdefault("all_alive_s", now)
                if tmux.dead()[0]:
                    raise RuntimeError(f"omnilab up exited:\n{tmux.history()[-3000:]}")
                time.sleep(0.02)
            out.update(marks)
            out["load_1min_at_first_frame"] = os.getloadavg()[0]
            up_pid = tmux.pid
            kids = children(up_pid)
            pids = {"console": up_pid, **_roles(up_pid)}
            time.sleep(2.0)  # settle after start-up (the first world fetch, imports done)
            out["load_1min_before_idle"] = os.getloadavg()[0]
            out["idle_cores"] = cpu_window(pids, window_s)
            try:
                tmux.keys("M")
                tmux.wait_for("the picker", lambda s: "Start a mission" in s, 30)
                files = task_files([work / "examples", REPO / "examples", work])
                index = files.index((REPO / "examples" / "square.task").resolve())
                tmux.keys(*["Down"] * index, "Enter", gap_s=0.05)
                tmux.wait_for("mission mode", lambda s: re.search(r"Mode\s+mission", s), 30)
                out["load_1min_before_mission"] = os.getloadavg()[0]
                # square.task: 4 sides of 1 m at 0.4 m/s and 4 turns, ~23 s: the window fits
                out["mission_cores"] = cpu_window(pids, min(window_s, 18.0))
            except AssertionError as exc:  # a starved machine: keep the idle figures
                out["mission_error"] = str(exc).splitlines()[0]
            out["load_1min_at_end"] = os.getloadavg()[0]
            out["window_s"] = window_s
            tmux.keys("q")
            wait_for(lambda: tmux.dead()[0], 30.0)
        finally:
            tmux.close()
            for kid in kids:  # this run's own children, by id, if anything above failed
                if running(kid):
                    os.kill(kid, 9)
    return out


def run(quick: bool) -> dict[str, Any]:
    result: dict[str, Any] = {"load_1min_at_start": os.getloadavg()[0]}
    result["imports"] = {
        name: import_cost(mods, tries=1 if quick else 3) for name, mods in ENTRY.items()
    }
    up = up_session(5.0 if quick else 20.0)
    result["up"] = up
    result["figures"] = {
        "first frame": _fig(up.get("first_frame_s"), "s", FIRST_FRAME_LIMIT_S, "1 s (at once)"),
        "robot shown": _fig(up.get("robot_shown_s"), "s", ROBOT_SHOWN_LIMIT_S, "5 s"),
        "console CPU idle": _fig(
            up.get("idle_cores", {}).get("console"),
            "cores",
            CONSOLE_IDLE_LIMIT_CORES,
            "the console's share of 0.5 core",
        ),
        "console CPU on a mission": _fig(
            up.get("mission_cores", {}).get("console"), "cores", None, "measured"
        ),
        "platform CPU idle": _fig(
            sum(up.get("idle_cores", {}).values()) or None, "cores", 0.5, "0.5 core"
        ),
    }
    return result


def _fig(value: float | None, unit: str, limit: float | None, text: str) -> dict[str, Any]:
    ok = None if value is None or limit is None else bool(value <= limit)
    side = "" if limit is None else "at most "
    return {"value": value, "unit": unit, "limit": limit, "limit_text": side + text, "ok": ok}


if __name__ == "__main__":
    bench_main(run, "console")
