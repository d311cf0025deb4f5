"""The bridge's publisher numbers its samples as rmw_zenoh does, whoever calls it.

The platform's sources call `put` from Zenoh's threads, and two of them can run at once (samples
of one source reaching the bridge's session over two transports). A ROS subscriber checks
`sequence_number` for gaps and order, so the numbers must reach the wire in the order they were
given: 1, 2, 3... per publisher, with no repeat and no swap.
"""

from __future__ import annotations

import threading
import time

import zenoh

from ros2_bridge.face import RELIABLE, RosTopic
from ros2_bridge.messages import JOINT_STATE
from ros2_bridge.process import _Publisher
from ros2_bridge.rmw import NodeIdentity, decode_attachment

THREADS = 4
PUTS_PER_THREAD = 500


def _local_session() -> zenoh.Session:
    """A peer that neither listens nor connects: its own subscriber gets its puts."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(conf)


def test_concurrent_puts_reach_the_wire_numbered_in_order() -> None:
    with _local_session() as session:
        node = NodeIdentity(0, str(session.info.zid()), 0, "/", "omnilab")
        topic = RosTopic("/joint_states", JOINT_STATE, RELIABLE)
        seen: list[int] = []
        lock = threading.Lock()

        def on_sample(sample: zenoh.Sample) -> None:
            assert sample.attachment is not None
            with lock:
                seen.append(decode_attachment(sample.attachment.to_bytes()).sequence_number)

        publisher = _Publisher(session, node, 1, topic)
        sub = session.declare_subscriber(publisher.key, on_sample)
        start = threading.Barrier(THREADS)

        def put_many() -> None:
            start.wait(timeout=10)
            for _ in range(PUTS_PER_THREAD):
                publisher.put(b"\x00\x01\x00\x00")

        threads = [threading.Thread(target=put_many) for _ in range(THREADS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
        # A Python function as the handler is called from a thread of zenoh-python's own,
        # through a queue: the last samples may still be on their way when the puts return.
        total = THREADS * PUTS_PER_THREAD
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            with lock:
                if len(seen) >= total:
                    break
            time.sleep(0.01)
        sub.undeclare()
        publisher.close()
    assert seen == list(range(1, total + 1)), [(i, s) for i, s in enumerate(seen, 1) if s != i][:5]
