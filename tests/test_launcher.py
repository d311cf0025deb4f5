"""Child processes started by the launcher never outlive their group, whatever they do."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omnilab.robot import Network
from omnilab_app.launcher import Child, ProcessGroup, free_port, loopback_overrides, wait_for


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie still answers kill(0); it is reaped by wait() in stop().
    return False


def test_close_stops_a_child_that_ignores_sigterm(tmp_path):
    stubborn = (
        "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        "print('ignoring SIGTERM', flush=True)\ntime.sleep(60)\n"
    )
    with ProcessGroup(tmp_path) as group:
        child = group.start("stubborn", [sys.executable, "-c", stubborn])
        # its handler is installed once it says so (a fixed sleep lost the race on a busy box)
        assert wait_for(lambda: "ignoring SIGTERM" in child.tail(), 30.0), child.tail()
    started = time.monotonic()
    assert not child.alive()
    assert _gone(child.pid)
    # SIGTERM was ignored, so close() escalated to SIGKILL.
    assert child.popen.returncode == -signal.SIGKILL
    assert time.monotonic() - started < 10


def test_close_on_exception_still_stops_children(tmp_path):
    group = ProcessGroup(tmp_path)
    try:
        with group:
            child = group.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
            raise RuntimeError("test failed half-way")
    except RuntimeError:
        pass
    assert not child.alive()


def test_a_stopped_child_is_continued_and_terminated(tmp_path):
    with ProcessGroup(tmp_path) as group:
        group.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
        group.signal("sleeper", signal.SIGSTOP)
        code = group.stop("sleeper", timeout_s=3.0)
    assert code == -signal.SIGTERM


def test_logs_are_captured_per_child(tmp_path):
    with ProcessGroup(tmp_path) as group:
        child = group.start("echo", [sys.executable, "-c", "print('hello from child')"])
        child.popen.wait(timeout=10)
    assert "hello from child" in child.tail()


def _zombie_or_gone(pid: int) -> bool:
    """Gone, or a zombie that nobody has reaped yet (its parent, killed, never waits)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


