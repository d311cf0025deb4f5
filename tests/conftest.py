"""Shared fixtures: a robot on free loopback ports, and child processes that never leak."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from omnilab.robot import Robot, load_robot
from omnilab_app.launcher import ProcessGroup, loopback_overrides

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples"

# Child processes in tests run as a user's do: each host's tick thread, and only it, takes
# SCHED_FIFO where the system allows (root here and in CI). The ticks sleep between deadlines
# (a few percent of a core each), so a busy test machine stays responsive, and the 1 ms loops
# keep their deadlines beside the other tests. OMNILAB_NO_REALTIME=1 turns it off.


@pytest.fixture
def robot() -> Robot:
    """The shipped default robot."""
    return load_robot()


@pytest.fixture
def net_overrides() -> list[str]:
    """`--set` overrides placing every process on a free loopback port, never the defaults."""
    return loopback_overrides()


@pytest.fixture
def net_robot(net_overrides: list[str]) -> Robot:
    """The default robot with its network on free loopback ports (same as `net_overrides`)."""
    return load_robot(None, net_overrides)


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[ProcessGroup]:
    """Start omnilab processes; all are stopped when the test ends, pass or fail, and die with
    the test run if it is killed (a timeout's SIGKILL, a second Ctrl-C: no `finally` runs then;
    three hosts of a suite stopped that way were once found still running 90 minutes later,
    beside every benchmark since). The tests start them from pytest's main thread."""
    group = ProcessGroup(tmp_path / "logs", die_with_parent=True)
    try:
        yield group
    finally:
        group.close(timeout_s=3.0)


@pytest.fixture
def cpu_hog() -> Iterator[subprocess.Popen[bytes]]:
    """One CPU-bound process beside the test (what a user's own computation looks like to the
    platform), killed when the test ends, pass or fail; it also dies by itself after 10 min."""
    hog = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import time\nend = time.time() + 600\nwhile time.time() < end: pass",
        ]
    )
    try:
        yield hog
    finally:
        hog.kill()
        hog.wait(timeout=5.0)
