"""`omnilab up`: the whole platform in one command, with the operator console in the foreground.

Starts the world, IPC-2 and IPC-1 together as separate processes (each logging to
RUN_DIR/<name>.log, RUN_DIR = runs/<date-time>/ unless --run-dir; `--set` options go to every
child, so `--set network.world=...` moves the whole platform) and opens the console at once: its
hosts panel says what each child is doing (starting, up, failed with the last line of its log),
from the launcher's view of the process and the liveliness token the console sees, so a user
watches the platform come up instead of a blank terminal. Quitting the console (q, ctrl+c, a
closed terminal, SIGTERM) stops every child; a child that dies is shown with its last log lines
and can be restarted from the console. A child that failed while starting (exited, or is not up
after --timeout) and was not brought up since makes `omnilab up` exit 1 after the console
closes, with an error that names it and ends with its log. `--no-console` waits for every
child's liveliness (the same errors, at once) and keeps them running until SIGINT/SIGTERM (for
scripts, or a console on another machine).
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from omnilab.errors import RunFailed, UsageError
from omnilab.robot import load_robot
from omnilab_app.cli import add_robot_options
from omnilab_app.launcher import ProcessGroup

ORDER = ("world", "ipc2", "ipc1")  # IPC-2 waits for the world (--world-timeout); IPC-1 for nobody
COMMAND = {"world": "sim", "ipc2": "ipc2", "ipc1": "ipc1", "foxglove": "foxglove", "ros2": "ros2"}
FOXGLOVE_PORT = 8765  # Foxglove's default
LEAVE_TIMEOUT_S = 3.0  # after SIGTERM/SIGHUP, the console's own exit may take this long


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument(
        "--world", metavar="FILE", default=None, help="world file (default: the empty room)"
    )
    parser.add_argument(
        "--record", metavar="FILE", default=None, help="record the run to this MCAP file"
    )
    parser.add_argument(
        "--run-dir", metavar="DIR", default=None, help="log folder (default: runs/<date-time>/)"
    )
    parser.add_argument(
        "--timeout",
        metavar="S",
        type=float,
        default=20.0,
        help="each process may take this long to come up (then it counts as failed)",
    )
    parser.add_argument(
        "--no-console", action="store_true", help="start the processes only; stop on ctrl+c"
    )
    parser.add_argument(
        "--tick-trace",
        metavar="DIR",
        default=None,
        help="each host keeps every tick and writes it to DIR/HOST-PID.npz when it stops; "
        "`python -m bench.ticktrace DIR` reads them (docs/ARCHITECTURE.md)",
    )
    parser.add_argument(
        "--foxglove",
        metavar="PORT",
        nargs="?",
        type=int,
        const=FOXGLOVE_PORT,
        default=None,
        help=f"also serve the platform to the Foxglove app on ws://127.0.0.1:PORT "
        f"(default {FOXGLOVE_PORT}; docs/ECOSYSTEM.md)",
    )
    parser.add_argument(
        "--ros2",
        action="store_true",
        help="also run the ROS 2 bridge (`omnilab ros2`: a node on the router at ros2.router)",
    )


def children(args: argparse.Namespace) -> tuple[str, ...]:
    """The children of this `omnilab up`: the three hosts and the optional viewers' servers."""
    extra: tuple[str, ...] = ("foxglove",) if getattr(args, "foxglove", None) is not None else ()
    extra += ("ros2",) if getattr(args, "ros2", False) else ()
    return ORDER + extra


def child_args(name: str, args: argparse.Namespace) -> list[str]:
    """The `omnilab ...` arguments of one child: its command and the same robot options."""
    out = [COMMAND[name]]
    if args.robot:
        out += ["--robot", str(Path(args.robot).resolve())]
    for ov in args.overrides:
        out += ["--set", ov]
    if name == "world" and args.world:
        out += ["--world", str(Path(args.world).resolve())]
    if name == "ipc2":  # it waits for the world, which starts at the same time
        out += ["--world-timeout", f"{getattr(args, 'timeout', 20.0):g}"]
    if name == "foxglove":
        out += ["--port", str(args.foxglove)]
    return out