@pytest.mark.timeout(60)
def test_the_suites_processes_die_with_a_killed_test_run(processes, tmp_path):
    # The fixture's group arms PR_SET_PDEATHSIG, as `omnilab run`'s does. An owner process
    # that starts a child through such a group and is then SIGKILLed (nothing of it runs
    # after) must take the child with it.
    assert processes.die_with_parent
    owner_code = (
        "import sys, time\n"
        "from omnilab_app.launcher import ProcessGroup\n"
        f"group = ProcessGroup({str(tmp_path / 'owner')!r}, die_with_parent=True)\n"
        "child = group.start('sleeper', [sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        "print(child.popen.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    owner = subprocess.Popen([sys.executable, "-c", owner_code], stdout=subprocess.PIPE, text=True)
    child_pid = None
    try:
        assert owner.stdout is not None
        child_pid = int(owner.stdout.readline())
        assert not _zombie_or_gone(child_pid)
        owner.kill()
        owner.wait(timeout=10)
        assert wait_for(lambda: _zombie_or_gone(child_pid), 10.0)
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait(timeout=10)
        if child_pid is not None and not _zombie_or_gone(child_pid):
            os.kill(child_pid, signal.SIGKILL)


def test_free_ports_are_loopback_and_not_the_defaults():
    ports = {free_port() for _ in range(5)}
    assert not ports & {int(e.rsplit(":", 1)[1]) for e in Network().endpoints.values() if e}
    overrides = loopback_overrides()
    assert len(overrides) == 5
    assert all("tcp/127.0.0.1:" in o for o in overrides)


def test_omnilab_up_starts_nothing_once_stopped(tmp_path):
    """`omnilab up` starts its children after the console's first frame, from a worker: a
    console quit before that must not leave children started after the final stop_all."""
    import argparse

    from omnilab_app.commands.up import Supervisor

    args = argparse.Namespace(robot=None, overrides=[], world=None, timeout=20.0)
    sup = Supervisor(args, tmp_path / "logs")
    try:
        sup.stop_all()
        sup.start("world")
        assert sup.group.children == {}
    finally:
        sup.group.close(timeout_s=3.0)  # a child started by mistake is stopped all the same


def _up_without_console(
    processes: ProcessGroup, net_overrides: list[str], tmp_path: Path
) -> tuple[Child, list[int]]:
    """`omnilab up --no-console` on the test's free ports, once its three hosts are up; and
    their pids, from its lines."""
    sets = [a for o in net_overrides for a in ("--set", o)]
    up = processes.start_omnilab(
        "up", ["up", "--no-console", *sets, "--run-dir", str(tmp_path / "run")]
    )
    assert wait_for(lambda: "all processes up" in up.tail(), 60.0), up.tail()
    pids = [int(p) for p in re.findall(r"is up \(pid (\d+)", up.tail())]
    assert len(pids) == 3, up.tail()
    return up, pids


@pytest.mark.integration
@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_omnilab_up_without_console_stops_on_a_signal(processes, net_overrides, tmp_path, sig):
    """`omnilab up --no-console` (what a script or a service manager runs) stops itself and its
    three processes on SIGTERM, ctrl+c and a closed terminal. Its handler used to set a
    threading.Event that its main thread was waiting on: the handler, run on that thread inside
    the wait, blocked on the event's lock forever, and the platform ran on."""
    up, pids = _up_without_console(processes, net_overrides, tmp_path)
    os.kill(up.pid, sig)
    # The children stop within the launcher's grace (5 s each at worst) and `up` returns.
    assert wait_for(lambda: up.popen.poll() is not None, 30.0), up.tail()
    assert up.popen.returncode == 0, up.tail()
    assert wait_for(lambda: all(_gone(p) for p in pids), 10.0)
    assert "omnilab up: stopped" in up.tail(), up.tail()


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_omnilab_up_without_console_killed_outright_takes_its_hosts_along(
    processes, net_overrides, tmp_path
):
    """A script's `omnilab up --no-console` that dies without its handlers running (SIGKILL, a
    crash) must not leave three hosts running: each was started with PR_SET_PDEATHSIG, so
    the kernel sends it SIGTERM, and it stops as on any SIGTERM."""
    up, pids = _up_without_console(processes, net_overrides, tmp_path)
    try:
        os.kill(up.pid, signal.SIGKILL)
        assert wait_for(lambda: all(_zombie_or_gone(p) for p in pids), 20.0), pids
    finally:  # a host left behind by a failure is stopped all the same
        for pid in pids:
            if not _zombie_or_gone(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_omnilab_up_with_the_viewers_serves_them_and_stops_them_too(
    processes, net_overrides, tmp_path
):
    """`omnilab up --foxglove PORT --ros2`: two more children, the Foxglove server and the ROS 2
    bridge (its router on a free port where nothing listens: it keeps trying), come up like
    the hosts (their liveliness tokens) and stop with them."""
    from foxglove_client import SUBPROTOCOL, watch

    port = free_port()
    router = f'ros2.router="tcp/127.0.0.1:{free_port()}"'
    sets = [a for o in [*net_overrides, router] for a in ("--set", o)]
    run_dir = str(tmp_path / "run")
    up = processes.start_omnilab(
        "up", ["up", "--no-console", *sets, "--foxglove", str(port), "--ros2", "--run-dir", run_dir]
    )
    assert wait_for(lambda: "all processes up" in up.tail(), 60.0), up.tail()
    assert "foxglove is up" in up.tail() and "ros2 is up" in up.tail(), up.tail()
    pids = [int(p) for p in re.findall(r"is up \(pid (\d+)", up.tail())]
    assert len(pids) == 5, up.tail()
    session = watch(f"ws://127.0.0.1:{port}", ["/report"], lambda s: "/report" in s.messages)
    assert session.subprotocol == SUBPROTOCOL and session.messages["/report"], session
    os.kill(up.pid, signal.SIGTERM)
    assert wait_for(lambda: up.popen.poll() is not None, 30.0), up.tail()
    assert wait_for(lambda: all(_gone(p) for p in pids), 10.0)
