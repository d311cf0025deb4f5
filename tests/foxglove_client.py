"""A minimal client of the Foxglove WebSocket protocol (subprotocol `foxglove.sdk.v1`), built on
the `websockets` package, for the tests: what any viewer that speaks the SDK's protocol does.

Text frames are JSON with an `op` (serverInfo, advertise, ...); a binary frame of message data
is opcode 0x01, the subscription id (uint32, little-endian), the log time (uint64 ns, LE), then
the payload (here JSON) - Foxglove's ws-protocol specification, "Message Data".
"""

from __future__ import annotations

import asyncio
import json
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


@dataclass
class Session:
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)  # topic -> advertisement
    subprotocol: str | None = None
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # (log ns, JSON)


async def _session(
    url: str, topics: list[str], done: Callable[[Session], bool], timeout_s: float
) -> Session:
    out = Session()
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
        out.subprotocol = ws.subprotocol
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        by_sub: dict[int, str] = {}
        subscribed = False
        while loop.time() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), max(0.01, deadline - loop.time()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    out.server_info = msg
                elif msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        out.channels[ch["topic"]] = ch
                if not subscribed and all(t in out.channels for t in topics):
                    subs = [
                        {"id": i, "channelId": out.channels[t]["id"]} for i, t in enumerate(topics)
                    ]
                    by_sub = {s["id"]: t for s, t in zip(subs, topics, strict=True)}
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    subscribed = True
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub_id, log_ns = struct.unpack_from("<IQ", frame, 1)
            topic = by_sub.get(sub_id)
            if topic is not None:
                out.messages.setdefault(topic, []).append((log_ns, json.loads(frame[13:])))
            if done(out):
                break
    return out


def watch(
    url: str, topics: list[str], done: Callable[[Session], bool], timeout_s: float = 10.0
) -> Session:
    """Connect, subscribe to `topics` once advertised, collect until `done(session)` or timeout."""
    return asyncio.run(_session(url, topics, done, timeout_s))