class Supervisor:
    """The children of `omnilab up`: start in order, watch, restart, stop all."""

    def __init__(self, args: argparse.Namespace, run_dir: Path):
        self.args = args
        self.run_dir = run_dir
        # Without the console every child is started from the main thread, and none is
        # restarted: each can die with this process (PR_SET_PDEATHSIG fires when the thread
        # that started it ends), so an `up` killed outright (SIGKILL, a crash) leaves no host
        # running. The console starts them from a worker thread that ends: not there.
        self.group = ProcessGroup(run_dir, die_with_parent=bool(getattr(args, "no_console", False)))
        trace = getattr(args, "tick_trace", None)
        if trace:
            from omnilab.runtime import TICK_TRACE_ENV  # numpy: only when asked

            self.group.env[TICK_TRACE_ENV] = str(Path(trace).resolve())
        self.names = children(args)
        self.restarts: dict[str, int] = dict.fromkeys(self.names, 0)
        self.timeout_s: float = getattr(args, "timeout", 20.0)
        self._lock = threading.Lock()
        self._last: dict[str, Any] = {}
        self._tails: dict[tuple[str, int], str] = {}  # log tail of an exited instance, read once
        self._closed = False  # after stop_all nothing starts again (a late start_all, a restart)

    def start(self, name: str) -> None:
        with self._lock:
            if self._closed:  # the console was quit before (or while) its children launched
                return
            if name in self.group.children:
                self.group.stop(name, timeout_s=3.0)
            self.group.start_omnilab(name, child_args(name, self.args))

    def restart(self, name: str) -> None:
        self.restarts[name] = self.restarts.get(name, 0) + 1
        self.start(name)

    def poll(self) -> dict[str, Any]:
        """Each child as the console shows it. Never waits: while a restart holds the lock (its
        stop may take 3 s) the console gets the previous answer, so its screen never freezes."""
        from tui.state import ProcessInfo

        if not self._lock.acquire(blocking=False):
            return dict(self._last)
        try:
            out: dict[str, Any] = {}
            for name, child in self.group.children.items():
                running = child.alive()
                tail = ""
                if not running:
                    key = (name, child.pid)
                    if key not in self._tails:
                        self._tails[key] = child.tail(12)
                    tail = self._tails[key]
                out[name] = ProcessInfo(
                    name=name,
                    running=running,
                    exit_code=None if running else child.popen.returncode,
                    log_tail=tail,
                    log_path=str(child.log_path),
                    restarts=self.restarts.get(name, 0),
                    pid=child.pid,
                    started_s=child.started_s,
                    timeout_s=self.timeout_s,
                )
            self._last = out
            return dict(out)
        finally:
            self._lock.release()

    def stop_all(self) -> None:
        with self._lock:
            self._closed = True
            self.group.close(timeout_s=3.0)


def wait_alive(sup: Supervisor, robot: Any, names: tuple[str, ...], timeout_s: float) -> None:
    """Block until each child's liveliness token is seen; RunFailed names the one that is not."""
    from link.keys import Keys
    from link.session import open_session

    keys = Keys.of(robot.network)
    with open_session(robot.network, "console") as session:
        for name in names:
            child = sup.group.children[name]
            deadline = time.monotonic() + timeout_s
            while True:
                if not child.alive():
                    raise RunFailed(
                        f"{name} exited with code {child.popen.returncode} while starting; "
                        f"end of {child.log_path}:\n{child.tail(15)}"
                    )
                replies = list(session.liveliness().get(keys.alive(name), timeout=0.3))
                if any(r.ok is not None for r in replies):
                    print(f"omnilab up: {name} is up (pid {child.pid}, log {child.log_path})")
                    break
                if time.monotonic() > deadline:
                    raise RunFailed(
                        f"{name} did not come up within {timeout_s:g} s; "
                        f"end of {child.log_path}:\n{child.tail(15)}"
                    )
                time.sleep(0.1)


