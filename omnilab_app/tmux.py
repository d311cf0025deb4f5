"""Drive `omnilab up` in a detached tmux session as a person at a terminal would.

Used by tests/test_tui_tmux.py and to make the README's live screenshot (`python -m omnilab_app.tmux
--screenshot docs/images/console-live.svg`). Each `Tmux` runs its own tmux server on a private
socket (`-L omnilab-test-<pid>`, no config file), so a user's tmux sessions are never seen or
touched; `close()` kills only that server. Keys go in with `send-keys`, the screen comes back as
plain text with `capture-pane`, so what is asserted is what a user reads.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SIZE = (160, 48)  # columns, rows: the size the console's layout is designed and tested for


class Tmux:
    """One detached tmux session on a private server, running one command."""

    def __init__(self, tag: str = "") -> None:
        self.socket = f"omnilab-test-{os.getpid()}{tag}"
        self.session = "up"
        self.socket_path = ""

    def _tmux(self, *args: str, check: bool = True) -> str:
        out = subprocess.run(
            ["tmux", "-L", self.socket, "-f", "/dev/null", *args],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if check and out.returncode != 0:
            raise RuntimeError(f"tmux {' '.join(args)}: {out.stderr.strip()}")
        return out.stdout

    def start(
        self, argv: Sequence[str], cwd: Path, env: dict[str, str], size: tuple[int, int] = SIZE
    ) -> None:
        """Run `argv` in a new session of `size`; the pane stays (dead) after it exits."""
        # COLUMNS and LINES would override the pane's size for the command (get_terminal_size)
        # The pane's shell prints the exit status (tmux's own pane_dead_status is sometimes
        # left empty when the pty closes before the exit is reaped).
        command = (
            "env -u COLUMNS -u LINES "
            + " ".join([*(f"{k}={shlex.quote(v)}" for k, v in env.items()), shlex.join(argv)])
            + '; echo "[exit status $?]"'
        )
        self._tmux(
            "new-session", "-d", "-s", self.session, "-x", str(size[0]), "-y", str(size[1]),
            "-c", str(cwd), command, ";", "set-option", "-t", self.session, "remain-on-exit", "on",
        )  # fmt: skip
        self.socket_path = self._tmux("display-message", "-p", "#{socket_path}").strip()

    def keys(self, *keys: str, gap_s: float = 0.0) -> None:
        """tmux key names: 'Up', 'Enter', 'M', 'C-s', 'q'."""
        for key in keys:
            self._tmux("send-keys", "-t", self.session, key)
            if gap_s:
                time.sleep(gap_s)

    def screen(self) -> str:
        """The pane's visible text."""
        return self._tmux("capture-pane", "-p", "-t", self.session, check=False)

    def history(self) -> str:
        """Everything the pane printed that is still in its history (for failure messages)."""
        return self._tmux("capture-pane", "-p", "-S", "-", "-t", self.session, check=False)

    def pane(self, fmt: str) -> str:
        return self._tmux("display-message", "-p", "-t", self.session, fmt, check=False).strip()

    @property
    def pid(self) -> int:
        """The command's pid (the one child of the pane's shell); 0 if it is not running."""
        shell = int(self.pane("#{pane_pid}") or 0)
        kids = children(shell) if shell else []
        return kids[0] if kids else 0

    def dead(self) -> tuple[bool, int | None]:
        """Whether the pane has exited, and the command's exit status (None: not printed)."""
        if self.pane("#{pane_dead}") != "1":
            return False, None
        m = re.findall(r"\[exit status (\d+)\]", self.history())
        return True, int(m[-1]) if m else None

    def wait_for(self, what: str, cond: Callable[[str], object], timeout_s: float) -> str:
        """Poll the screen until `cond(screen)` is true; the screen then, or fail with it."""
        deadline = time.monotonic() + timeout_s
        text = ""
        while time.monotonic() < deadline:
            text = self.screen()
            if cond(text):
                return text
            if self.dead()[0]:
                break
            time.sleep(0.1)
        raise AssertionError(f"not within {timeout_s:g} s: {what}\n--- screen:\n{text}")

    def kill_session(self) -> None:
        """Close the terminal: the pane's command gets SIGHUP, as when a window is closed."""
        self._tmux("kill-session", "-t", self.session, check=False)

    def close(self) -> None:
        """Kill this private server (and so the session: its command gets SIGHUP)."""
        self._tmux("kill-server", check=False)
        if self.socket_path:  # a killed (or emptied) server can leave its socket file behind
            Path(self.socket_path).unlink(missing_ok=True)


