"""The platform's CPU budget and tick punctuality as a user starts it (issue #11, item 1).

    .venv/bin/python -m bench.platform [--quick] [--json FILE] [--profile] [--run-dir DIR]
        [--variant console|hosts] [--window S]

`omnilab up` runs in a real pseudo-terminal (a private tmux server, omnilab_app/tmux.py) on free
loopback ports under its own robot id: once with the console ("console") and once with
`--no-console` ("hosts"). Each of its processes (world = `omnilab_app.cli sim`, ipc2, ipc1, and the
`up` process itself, which is the console) is measured over a window (20 s, quick 8 s) in three
phases: idle, jogging (arrow keys through tmux, or Ipc1Client.jog for the hosts alone, alternating
forward and back every 2 s at the jog speed so the robot stays in the 8 m room) and on
examples/square.task; idle and jog again beside one and beside two CPU-bound processes.

CPU is read from /proc/<pid>/task/*/stat (utime + stime of ALL threads, in clock ticks), with a
per-thread-name breakdown so the Zenoh threads' share is visible. Tick lateness comes from each
host's own report (IPC-1 `ipc1/status` `executive`, IPC-2 `ipc2/status` `scheduler`, the world
`sim/status` `scheduler`) as the difference of two snapshots, one at each end of the window:
ticks, overruns, the whole-run lateness histogram's difference for p50/p99 (each the upper edge
of the bucket holding that quantile) and the window's max. A report without the histogram
fields gives its last-4096-tick percentiles instead, marked as such. Figures stand next to the
issue's targets; nothing here passes or fails on speed (the load average is recorded beside
each phase: on a shared machine the figures are the machine's, not only the platform's).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench import busy_processes, machine
from bench.floor import FloorProbe
from bench.system import figure

REPO = Path(__file__).resolve().parent.parent
SQUARE = REPO / "examples" / "square.task"

# The targets.
CPU_IDLE_LIMIT_CORES = 0.5  # whole platform with the console, idle
CPU_MOVING_LIMIT_CORES = 0.6  # jogging or on a mission
P99_LIMIT_US = 100.0  # every host, quiet machine
MAX_LIMIT_US = 1000.0
OVERRUN_LIMIT = 0.001  # 0.1 % of ticks
P99_BUSY_LIMIT_US = 500.0  # beside one CPU-bound process

JOG_FLIP_S = 2.0  # forward, then back, for this long each: 0.4 m at 0.2 m/s, the room is 8 m
JOG_RESEND_S = 0.1  # well inside limits.jog_deadman_s (0.6 s); the console resends at 0.1 s
SETTLE_S = 1.5  # after a phase's driver starts, before its window
READY_TIMEOUT_S = 60.0  # every host reporting after `up` said so; 40 s seen on a loaded box
COMMAND_TIMEOUT_S = 5.0
MISSION_START_S = 30.0  # from M (or the start command) to IPC-1 in mission mode
REPORT_WAIT_S = 5.0  # for each end's snapshot: sim/status comes at 1 Hz, late on a busy box
OVERFLOW_EDGE_US = 1e8  # a last edge this large stands for infinity

# Which task's runs are checked against elapsed / period, per host.
MAIN_TASK = {"ipc1": "servo", "world": "physics"}
STATUS_FIELD = {"ipc1": "executive", "ipc2": "scheduler", "world": "scheduler"}
ROLE = {"sim": "world", "ipc2": "ipc2", "ipc1": "ipc1"}
HOSTS = ("world", "ipc2", "ipc1")
# Zenoh's runtime threads (its tokio pools: rx-0, tx-0, acc-0, app-0, net-0, ...).
ZENOH_THREAD = re.compile(r"^(rx|tx|acc|app|net)-\d+$")


# -- CPU from /proc (pure arithmetic on what was read) ------------------------------------------
def stat_ticks(stat_text: str) -> int:
    """utime + stime [clock ticks] from one /proc/.../stat line.

    The command name (field 2) is in parentheses and may hold spaces and ')', so the fields are
    counted after the last ')': state is then field 0, utime (stat field 14) is 11, stime 12.
    """
    fields = stat_text.rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


POLICY = {0: "SCHED_OTHER", 1: "SCHED_FIFO", 2: "SCHED_RR", 3: "SCHED_BATCH", 5: "SCHED_IDLE"}


def stat_policy(stat_text: str) -> tuple[str, int]:
    """(scheduling policy, real-time priority) from one /proc/.../stat line (fields 41, 40)."""
    fields = stat_text.rsplit(")", 1)[1].split()
    policy = int(fields[38])
    return POLICY.get(policy, str(policy)), int(fields[37])


def realtime_threads(pid: int) -> list[str]:
    """'name (tid): SCHED_FIFO 50' for every thread of `pid` not on the normal policy."""
    out = []
    with contextlib.suppress(OSError):
        for task in sorted(Path(f"/proc/{pid}/task").iterdir(), key=lambda p: int(p.name)):
            with contextlib.suppress(OSError, IndexError, ValueError):
                policy, prio = stat_policy((task / "stat").read_text())
                if policy != "SCHED_OTHER":
                    name = (task / "comm").read_text().strip()
                    out.append(f"{name} ({task.name}): {policy} {prio}")
    return out


def read_machine() -> list[int]:
    """The aggregate `cpu` line of /proc/stat: ticks per state since boot, all CPUs."""
    try:
        first = Path("/proc/stat").read_text().splitlines()[0]
    except (OSError, IndexError):
        return []
    return [int(x) for x in first.split()[1:]]


def machine_busy_cores(before: Sequence[int], after: Sequence[int]) -> float | None:
    """Cores the whole machine kept busy between two /proc/stat reads (everything but idle
    and iowait, fields 4 and 5), scaled by the CPU count: how crowded the box was."""
    if len(before) < 5 or len(after) < 5:
        return None
    d = [b - a for a, b in zip(before, after, strict=False)]
    total = sum(d[:8])  # user nice system idle iowait irq softirq steal (guest is in user)
    if total <= 0:
        return None
    idle = d[3] + d[4]
    return (total - idle) / total * (os.cpu_count() or 1)


def machine_steal_cores(before: Sequence[int], after: Sequence[int]) -> float | None:
    """Cores the hypervisor took from this virtual machine between two /proc/stat reads
    (field 8, steal): time the machine's vCPUs were not run at all, so no priority inside it
    could keep a deadline then. On a shared host this, not the platform, bounds the tails."""
    if len(before) < 8 or len(after) < 8:
        return None
    d = [b - a for a, b in zip(before, after, strict=False)]
    total = sum(d[:8])
    if total <= 0:
        return None
    return d[7] / total * (os.cpu_count() or 1)


def read_threads(pid: int) -> dict[int, tuple[str, int]]:
    """{tid: (thread name, utime + stime ticks)} of every thread of `pid`; {} once it is gone."""
    out: dict[int, tuple[str, int]] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            ticks = stat_ticks((task / "stat").read_text())
            name = (task / "comm").read_text().strip()
        except (OSError, IndexError, ValueError):
            continue  # the thread ended between the listing and the read
        out[int(task.name)] = (name, ticks)
    return out


def cpu_window(
    before: dict[int, tuple[str, int]],
    after: dict[int, tuple[str, int]],
    elapsed_s: float,
    clk_tck: int,
    main_tid: int,
) -> dict[str, Any]:
    """Cores used over a window, whole process and per thread name.

    A thread that started inside the window counts from 0; one that ended inside it is lost
    (its last ticks cannot be read) and is counted in `threads_ended`. Threads sharing a name
    (Zenoh's runtime has several) are summed; the main thread is `main:<name>`.
    """
    by_name: dict[str, float] = {}
    total = 0
    for tid, (name, ticks) in after.items():
        used = ticks - before.get(tid, (name, 0))[1]
        total += used
        label = f"main:{name}" if tid == main_tid else name
        by_name[label] = by_name.get(label, 0.0) + used
    scale = 1.0 / (clk_tck * elapsed_s) if elapsed_s > 0 else math.nan
    main = sum(v for k, v in by_name.items() if k.startswith("main:"))
    zenoh = sum(v for k, v in by_name.items() if ZENOH_THREAD.match(k))
    return {
        "cores": total * scale,
        "main_thread_cores": main * scale,
        "other_threads_cores": (total - main) * scale,
        "zenoh_threads_cores": zenoh * scale,
        "threads": {k: v * scale for k, v in sorted(by_name.items(), key=lambda kv: -kv[1])},
        "thread_count": len(after),
        "gone": bool(before) and not after,  # the process ended inside the window
        "threads_ended": len(before.keys() - after.keys()),
    }


# -- tick lateness over a window, from two report snapshots ------------------------------------
def _edges_us(raw: Sequence[Any]) -> list[float]:
    """Bucket upper edges [us]; null, inf or a huge last edge is the overflow bucket (inf).

    TickStats.summary() lists the finite edges only, with one more count than edges (the last
    bucket holds everything above the last edge); window_lateness appends its inf edge.
    """
    out = []
    for e in raw:
        v = math.inf if e is None else float(e)
        out.append(math.inf if v >= OVERFLOW_EDGE_US else v)
    return out


def hist_quantile(counts: Sequence[int], edges_us: Sequence[float], q: float) -> float | None:
    """Upper edge [us] of the bucket holding quantile `q` (the ceil(q n)-th smallest sample);
    inf when it is in the overflow bucket, None without samples."""
    n = sum(counts)
    if n <= 0:
        return None
    rank = max(1, math.ceil(q * n - 1e-9))
    cum = 0
    for c, edge in zip(counts, edges_us, strict=True):
        cum += c
        if cum >= rank:
            return edge
    return edges_us[-1]


def window_lateness(
    start: dict[str, Any],
    end: dict[str, Any],
    *,
    period_s: float,
    elapsed_s: float | None = None,
    task: str | None = None,
) -> dict[str, Any]:
    """A host's tick figures between two snapshots of its scheduler summary.

    `elapsed_s` defaults to the difference of the snapshots' own `t` (the host's clock);
    `task` names the task whose runs are compared with elapsed / period.
    """
    if elapsed_s is None and "t" in start and "t" in end:
        elapsed_s = float(end["t"]) - float(start["t"])
    ticks = int(end.get("ticks", 0)) - int(start.get("ticks", 0))
    overruns = int(end.get("overruns", 0)) - int(start.get("overruns", 0))
    # A resync's skipped ticks count as overruns but were never run: the rate is over the
    # ticks that were due, run or skipped, so it stays between 0 and 1.
    skipped = int(end.get("skipped_ticks", 0)) - int(start.get("skipped_ticks", 0))
    due = ticks + skipped
    out: dict[str, Any] = {
        "elapsed_s": elapsed_s,
        "ticks": ticks,
        "skipped_ticks": skipped,
        "overruns": overruns,
        "overrun_rate": overruns / due if due > 0 else None,
        "resyncs": int(end.get("resyncs", 0)) - int(start.get("resyncs", 0)),
        "task_errors": int(end.get("task_errors", 0)) - int(start.get("task_errors", 0)),
    }
    if "realtime" in end:  # how the host's tick thread is scheduled (Scheduler.run)
        out["realtime"] = end["realtime"]
    if "overrun_blame" in end:  # what took most of each overrunning tick (TickStats)
        b0, b1 = start.get("overrun_blame", {}), end["overrun_blame"]
        blame = {k: int(v) - int(b0.get(k, 0)) for k, v in b1.items()}
        out["overrun_blame"] = {k: v for k, v in sorted(blame.items(), key=lambda kv: -kv[1]) if v}
    if elapsed_s and elapsed_s > 0:
        out["ticks_per_expected"] = ticks / (elapsed_s / period_s)
    if task is not None:
        runs0 = start.get("tasks", {}).get(task, {}).get("runs")
        runs1 = end.get("tasks", {}).get(task, {}).get("runs")
        if runs0 is not None and runs1 is not None:
            out[f"{task}_runs"] = int(runs1) - int(runs0)
            if elapsed_s and elapsed_s > 0:
                out[f"{task}_runs_per_expected"] = (int(runs1) - int(runs0)) / (
                    elapsed_s / period_s
                )
    has_hist = all(k in d for d in (start, end) for k in ("late_hist", "late_hist_edges_us"))
    if has_hist and list(start["late_hist_edges_us"]) == list(end["late_hist_edges_us"]):
        edges = _edges_us(end["late_hist_edges_us"])
        counts = [
            int(b) - int(a) for a, b in zip(start["late_hist"], end["late_hist"], strict=True)
        ]
        if len(counts) == len(edges) + 1:  # only the finite edges are listed: the rest is inf
            edges.append(math.inf)
        out["source"] = "window (whole-run histogram difference)"
        out["late_hist_edges_us"] = [None if math.isinf(e) else e for e in edges]
        out["late_hist"] = counts
        for name, q in (("p50", 0.50), ("p99", 0.99)):
            v = hist_quantile(counts, edges, q)
            out[f"late_{name}_us"] = None if v is None or math.isinf(v) else v
            if v is not None and math.isinf(v):  # past the last finite edge
                out[f"late_{name}_above_us"] = edges[-2] if len(edges) > 1 else 0.0
        out.update(_window_max(start, end, counts, edges))
    else:
        # Only the report's last 4096 ticks are known: say so beside the numbers.
        out["source"] = "recent (report's last 4096 ticks: no histogram in the report)"
        for name in ("p50", "p99", "max"):
            v = end.get(f"late_{name}_s")
            out[f"late_{name}_us"] = None if v is None else float(v) * 1e6
        out["late_max_exact"] = False
    return out


def _window_max(
    start: dict[str, Any], end: dict[str, Any], counts: Sequence[int], edges: Sequence[float]
) -> dict[str, Any]:
    """The window's max lateness [us]: exact when the whole-run max grew inside the window,
    else bounded by the highest non-empty bucket's upper edge and the run's max before it."""
    m0, m1 = start.get("late_max_s_total"), end.get("late_max_s_total")
    if m0 is not None and m1 is not None and float(m1) > float(m0):
        return {"late_max_us": float(m1) * 1e6, "late_max_exact": True}
    top = max((i for i, c in enumerate(counts) if c > 0), default=None)
    if top is None:
        return {"late_max_us": None, "late_max_exact": False}
    bound = edges[top]
    if m1 is not None:
        bound = min(bound, float(m1) * 1e6)
    return {"late_max_us": None if math.isinf(bound) else bound, "late_max_exact": False}


# -- busy neighbours ----------------------------------------------------------------------------
# -- the live platform --------------------------------------------------------------------------
class _Monitor:
    """The hosts' reports and IPC-1's events, with the time each arrived here."""

    def __init__(self, session: Any, keys: Any) -> None:
        self.lock = threading.Lock()
        self.latest: dict[str, tuple[float, dict[str, Any]]] = {}
        self.modes: list[tuple[float, str, str]] = []  # (arrival, IPC-1 mode, reason)
        self.events: list[tuple[float, dict[str, Any]]] = []
        topics = {
            "ipc1": keys.ipc1_status,
            "ipc2": keys.ipc2_status,
            "world": f"{keys.prefix}/sim/status",
        }
        self.subs = [
            session.declare_subscriber(key, self._on_status(host)) for host, key in topics.items()
        ]
        self.subs.append(session.declare_subscriber(keys.ipc1_events, self._on_event))

    def _on_status(self, host: str) -> Callable[[Any], None]:
        def on(sample: Any) -> None:
            try:
                report = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            now = time.monotonic()
            with self.lock:
                self.latest[host] = (now, report)
                if host == "ipc1":
                    self.modes.append(
                        (now, str(report.get("mode")), str(report.get("mode_reason")))
                    )

        return on

    def _on_event(self, sample: Any) -> None:
        try:
            event = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.events.append((time.monotonic(), event))

    def report(self, host: str) -> dict[str, Any]:
        with self.lock:
            return self.latest.get(host, (0.0, {}))[1]

    def next_report(self, host: str, after: float, timeout_s: float) -> tuple[float, dict] | None:
        """The first report of `host` that arrived after `after`, waiting up to `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self.lock:
                got = self.latest.get(host)
            if got is not None and got[0] > after:
                return got
            if time.monotonic() > deadline:
                return None
            time.sleep(0.02)

    def between(self, t0: float, t1: float) -> dict[str, Any]:
        """E-stops seen from t0 to t1: `estop` events and reports in estop mode."""
        with self.lock:
            estops = [e for m, e in self.events if t0 <= m <= t1 and e.get("event") == "estop"]
            modes = [(mode, why) for m, mode, why in self.modes if t0 <= m <= t1]
        in_estop = [why for mode, why in modes if mode == "estop"]
        # IPC-1 entering `paused` (from any other mode): a mission's obstacle stop, or a stop
        # nobody asked for (a drive bus that went quiet) when idle or jogging.
        pauses = sum(
            1 for (m0, _), (m1, _) in itertools.pairwise(modes) if m1 == "paused" and m0 != "paused"
        )
        return {
            "estop_events": len(estops),
            "estop_messages": [str(e.get("message", "")) for e in estops][:5],
            "reports_in_estop": len(in_estop),
            "estop_reasons": sorted(set(in_estop))[:5],
            "pauses": pauses,
            "modes": sorted({mode for mode, _ in modes}),
            "reasons": sorted({f"{mode}: {why}" for mode, why in modes if mode != "idle"})[:8],
        }

    def close(self) -> None:
        for sub in self.subs:
            with contextlib.suppress(Exception):
                sub.undeclare()


@dataclass
class _Platform:
    """`omnilab up` in tmux, its processes by role, and a session to watch and command it."""

    console: bool
    work: Path
    tmux: Any = None
    robot: Any = None
    session: Any = None
    client: Any = None
    monitor: _Monitor | None = None
    pids: dict[str, int] = field(default_factory=dict)
    kids: list[int] = field(default_factory=list)
    startup_s: float = math.nan
    started_at: float = math.nan

    def start(self, timeout_s: float = 90.0) -> None:
        from link.client import Ipc1Client
        from link.keys import Keys
        from link.session import open_session
        from omnilab.robot import load_robot
        from omnilab_app.launcher import loopback_overrides, wait_for
        from omnilab_app.tmux import ALIVE, Tmux, children, odometer_x, up_argv

        tag = "console" if self.console else "hosts"
        overrides = loopback_overrides(f"benchplatform{tag}{os.getpid()}")
        self.robot = load_robot(None, overrides)
        self.tmux = Tmux(f"-bench-{tag}")
        extra = () if self.console else ("--no-console",)
        argv = up_argv(self.work / "run", overrides, extra)
        self.work.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        self.tmux.start(argv, self.work, {"TZ": os.environ.get("TZ", "UTC")})
        if self.console:
            self.tmux.wait_for(
                "the console with every process alive and the odometer",
                lambda s: ALIVE.search(s) and odometer_x(s) is not None,
                timeout_s,
            )
        else:
            self.tmux.wait_for(
                "omnilab up: all processes up", lambda s: "all processes up" in s, timeout_s
            )
        self.startup_s = time.monotonic() - t0
        self.started_at = time.monotonic()
        up = self.tmux.pid
        if not up:
            raise RuntimeError(f"omnilab up is not running:\n{self.tmux.history()[-3000:]}")
        self.pids["console" if self.console else "up"] = up
        wait_for(lambda: len(children(up)) >= 3, 10.0)
        self.kids = children(up)
        for kid in self.kids:
            argv_k = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
            role = ROLE.get(argv_k[3].decode() if len(argv_k) > 3 else "")
            if role:
                self.pids[role] = kid
        missing = [h for h in HOSTS if h not in self.pids]
        if missing:
            raise RuntimeError(f"processes not found under omnilab up: {missing}")
        self.session = open_session(self.robot.network, "console")
        keys = Keys.of(self.robot.network)
        self.monitor = _Monitor(self.session, keys)
        # 5 s per command: at load 15-20 a 2 s query timed out although IPC-1 acted on it.
        self.client = Ipc1Client(self.session, keys, timeout_s=COMMAND_TIMEOUT_S)

    def wait_ready(self, timeout_s: float) -> float | None:
        """Seconds from start until every host reports and IPC-1 sees; None if not in time."""
        from link.client import sonar_fresh
        from omnilab_app.launcher import wait_for

        mon = self.monitor
        assert mon is not None
        ok = wait_for(
            lambda: all(mon.report(h) for h in HOSTS) and sonar_fresh(mon.report("ipc1")),
            timeout_s,
            0.05,
        )
        return self.startup_s + (time.monotonic() - self.started_at) if ok else None

    @property
    def terminal_pid(self) -> int:
        """The private tmux server (the pseudo-terminal's other end): measured, not in the sum."""
        return int(self.tmux.pane("#{pid}") or 0) if self.tmux else 0

    def realtime(self) -> dict[str, Any]:
        """Each process's threads not on the normal policy (from /proc: what it got, not what
        it asked for), and what its log says about real-time scheduling."""
        out: dict[str, Any] = {}
        for name, pid in self.pids.items():
            out[name] = {"threads": realtime_threads(pid)}
            log = self.work / "run" / f"{name}.log"
            with contextlib.suppress(OSError):
                said = [
                    line.strip()
                    for line in log.read_text(errors="replace").splitlines()[:40]
                    if re.search(r"SCHED_FIFO|real-time|realtime", line)
                ]
                out[name]["log"] = said[:3]
        return out

    def ipc1_mode(self) -> str:
        assert self.monitor is not None
        return str(self.monitor.report("ipc1").get("mode", ""))

    def close(self) -> None:
        """Quit as a user does (q, or ctrl+c without the console); then make sure by pid."""
        from omnilab_app.launcher import wait_for
        from omnilab_app.tmux import running

        with contextlib.suppress(Exception):
            if self.monitor is not None:
                self.monitor.close()
            if self.client is not None:
                self.client.close()
            if self.session is not None:
                self.session.close()
        if self.tmux is not None:
            with contextlib.suppress(Exception):
                self.tmux.keys("q" if self.console else "C-c")
                wait_for(lambda: self.tmux.dead()[0], 20.0, 0.1)
            self.tmux.close()
        pids = [*self.kids, *self.pids.values()]
        wait_for(lambda: not any(running(p) for p in pids), 5.0, 0.1)
        for pid in pids:  # started by this run's `omnilab up`: by id, if anything is left
            if running(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, 9)


# -- phase drivers ------------------------------------------------------------------------------
class _Driver:
    """What happens during a phase: nothing, a jog back and forth, or a mission."""

    def __init__(self, platform: _Platform, phase: str) -> None:
        self.p = platform
        self.phase = phase
        self._stop = threading.Event()
        self.thread: threading.Thread | None = None
        self.error = ""

    def start(self) -> None:
        from link.client import sonar_fresh
        from omnilab_app.launcher import wait_for

        p = self.p
        if p.ipc1_mode() == "estop":  # a previous phase's e-stop: reset (counted there)
            p.client.reset()
            wait_for(lambda: p.ipc1_mode() != "estop", 3.0)
        if self.phase == "jog":
            self.thread = threading.Thread(target=self._jog, name="bench-jog", daemon=True)
            self.thread.start()
        elif self.phase == "mission":
            wait_for(lambda: sonar_fresh(p.monitor.report("ipc1") if p.monitor else {}), 15.0)
            refused = ""
            if p.console:
                self._mission_from_console()
            else:
                reply = p.client.start_file(str(SQUARE))
                if not reply.get("ok"):  # a timed-out reply may still have started it
                    refused = f"mission refused: {reply.get('reason')}; "
            if not wait_for(lambda: p.ipc1_mode() in ("mission", "paused"), MISSION_START_S):
                self.error = f"{refused}no mission mode (mode {p.ipc1_mode()!r})"

    def _mission_from_console(self) -> None:
        """M, then square.task in the picker, as in tests/test_tui_tmux.py."""
        from tui.screens import task_files

        t = self.p.tmux
        t.keys("M")
        t.wait_for("the task picker", lambda s: "Start a mission" in s, 10)
        files = task_files([self.p.work / "examples", REPO / "examples", self.p.work])
        index = files.index(SQUARE.resolve())
        t.keys(*["Down"] * index, "Enter", gap_s=0.05)

    def _jog(self) -> None:
        """Forward for JOG_FLIP_S, back for JOG_FLIP_S, ...: a key (or command) every 0.1 s."""
        keys = ("Up", "Down") if self.p.console else ("forward", "back")
        t0 = time.monotonic()
        while not self._stop.wait(JOG_RESEND_S):
            which = keys[int((time.monotonic() - t0) / JOG_FLIP_S) % 2]
            try:
                if self.p.console:
                    self.p.tmux.keys(which)
                else:
                    self.p.client.jog(which)
            except Exception as exc:  # a failed key must not end the phase: count it
                self.error = f"{type(exc).__name__}: {exc}"

    def stop(self) -> None:
        from omnilab_app.launcher import wait_for

        self._stop.set()
        if self.thread is not None:
            self.thread.join(timeout=5.0)
        if self.phase == "mission":
            self.p.client.abort()
        self.p.client.stop()
        wait_for(lambda: self.p.ipc1_mode() in ("idle", "estop"), 5.0)


# -- one phase ----------------------------------------------------------------------------------
def _measure(platform: _Platform, phase: str, busy: int, window_s: float) -> dict[str, Any]:
    """One window of one phase: CPU per process, tick figures per host, e-stops, load."""
    assert platform.monitor is not None
    mon = platform.monitor
    clk = int(os.sysconf("SC_CLK_TCK"))
    rates = platform.robot.rates
    period = {"ipc1": rates.servo_period_s, "ipc2": rates.servo_period_s}
    period["world"] = rates.physics_period_s
    out: dict[str, Any] = {"phase": phase, "busy_processes": busy, "window_s": window_s}
    with busy_processes(busy) as busy_pids:
        driver = _Driver(platform, phase)
        probe: FloorProbe | None = None
        try:
            driver.start()
            time.sleep(SETTLE_S)  # the bench's own pacing, not a platform task
            procs = dict(platform.pids)
            extra = {"terminal (tmux)": platform.terminal_pid}
            extra.update({f"busy{i + 1}": pid for i, pid in enumerate(busy_pids)})
            everyone = {**procs, **{k: v for k, v in extra.items() if v}}
            load0 = os.getloadavg()
            probe = FloorProbe(window_s)  # the machine's own floor, in the same window
            t0 = time.monotonic()
            cpu0 = {name: read_threads(pid) for name, pid in everyone.items()}
            machine0 = read_machine()
            snap0 = {h: mon.next_report(h, t0, REPORT_WAIT_S) for h in HOSTS}
            time.sleep(max(0.0, window_s - (time.monotonic() - t0)))
            t1 = time.monotonic()
            cpu1 = {name: read_threads(pid) for name, pid in everyone.items()}
            machine1 = read_machine()
            snap1 = {h: mon.next_report(h, t1, REPORT_WAIT_S) for h in HOSTS}
            t_end = time.monotonic()
            load1 = os.getloadavg()
            out["floor"] = probe.result(timeout_s=REPORT_WAIT_S)
        finally:
            if probe is not None:
                probe.close()  # reaped whatever happened
            driver.stop()
    elapsed = t1 - t0
    cpu = {
        name: cpu_window(cpu0[name], cpu1[name], elapsed, clk, everyone[name]) for name in everyone
    }
    out["cpu"] = cpu
    out["platform_cores"] = sum(cpu[name]["cores"] for name in procs)
    out["hosts_cores"] = sum(cpu[h]["cores"] for h in HOSTS)
    ticks: dict[str, Any] = {}
    for host in HOSTS:
        a, b = snap0[host], snap1[host]
        fld = STATUS_FIELD[host]
        if a is None or b is None or fld not in a[1] or fld not in b[1]:
            ticks[host] = {"missing": f"no {fld} in {host}'s status within the window"}
            continue
        sa, sb = dict(a[1][fld]), dict(b[1][fld])
        for s, (arrived, report) in ((sa, a), (sb, b)):  # the host's clock, else arrival here
            s.setdefault("t", report.get("t", arrived))
        ticks[host] = window_lateness(sa, sb, period_s=period[host], task=MAIN_TASK.get(host))
        edges = ticks[host].pop("late_hist_edges_us", None)
        if edges is not None:  # the same for every host and phase: written once
            out["late_hist_edges_us"] = edges
    out["ticks"] = ticks
    out["safety"] = mon.between(t0, t_end)
    out["driver_error"] = driver.error
    out["load_average"] = {"start": list(load0), "end": list(load1)}
    out["machine_busy_cores"] = machine_busy_cores(machine0, machine1)
    out["machine_steal_cores"] = machine_steal_cores(machine0, machine1)
    return out


PHASES = ("idle", "jog", "mission")
BUSY_PHASES = ("idle", "jog")


def measure_variant(
    console: bool,
    window_s: float,
    work: Path,
    *,
    phases: Sequence[str] = PHASES,
    busy_levels: Sequence[int] = (0, 1, 2),
    profile_dir: Path | None = None,
) -> dict[str, Any]:
    """Start `omnilab up` (with or without the console), measure every phase, stop it."""
    platform = _Platform(console=console, work=work)
    result: dict[str, Any] = {"console": console, "phases": {}}
    try:
        platform.start()
        result["startup_s"] = platform.startup_s
        result["pids"] = dict(platform.pids)
        # Every host reporting and IPC-1 seeing (serial line up, every sonar fresh) before the
        # first window: IPC-2 reports only once it has reached the world, seconds after "up".
        result["ready_s"] = platform.wait_ready(READY_TIMEOUT_S)
        time.sleep(2.0)  # imports and first connections are over
        result["realtime"] = platform.realtime()  # once the tick threads have asked for it
        for busy in busy_levels:
            for phase in phases if busy == 0 else [p for p in phases if p in BUSY_PHASES]:
                tag = f"{phase} busy{busy}"
                print(f"bench platform: {'console' if console else 'hosts'} {tag}", file=sys.stderr)
                result["phases"][tag] = _measure(platform, phase, busy, window_s)
        if profile_dir is not None:
            result["profile"] = _profile(platform, window_s, profile_dir)
    finally:
        platform.close()
    return result


# -- optional profile (py-spy) ------------------------------------------------------------------
def _profile(platform: _Platform, window_s: float, folder: Path) -> dict[str, Any]:
    """py-spy record of each process while jogging (its own window: sampling costs CPU, so
    it never overlaps a measured one); raw collapsed stacks in `folder`, top leaf functions."""
    import shutil

    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        return {"error": "py-spy not installed (pip install py-spy)"}
    folder.mkdir(parents=True, exist_ok=True)
    tag = "console" if platform.console else "hosts"
    seconds = max(1, round(window_s))
    out: dict[str, Any] = {}
    driver = _Driver(platform, "jog")
    procs: dict[str, tuple[subprocess.Popen[bytes], Path]] = {}
    try:
        driver.start()
        for name, pid in platform.pids.items():
            path = folder / f"profile-{tag}-{name}.txt"
            argv = [
                spy,
                "record",
                "--nonblocking",
                "-d",
                str(seconds),
                "-p",
                str(pid),
                "-f",
                "raw",
                "-o",
                str(path),
            ]
            procs[name] = (
                subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE),
                path,
            )
        for name, (proc, path) in procs.items():
            try:
                _, err = proc.communicate(timeout=seconds + 60)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
            if path.exists():
                out[name] = {"file": str(path), "top": top_functions(path.read_text())}
            else:
                why = err.decode(errors="replace").strip()[-300:]
                out[name] = {"error": f"py-spy exited {proc.returncode}: {why}"}
    finally:
        for proc, _ in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=5.0)
        driver.stop()
    return out


def top_functions(collapsed: str, n: int = 12) -> list[tuple[str, float]]:
    """The functions where samples were taken (leaf frames) and their share, from py-spy's raw
    (collapsed stack: 'frame;frame;... count') output."""
    counts: dict[str, int] = {}
    total = 0
    for line in collapsed.splitlines():
        stack, _, num = line.rpartition(" ")
        if not stack or not num.isdigit():
            continue
        leaf = stack.rsplit(";", 1)[-1]
        counts[leaf] = counts.get(leaf, 0) + int(num)
        total += int(num)
    top = sorted(counts.items(), key=lambda kv: -kv[1])[:n]
    return [(name, c / total) for name, c in top] if total else []


# -- figures ------------------------------------------------------------------------------------
def _figures(result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each figure next to its issue #11 target (None where the issue sets none)."""
    f: dict[str, dict[str, Any]] = {}
    for vname, v in result.get("variants", {}).items():
        if "error" in v:
            f[f"{vname}: error"] = figure(None, "", None, v["error"].splitlines()[0][:80])
            continue
        what = "the console shows the robot" if vname == "console" else "every host is up"
        f[f"{vname}: start-up until {what}"] = figure(v.get("startup_s"), "s", 5.0, "5 s")
        f[f"{vname}: start-up until IPC-1 sees"] = figure(
            v.get("ready_s"), "s", None, "every host reporting, serial line up, sonars fresh"
        )
        for tag, ph in v.get("phases", {}).items():
            busy = ph["busy_processes"]
            load = ph["load_average"]["end"][0]
            pre = f"{vname} {tag}"
            if vname == "console":
                lim = CPU_IDLE_LIMIT_CORES if ph["phase"] == "idle" else CPU_MOVING_LIMIT_CORES
                text = f"{lim} core {ph['phase']} (load {load:.2f})"
            else:
                lim, text = None, f"hosts only: no target (load {load:.2f})"
            f[f"{pre}: CPU platform"] = figure(ph["platform_cores"], "cores", lim, text)
            busy_m = ph.get("machine_busy_cores")
            f[f"{pre}: whole machine busy"] = figure(
                busy_m, "cores", None, f"of {os.cpu_count()}: everyone's, this platform included"
            )
            f[f"{pre}: taken by the hypervisor (steal)"] = figure(
                ph.get("machine_steal_cores"),
                "cores",
                None,
                "vCPUs not run at all: no priority keeps a deadline then",
            )
            if busy == 0:
                for name, c in ph["cpu"].items():
                    if name in ("terminal (tmux)",) or name.startswith("busy"):
                        continue
                    f[f"{pre}: CPU {name}"] = figure(
                        c["cores"],
                        "cores",
                        None,
                        f"main thread {c['main_thread_cores']:.3f}, "
                        f"Zenoh threads {c['zenoh_threads_cores']:.3f}, "
                        f"other threads {c['other_threads_cores'] - c['zenoh_threads_cores']:.3f}",
                    )
            fl = ph.get("floor", {})
            if "late_us" in fl:
                f[f"{pre}: floor tick p99"] = figure(
                    fl["late_us"]["p99"], "us", None, "an empty 1 kHz FIFO tick beside the hosts"
                )
                f[f"{pre}: floor overruns"] = figure(
                    fl["overrun_rate"] * 100, "%", None, "the same empty tick, the same window"
                )
            for host, t in ph["ticks"].items():
                if "missing" in t:
                    f[f"{pre}: {host} tick p99"] = figure(None, "us", None, t["missing"])
                    continue
                recent = "" if t["source"].startswith("window") else " (last 4096 ticks)"
                if busy == 0:
                    p99_lim, p99_text = P99_LIMIT_US, "100 us, quiet machine"
                elif busy == 1:
                    p99_lim, p99_text = P99_BUSY_LIMIT_US, "500 us beside one CPU-bound process"
                else:
                    p99_lim, p99_text = None, "no target beside two (500 us beside one)"
                above = t.get("late_p99_above_us")
                label = f"{pre}: {host} tick p99{recent}" + (" above" if above else "")
                f[label] = figure(above if above else t.get("late_p99_us"), "us", p99_lim, p99_text)
                f[f"{pre}: {host} tick max{recent}"] = figure(
                    t.get("late_max_us"),
                    "us",
                    MAX_LIMIT_US if busy == 0 else None,
                    "1 ms, quiet machine" if busy == 0 else "no target beside a busy process",
                )
                rate = t.get("overrun_rate")
                f[f"{pre}: {host} overruns"] = figure(
                    None if rate is None else rate * 100,
                    "%",
                    OVERRUN_LIMIT * 100 if busy == 0 else None,
                    "0.1 % of ticks" if busy == 0 else "no target beside a busy process",
                )
                task = MAIN_TASK.get(host)
                ratio = t.get(f"{task}_runs_per_expected") if task else None
                if ratio is not None:
                    f[f"{pre}: {host} {task} runs / (elapsed / period)"] = figure(
                        ratio, "", 0.999, "0.999 (runs = elapsed / period)", at_least=True
                    )
            s = ph["safety"]
            if ph["phase"] != "mission":  # a mission may pause for an obstacle; idle or jog not
                f[f"{pre}: IPC-1 pauses"] = figure(
                    s["pauses"],
                    "",
                    0,
                    "0 when idle or jogging"
                    + ("; " + "; ".join(r for r in s["reasons"] if r.startswith("paused"))[:80]),
                )
            f[f"{pre}: e-stops"] = figure(
                s["estop_events"] + (1 if s["reports_in_estop"] and not s["estop_events"] else 0),
                "",
                0 if busy <= 1 else None,
                "0 e-stops"
                + ("; " + "; ".join(s["estop_messages"])[:80] if s["estop_messages"] else ""),
            )
    return f


# -- entry points -------------------------------------------------------------------------------
def run(
    quick: bool,
    *,
    variants: Sequence[str] = ("console", "hosts"),
    window_s: float | None = None,
    phases: Sequence[str] = PHASES,
    busy_levels: Sequence[int] = (0, 1, 2),
    run_dir: Path | None = None,
    profile: bool = False,
) -> dict[str, Any]:
    """Both variants (or those named), every phase; figures next to the issue's targets."""
    window = window_s if window_s is not None else (8.0 if quick else 20.0)
    result: dict[str, Any] = {
        "window_s": window,
        "clk_tck": os.sysconf("SC_CLK_TCK"),
        "load_average_at_start": list(os.getloadavg()),
        "source": _source(),
        "targets": {
            "cpu_idle_cores": CPU_IDLE_LIMIT_CORES,
            "cpu_moving_cores": CPU_MOVING_LIMIT_CORES,
            "p99_us": P99_LIMIT_US,
            "max_us": MAX_LIMIT_US,
            "overrun_rate": OVERRUN_LIMIT,
            "p99_beside_one_busy_us": P99_BUSY_LIMIT_US,
        },
        "variants": {},
    }
    with contextlib.ExitStack() as stack:
        base = run_dir or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        for vname in variants:
            try:
                result["variants"][vname] = measure_variant(
                    vname == "console",
                    window,
                    base / vname,
                    phases=phases,
                    busy_levels=busy_levels,
                    profile_dir=base if profile else None,
                )
            except Exception as exc:  # one variant failing must not hide the other's figures
                result["variants"][vname] = {"error": f"{type(exc).__name__}: {exc}"}
    result["load_average_at_end"] = list(os.getloadavg())
    result["figures"] = _figures(result)
    return result


def _source() -> dict[str, Any]:
    """What was measured: the commit and the files changed on top of it (a shared tree)."""

    def git(*args: str) -> str:
        try:
            out = subprocess.run(
                ["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.TimeoutExpired):
            return ""
        return out.stdout

    status = git("status", "--porcelain").splitlines()
    modified = [line[3:] for line in status if line[:2] != "??"]
    return {"head": git("rev-parse", "--short", "HEAD").strip(), "modified": modified}


def dumps(result: dict[str, Any]) -> str:
    """Indented JSON with each list of numbers on one line (histograms, load averages)."""
    text = json.dumps(result, indent=2, default=float)
    flat = re.compile(r"\[\s*((?:-?[\d.eE+-]+|null)(?:,\s*(?:-?[\d.eE+-]+|null))*)\s*\]")
    return flat.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.platform",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--quick", action="store_true", help="8 s windows instead of 20 s")
    ap.add_argument(
        "--json",
        metavar="FILE",
        type=Path,
        default=None,
        help="write the result here (default: bench/platform.json on a full run)",
    )
    ap.add_argument("--window", metavar="S", type=float, default=None, help="window length [s]")
    ap.add_argument("--variant", action="append", choices=("console", "hosts"), default=None)
    ap.add_argument(
        "--run-dir",
        metavar="DIR",
        type=Path,
        default=None,
        help="keep logs (and profiles) here (default: a temporary folder)",
    )
    ap.add_argument(
        "--profile",
        action="store_true",
        help="also py-spy each process while jogging (needs --run-dir for the files)",
    )
    args = ap.parse_args(argv)
    run_dir = args.run_dir
    if args.profile and run_dir is None:
        run_dir = Path("runs") / time.strftime("bench-platform-%Y%m%d-%H%M%S")
    result = {
        "benchmark": "platform",
        "machine": machine(),
        **run(
            args.quick,
            variants=args.variant or ("console", "hosts"),
            window_s=args.window,
            run_dir=None if run_dir is None else run_dir.resolve(),
            profile=args.profile,
        ),
    }
    from bench.runall import print_table

    print_table({"platform": result})
    out = args.json or (None if args.quick else REPO / "bench" / "platform.json")
    if out is not None:
        out.write_text(dumps(result) + "\n")
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
