"""Start platform processes as children and make sure none outlives its owner.

Used by `omnilab up`, `omnilab run` and by the tests. Each child gets its own log file and its
own process group; `ProcessGroup.close()` (also on any exception, via `with`) sends SIGTERM,
waits a bounded time, then SIGKILLs whatever is left.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def loopback_overrides(robot_id: str | None = None) -> list[str]:
    """`--set` overrides that put every listening process (world, IPC-1, IPC-2, the Foxglove and
    ROS 2 servers) on free loopback ports."""
    names = ("world", "ipc1", "ipc2", "foxglove", "ros2")
    out = [f'network.{name}="tcp/127.0.0.1:{free_port()}"' for name in names]
    if robot_id:
        out.append(f'network.robot_id="{robot_id}"')
    return out


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen[bytes]
    log: IO[bytes] = field(repr=False)
    started_s: float = 0.0  # time.monotonic() when it was started, for "starting for 3 s"

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, lines: int = 20) -> str:
        """The last lines of the child's log, for error messages."""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


class ProcessGroup:
    """A set of child processes that are all stopped when the group closes."""

    def __init__(
        self,
        log_dir: str | Path,
        *,
        env: dict[str, str] | None = None,
        die_with_parent: bool = False,
    ):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.children: dict[str, Child] = {}
        # Linux: children get SIGTERM when the thread that started them dies, even by SIGKILL
        # (no `finally` runs then). Only for owners that start every child from one thread.
        self.die_with_parent = die_with_parent and sys.platform.startswith("linux")

    def start_omnilab(self, name: str, args: Sequence[str]) -> Child:
        """Start `omnilab ARGS...` with this interpreter, logging to LOG_DIR/NAME.log."""
        return self.start(name, [sys.executable, "-m", "omnilab_app.cli", *args])

    def start(self, name: str, argv: Sequence[str]) -> Child:
        if name in self.children and self.children[name].alive():
            raise RuntimeError(f"{name} is already running")
        log_path = self.log_dir / f"{name}.log"
        log = log_path.open("ab")
        popen = subprocess.Popen(
            list(argv),
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=self.env,
            start_new_session=True,
            preexec_fn=_die_with_parent(os.getpid()) if self.die_with_parent else None,
        )
        child = Child(
            name=name,
            argv=list(argv),
            log_path=log_path,
            popen=popen,
            log=log,
            started_s=time.monotonic(),
        )
        self.children[name] = child
        return child

    def signal(self, name: str, sig: int) -> None:
        child = self.children[name]
        if child.alive():
            os.killpg(child.pid, sig)

    def stop(self, name: str, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, wait up to `timeout_s`, then SIGKILL. Returns the exit code."""
        child = self.children[name]
        if child.alive():
            try:
                os.killpg(child.pid, signal.SIGCONT)  # a stopped child cannot handle SIGTERM
                os.killpg(child.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                child.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, signal.SIGKILL)
                child.popen.wait(timeout=5.0)
        child.log.close()
        return child.popen.returncode

    def close(self, timeout_s: float = 5.0) -> None:
        for name in reversed(list(self.children)):
            self.stop(name, timeout_s)

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _die_with_parent(parent_pid: int) -> Callable[[], None]:
    """A preexec_fn: SIGTERM this child when its parent dies (prctl PR_SET_PDEATHSIG).

    libc is loaded here, in the parent: between fork and exec the child only makes the call.
    """
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)

    def arm() -> None:
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        if os.getppid() != parent_pid:  # the parent died before the prctl: go now
            os._exit(1)

    return arm


def wait_for(predicate: object, timeout_s: float, interval_s: float = 0.02) -> bool:
    """Poll `predicate()` until true or `timeout_s` passes; return whether it became true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(interval_s)
    return bool(predicate())  # type: ignore[operator]