def children(pid: int) -> list[int]:
    """Direct children of `pid` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(entry.name))
    return sorted(out)


def running(pid: int) -> bool:
    """Whether `pid` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def odometer_x(screen: str) -> float | None:
    """The odometer's x [m] in the status panel ('odom   +0.123 ...')."""
    m = re.search(r"odom\s+([+-]\d+\.\d+)", screen)
    return float(m.group(1)) if m else None


ALIVE = re.compile(r"Alive\s+world\s+ipc2\s+ipc1")  # each name alone: none "?" or "DOWN"


def up_argv(run_dir: Path, overrides: Sequence[str], extra: Sequence[str] = ()) -> list[str]:
    sets = [a for o in overrides for a in ("--set", o)]
    return [
        sys.executable,
        "-m",
        "omnilab_app.cli",
        "up",
        "--run-dir",
        str(run_dir),
        "--timeout",
        "60",
        *sets,
        *extra,
    ]  # fmt: skip  (60 s: on a loaded 2-core machine start-up has taken 40 s)


def make_screenshot(target: Path, work: Path) -> None:
    """The README's live screenshot: jog a little, start square.task, put G's box in the first
    side so the robot pauses before it, save the console's SVG (ctrl+s) and copy it to target."""
    from omnilab_app.launcher import loopback_overrides
    from tui.screens import task_files

    work.mkdir(parents=True, exist_ok=True)
    run_dir = work / "run"
    env = {"OMNILAB_NO_REALTIME": "1", "TZ": os.environ.get("TZ", "UTC")}
    tmux = Tmux("-shot")
    files = task_files([work / "examples", REPO / "examples", work])
    try:
        tmux.start(up_argv(run_dir, loopback_overrides()), work, env)
        tmux.wait_for("all alive", lambda s: ALIVE.search(s) and odometer_x(s) is not None, 60)
        tmux.keys(*["Up"] * 10, gap_s=0.05)  # a short jog forward: the odometer trail
        time.sleep(1.5)
        tmux.keys("M")
        tmux.wait_for("the picker", lambda s: "Start a mission" in s, 10)
        tmux.keys(*["Down"] * files.index((REPO / "examples" / "square.task").resolve()), "Enter")
        tmux.wait_for("mission mode", lambda s: re.search(r"Mode\s+mission", s), 10)
        time.sleep(0.8)  # the first side under way at 0.4 m/s: the box goes 1 m ahead in it
        tmux.keys("G")
        tmux.wait_for("paused in front of it", lambda s: re.search(r"Mode\s+paused", s), 15)
        time.sleep(1.0)
        tmux.keys("C-s")
        shot = tmux.wait_for("screenshot", lambda s: "screenshot: " in s, 10)
        path = re.search(r"screenshot: (\S+\.svg)", shot)
        saved = Path(path.group(1)) if path else None
        if saved is None or not saved.exists():
            shots = sorted(run_dir.glob("console-*.svg"))
            if not shots:
                raise RuntimeError("no screenshot in the run folder")
            saved = shots[-1]
        shutil.copyfile(saved, target)
        print(f"saved {target}")
        tmux.keys("q")
        tmux.wait_for("omnilab up exits", lambda s: tmux.dead()[0], 30)
    finally:
        pid = tmux.pid if not tmux.dead()[0] else 0
        kids = children(pid) if pid else []
        tmux.close()
        for kid in kids:  # started by this run's `omnilab up`: by id, if SIGHUP left any
            if running(kid):
                os.kill(kid, signal.SIGKILL)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--screenshot", metavar="SVG", required=True, type=Path)
    parser.add_argument("--work", metavar="DIR", default=Path("/tmp/omnilab-shot"), type=Path)
    args = parser.parse_args(argv)
    make_screenshot(args.screenshot.resolve(), args.work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
