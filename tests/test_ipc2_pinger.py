"""IPC-2's pinger over a real Zenoh session: what the sonar task takes when a window closes.

A queryable of the test stands where the world's `sonar/ping` is. The pinger's replies wait in
a FIFO of their own until the window closes (`take`); what comes after it, or not at all (the
querier's timeout gives an error reply), is counted late when the next group fires, and an
error reply in time is counted as an error. The offload is the test itself (`post` runs the
send at once), so each query leaves when the group fires.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from ipc2_sonar.host import ZenohPinger
from link.bus import PingReading, decode_ping_request, encode_ping_reply
from link.keys import Keys
from omnilab.robot import Robot

TIMEOUT_S = 0.3  # the querier's; a window here is whatever the test waits between fire and take
DELIVERY_S = 0.2  # loopback, one process: far more than a reply takes to arrive


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    s = zenoh.open(conf)
    try:
        yield s
    finally:
        s.close()


class World:
    """The world's ping queryable: answers at once, holds queries, or answers with an error."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.key = keys.sonar_ping
        self.mode = "answer"
        self.held: list[zenoh.Query] = []
        self.answered = threading.Event()
        self._q = session.declare_queryable(self.key, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        if self.mode == "hold":
            self.held.append(query)
            self.answered.set()
            return
        self.answer(query)

    def answer(self, query: zenoh.Query) -> None:
        request = decode_ping_request(query.payload.to_bytes() if query.payload else b"", 8)
        if self.mode == "error":
            query.reply_err(b"the world refuses")
        else:
            # sensor s echoes after s milliseconds, but sensor 4 hears nothing
            readings = [
                PingReading(s, 1.0, None if s == 4 else s * 1e-3, None) for s in request.sensors
            ]
            query.reply(self.key, encode_ping_reply(readings, single=False))
        query.drop()
        self.answered.set()

    def close(self) -> None:
        self._q.undeclare()


@pytest.fixture
def rig(session: zenoh.Session, robot: Robot) -> Iterator[tuple[ZenohPinger, World]]:
    keys = Keys.of(robot.network)
    world = World(session, keys)
    pinger = ZenohPinger(session, keys, timeout_s=TIMEOUT_S, post=lambda send: send())
    try:
        yield pinger, world
    finally:
        pinger.undeclare()
        world.close()


def _fire(pinger: ZenohPinger, world: World, ping_id: int, sensors: tuple[int, ...]) -> None:
    world.answered.clear()
    pinger.fire(ping_id, sensors, 1.0)
    assert world.answered.wait(5.0), "the query never reached the world"
    time.sleep(DELIVERY_S)


def test_the_window_closing_takes_the_worlds_echoes(rig: tuple[ZenohPinger, World]) -> None:
    pinger, world = rig
    _fire(pinger, world, 1, (0, 4))
    assert pinger.take(1) == {0: 0.0, 4: None}
    _fire(pinger, world, 2, (2, 6))
    assert pinger.take(1) is None  # an older ping's window: nothing for it
    assert pinger.take(2) == {2: 2e-3, 6: 6e-3}
    assert pinger.take(2) is None  # taken once
    assert pinger.counters() == {"replies": 2, "late": 0, "errors": 0, "send_errors": 0}


def test_a_reply_after_the_window_closed_is_late_not_an_echo(
    rig: tuple[ZenohPinger, World],
) -> None:
    pinger, world = rig
    world.mode = "hold"
    _fire(pinger, world, 1, (1, 5))
    assert pinger.take(1) is None  # the window closes before the world answers
    world.mode = "answer"
    world.answer(world.held.pop())
    time.sleep(DELIVERY_S)
    _fire(pinger, world, 2, (3, 7))  # the next firing counts what came late
    assert pinger.counters()["late"] == 1
    assert pinger.take(2) == {3: 3e-3, 7: 7e-3}  # the late reply is not taken for this one
    assert pinger.counters()["replies"] == 1


def test_an_unanswered_ping_times_out_late_and_an_error_reply_is_an_error(
    rig: tuple[ZenohPinger, World],
) -> None:
    pinger, world = rig
    world.mode = "hold"
    _fire(pinger, world, 1, (0,))
    assert pinger.take(1) is None
    time.sleep(TIMEOUT_S + DELIVERY_S)  # the querier gives up: its timeout's error reply
    world.mode = "error"
    _fire(pinger, world, 2, (1,))
    assert pinger.counters()["late"] == 1
    assert pinger.take(2) is None  # only an error came
    assert pinger.counters() == {"replies": 0, "late": 1, "errors": 1, "send_errors": 0}
    for query in world.held:
        query.drop()