def start_failures(procs: dict[str, Any], seen: dict[str, Any], now_s: float) -> str:
    """The error for children that failed while starting, '' when none did.

    `procs`: the launcher's view now (Supervisor.poll); `seen`: the console's view (its
    state.processes, which knows whether each instance came up). A child failed while starting
    when this instance exited before it came up, or is still not up past its timeout; one that
    came up and died later was shown in the console and is not an error of `omnilab up`.
    """
    from tui.state import host_state

    out = []
    for name, proc in procs.items():
        was = seen.get(name)
        if was is not None and (was.pid, was.restarts) == (proc.pid, proc.restarts):
            proc.came_up = was.came_up
        kind, _ = host_state(proc, proc.came_up, now_s)
        if proc.came_up or kind not in ("failed", "late"):
            continue
        if kind == "failed":
            head = f"{name} exited with code {proc.exit_code} while starting"
        else:
            head = f"{name} did not come up within {proc.timeout_s:g} s"
        out.append(f"{head}; end of {proc.log_path}:\n{proc.log_tail or '(empty log)'}")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot, args.overrides)
    if args.foxglove is not None and not 0 < args.foxglove <= 65535:
        raise UsageError(f"--foxglove {args.foxglove}: a port is 1..65535")
    if args.world:
        from sim.worldfile import load_world

        load_world(args.world)  # a bad world file fails here, before anything starts
    run_dir = Path(args.run_dir or Path("runs") / time.strftime("%Y%m%d-%H%M%S")).resolve()
    sup = Supervisor(args, run_dir)
    stop = threading.Event()
    app: Any = None

    def on_signal(sig: int, _frame: FrameType | None) -> None:
        # No lock may be taken here: Python runs the handler on the main thread, which may be
        # inside a wait holding that very lock (an Event.set here hung `up --no-console`).
        if app is None:
            raise KeyboardInterrupt  # unwinds through the finally: every child is stopped
        stop.set()  # the main thread runs the console's loop here, never a wait on `stop`
        threading.Thread(target=leave, args=(sig,), name="up-leave", daemon=True).start()

    def leave(sig: int) -> None:
        """Stop the children first, then ask the console to exit; exit anyway if it cannot.

        A closed terminal (SIGHUP) leaves the console writing to a dead tty: its writer queue
        fills, its loop blocks and would never run `exit`, so the finally would never run.
        """
        sup.stop_all()
        threading.Thread(
            target=lambda: app.call_from_thread(app.exit, 0), name="up-exit", daemon=True
        ).start()
        if not left.wait(LEAVE_TIMEOUT_S):
            os._exit(128 + sig)

    left = threading.Event()  # set once the console has returned

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        print(f"omnilab up: logs in {run_dir}")

        def start_all() -> None:
            # All at once: start-up costs (imports, a session) overlap, so on a busy machine
            # the wait is the slowest child's, not the sum. IPC-2 waits for the world by itself.
            for name in sup.names:
                sup.start(name)

        if args.no_console:
            start_all()
            wait_alive(sup, robot, sup.names, args.timeout)
            # Our own handler for ctrl+c too: started in the background by a script, SIGINT
            # comes ignored (POSIX), and Python keeps it so.
            old[signal.SIGINT] = signal.signal(signal.SIGINT, on_signal)
            try:
                # Said inside the try: a script that stops us as soon as it reads this line
                # (tests/test_launcher.py does) gets the clean stop, exit 0, not the
                # KeyboardInterrupt of a signal that landed before the try (exit 130).
                print("omnilab up: all processes up; ctrl+c stops them")
                while True:
                    time.sleep(0.5)
                    for name, info in sup.poll().items():
                        if not info.running:
                            raise RunFailed(
                                f"{name} exited with code {info.exit_code}:\n{info.log_tail}"
                            )
            except KeyboardInterrupt:  # ctrl+c, SIGTERM, SIGHUP: the finally stops them all
                return 0
        from tui.app import OmnilabConsole
        from tui.bridge import Bridge

        startup = []
        if args.record:
            path = str(Path(args.record).resolve())
            startup.append({"cmd": "record", "action": "start", "path": path})
        backend = Bridge(robot)
        # The children start once the console is on screen (on_screen): started before it, their
        # imports and sessions (3 processes on 2 cores) delayed its first frame by seconds.
        app = OmnilabConsole(robot, backend, supervisor=sup, startup=startup, on_screen=start_all)
        try:
            app.run()
        finally:
            left.set()
            backend.close()
        if not stop.is_set():  # quit by the user, not a signal that stopped the children first
            procs = sup.poll()
            for name, info in procs.items():  # the tail of one that is still running, too
                if not info.log_tail:
                    info.log_tail = sup.group.children[name].tail(12)
            error = start_failures(procs, app.state.processes, time.monotonic())
            if error:
                raise RunFailed(error)
        return 0
    finally:
        sup.stop_all()
        for s, handler in old.items():
            signal.signal(s, handler)
        print(
            f"omnilab up: stopped {', '.join(sup.group.children) or 'nothing'}; logs in {run_dir}"
        )
