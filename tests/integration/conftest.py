"""The `stack` fixture: world, IPC-2 and IPC-1 as real processes on free loopback ports.

`stack.up(world=..., sets=[...], roles=(...))` starts them and waits until the system runs;
whatever happens in the test, the console session is closed and every process it started is
stopped (the `processes` fixture's ProcessGroup: SIGCONT, SIGTERM, then SIGKILL).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from integration.harness import Stack

from omnilab_app.launcher import ProcessGroup


@pytest.fixture
def stack(processes: ProcessGroup, net_overrides: list[str], tmp_path: Path) -> Iterator[Stack]:
    s = Stack(processes, net_overrides, tmp_path)
    try:
        yield s
    finally:
        s.close()
