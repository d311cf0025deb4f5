"""The serial line's Zenoh wire, polled (IPC-1's): chunks wait in the subscriber's own FIFO until
the tick polls, then come in order; a full FIFO loses its oldest chunks, as a UART's overrun.
Two real sessions on loopback ports of their own."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import zenoh

from link.keys import Keys
from link.session import open_session
from link.zenoh_wire import ZenohWire
from omnilab.robot import Robot
from omnilab_app.launcher import wait_for


@pytest.fixture
def sessions(net_robot: Robot) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    ipc1 = open_session(net_robot.network, "ipc1")
    ipc2 = open_session(net_robot.network, "ipc2")
    try:
        yield ipc1, ipc2
    finally:
        ipc2.close()
        ipc1.close()


def _wires(
    net_robot: Robot, sessions: tuple[zenoh.Session, zenoh.Session], fifo_chunks: int
) -> tuple[ZenohWire, ZenohWire]:
    keys = Keys.of(net_robot.network)
    ipc1 = ZenohWire(sessions[0], keys, "ipc1", polled=True, fifo_chunks=fifo_chunks)
    ipc2 = ZenohWire(sessions[1], keys, "ipc2")
    # Both ends see each other's token once the sessions have met: then chunks get through.
    assert wait_for(lambda: ipc1.peer_alive is True and ipc2.peer_alive is True, 10.0)
    return ipc1, ipc2


@pytest.mark.timeout(60)
@pytest.mark.parametrize("fifo_chunks", [64, 8], ids=["room", "overrun"])
def test_a_polled_wire_delivers_only_when_polled_in_order_and_the_newest_if_full(
    net_robot, sessions, fifo_chunks: int
) -> None:
    # 20 chunks sent before the tick polls. With room for 64 all come, in order, once; with
    # room for 8 (a tick thread stalled) the FIFO has lost the oldest 12, as a UART's overrun.
    ipc1, ipc2 = _wires(net_robot, sessions, fifo_chunks=fifo_chunks)
    got: list[bytes] = []
    ipc1.set_receiver(got.append)
    try:
        chunks = [bytes([i]) * 12 for i in range(20)]
        for chunk in chunks:
            ipc2.send(chunk)
        time.sleep(0.5)  # on loopback the chunks have long arrived
        assert got == []  # nothing ran on Zenoh's thread: the chunks wait for the tick
        ipc1.poll()
        assert got == chunks[-fifo_chunks:]
        ipc1.poll()
        assert got == chunks[-fifo_chunks:]  # each chunk once
    finally:
        ipc1.close()
        ipc2.close()
