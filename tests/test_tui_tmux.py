"""`omnilab up` in a real terminal (a detached tmux of 160x48), driven as a new user would.

Free loopback ports are passed with `--set network.*` (loopback_overrides), which `omnilab up`
forwards to each child, so this runs beside a platform already up on the default ports. The
tmux server is private to this test (its own socket, see omnilab_app/tmux.py) and is killed in a
finally; the children of `omnilab up` are found from its pid and must all be gone after q.
"""

from __future__ import annotations

import os
import re
import signal
from pathlib import Path

import pytest

from omnilab_app.launcher import loopback_overrides, wait_for
from omnilab_app.tmux import ALIVE, REPO, Tmux, children, odometer_x, running, up_argv
from tui.screens import task_files

pytestmark = pytest.mark.integration


@pytest.mark.timeout(100)
def test_omnilab_up_in_a_terminal_jogs_runs_square_and_quits_cleanly(tmp_path: Path) -> None:
    overrides = loopback_overrides()
    world_endpoint = overrides[0].split("=", 1)[1].strip('"')
    run_dir = tmp_path / "run"
    tmux = Tmux()
    kids: list[int] = []
    try:
        env = {"OMNILAB_NO_REALTIME": "1", "PYTHONFAULTHANDLER": "1"}
        tmux.start(up_argv(run_dir, overrides), tmp_path, env)
        screen = tmux.wait_for(
            "the map, every process alive and IPC-1's odometer",
            lambda s: ALIVE.search(s) and odometer_x(s) is not None,
            60,
        )
        up_pid = tmux.pid
        assert up_pid, screen
        assert "m per 10 cells" in screen and "no world yet" not in screen, screen
        # the three children run on this test's ports, not the defaults
        kids = children(up_pid)
        cmdlines = [Path(f"/proc/{k}/cmdline").read_bytes().split(b"\0") for k in kids]
        roles = sorted(c[3].decode() for c in cmdlines)  # python -m omnilab_app.cli ROLE ...
        assert roles == ["ipc1", "ipc2", "sim"], cmdlines
        assert all(world_endpoint.encode() in b"".join(c) for c in cmdlines)

        x0 = odometer_x(screen)
        assert x0 is not None, screen
        # A held key: a terminal repeats it ~30/s. 20 presses 50 ms apart are a 1 s hold; at the
        # jog speed (0.2 m/s) that is ~0.2 m (less 0.04 m to accelerate, plus the 0.6 s
        # deadman after the last one). 0.05 m leaves room for a starved machine.
        tmux.keys(*["Up"] * 20, gap_s=0.05)
        tmux.wait_for(
            "the odometer's x grows",
            lambda s: (odometer_x(s) or x0) > x0 + 0.05,
            10,
        )
        tmux.wait_for("the jog ends (deadman)", lambda s: re.search(r"Mode\s+idle", s), 10)

        tmux.keys("M")
        tmux.wait_for("the task picker", lambda s: "Start a mission" in s, 10)
        # The picker lists examples/ of the working folder (none here), the repository's, then
        # the working folder; the same function tells where square.task is in that list.
        files = task_files([tmp_path / "examples", REPO / "examples", tmp_path])
        index = files.index((REPO / "examples" / "square.task").resolve())
        tmux.keys(*["Down"] * index, "Enter", gap_s=0.05)
        screen = tmux.wait_for(
            "mission mode with the task's progress",
            lambda s: (
                re.search(r"Mode\s+mission", s)
                and re.search(r"Task\s+\w+ square\.task\s+\[\d+/\d+\]", s)
                and re.search(r"\d+%", s)
            ),
            15,
        )

        tmux.keys("q")
        if not wait_for(lambda: tmux.dead()[0], 30.0):
            if running(up_pid):  # hung on the way out: faulthandler prints every thread's stack
                os.kill(up_pid, signal.SIGABRT)
                wait_for(lambda: not running(up_pid), 5.0)
            raise AssertionError(f"omnilab up did not exit after q:\n{tmux.history()[-8000:]}")
        dead, status = tmux.dead()
        assert dead and status == 0, f"exit status {status}\n{tmux.screen()}"
        assert "omnilab up: stopped world, ipc2, ipc1" in tmux.screen()
        assert wait_for(lambda: not any(running(k) for k in kids), 5.0), [
            k for k in kids if running(k)
        ]
        assert not running(up_pid)
    finally:
        tmux.close()
        for kid in kids:  # this test's own children, by id, if anything above failed
            if running(kid):
                os.kill(kid, signal.SIGKILL)


@pytest.mark.timeout(100)
def test_closing_the_terminal_stops_every_process(tmp_path: Path) -> None:
    """SIGHUP while the console runs: its tty is gone, so its own loop may never run `exit`;
    `omnilab up` stops the children anyway (it used to leave all three running)."""
    tmux = Tmux("-hup")
    kids: list[int] = []
    try:
        tmux.start(up_argv(tmp_path / "run", loopback_overrides()), tmp_path, {})
        tmux.wait_for("every process alive", lambda s: ALIVE.search(s), 60)
        up_pid = tmux.pid
        kids = children(up_pid)
        assert len(kids) == 3, kids
        tmux.kill_session()
        # children stop on SIGTERM within their 3 s grace; up gives its console 3 s (LEAVE)
        assert wait_for(lambda: not any(running(p) for p in [up_pid, *kids]), 15.0), [
            p for p in [up_pid, *kids] if running(p)
        ]
    finally:
        tmux.close()
        for kid in kids:
            if running(kid):
                os.kill(kid, signal.SIGKILL)
