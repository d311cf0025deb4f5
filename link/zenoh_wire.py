"""The serial line over Zenoh: the wire, the peer's liveliness, the fault profile and the stats.

`ZenohWire` publishes this end's chunks on `serial/ipc2-ipc1` (IPC-2) or `serial/ipc1-ipc2`
(IPC-1) and subscribes to the other direction. On a sparse host (IPC-2) the subscriber callback
is the UART receive interrupt: it appends the chunk to the endpoint's ring and sets the receive
task's flag, nothing else, and so wakes the sleeping tick. A dense host (IPC-1, a tick every
millisecond) polls instead (`polled=True`): Zenoh's receive thread puts each chunk in a bounded
ring of the subscriber's own (zenoh's RingChannel, in Rust: no Python, no GIL on that thread;
the UART's FIFO: when full the oldest chunk is lost, an overrun the frames' CRC and sequence
numbers show) and the tick's first sensor task moves them on, so the receive task runs at the
same tick as it would have after the interrupt. A callback takes the GIL on Zenoh's thread at
any moment, the tick's wake included: IPC-1's ticks that served a chunk were 16-17 % of its
ticks and 26-35 % of those that started more than 150 us late; polled, 17 % and 8-22 %
(docs/LINK.md). It also watches the peer's liveliness token `alive/<peer>` (and can
declare this end's own).

`LinkControl` gives a running endpoint its fault profile from `link/faults` (JSON
``{"up": PROFILE, "down": PROFILE}``) and answers `link/stats/<role>` queries with the latest
statistics snapshot (refreshed by `publish(now)` from a scheduler task).
"""

from __future__ import annotations

import contextlib
import json
import logging
from typing import Any

import zenoh

from link.endpoint import ROLES, SerialEndpoint
from link.faults import LinkFaults
from link.keys import Keys
from link.line import Receiver

log = logging.getLogger(__name__)

# A polled wire's FIFO [chunks]: IPC-2 sends at most a chunk a millisecond, so 4 s of the line
# (a tick thread stalled that long has long declared the line down, serial.down_timeout_s).
POLLED_FIFO_CHUNKS = 4096


class ZenohWire:
    """One end of the line on a Zenoh session (see the module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        role: str,
        *,
        declare_alive: bool = True,
        polled: bool = False,
        fifo_chunks: int = POLLED_FIFO_CHUNKS,
    ):
        if role not in ROLES:
            raise ValueError(f"role must be 'ipc1' or 'ipc2', got {role!r}")
        tx_dir, _, peer = ROLES[role]
        tx_key, rx_key = (
            (keys.serial_up, keys.serial_down)
            if tx_dir == "up"
            else (keys.serial_down, keys.serial_up)
        )
        self.peer_alive: bool | None = None
        self.departures = 0
        self._irq: Receiver | None = None
        # express: no batching, a chunk leaves at once (a UART does not wait). BLOCK: a UART
        # never loses bytes between its shift register and the cable; Zenoh's DROP did, on a busy
        # machine. A dead or hung peer cannot block for long: its transport closes (lease 1 s).
        self._pub = session.declare_publisher(
            tx_key, express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.polled = polled
        self._sub: Any = session.declare_subscriber(
            rx_key, zenoh.handlers.RingChannel(fifo_chunks) if polled else self._on_sample
        )
        self._token = (
            session.liveliness().declare_token(keys.alive(role)) if declare_alive else None
        )
        self._alive_sub = session.liveliness().declare_subscriber(
            keys.alive(peer), self._on_alive, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        irq = self._irq
        if irq is not None:
            irq(sample.payload.to_bytes())

    def poll(self) -> None:
        irq = self._irq
        if not self.polled or irq is None:
            return
        try_recv = self._sub.try_recv
        while True:
            sample = try_recv()
            if sample is None:
                return
            irq(sample.payload.to_bytes())

    def _on_alive(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        if not alive:
            self.departures += 1  # before the flag: a tick that sees False sees this one
        self.peer_alive = alive

    def send(self, data: bytes) -> None:
        self._pub.put(data)

    def set_receiver(self, irq: Receiver) -> None:
        self._irq = irq

    def close(self) -> None:
        self._irq = None
        for thing in (self._alive_sub, self._token, self._sub, self._pub):
            if thing is not None:
                with contextlib.suppress(zenoh.ZError):
                    thing.undeclare()


class LinkControl:
    """Fault profile in, statistics out, for one endpoint on a Zenoh session."""

    def __init__(self, session: zenoh.Session, keys: Keys, endpoint: SerialEndpoint):
        self.endpoint = endpoint
        self.rejected = 0
        self.last_error = ""
        self._snapshot: bytes = b"{}"
        self._stats_key = f"{keys.link_stats}/{endpoint.role}"
        self._faults_sub = session.declare_subscriber(keys.link_faults, self._on_faults)
        self._queryable = session.declare_queryable(self._stats_key, self._on_query)
        self._pub = session.declare_publisher(self._stats_key)

    def _on_faults(self, sample: zenoh.Sample) -> None:
        # Parsing here is fine: this is not the serial interrupt; the profile is taken at a tick.
        try:
            faults = LinkFaults.from_json(json.loads(sample.payload.to_bytes()))
        except Exception as exc:  # a bad profile from the network is counted, never fatal
            self.rejected += 1
            self.last_error = str(exc)
            log.warning("ignored a bad fault profile on link/faults: %s", exc)
            return
        self.endpoint.set_faults(faults)

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(self._stats_key, self._snapshot)

    def snapshot(self) -> dict[str, Any]:
        """The endpoint's statistics now, as plain data: take it in the endpoint's tick."""
        data = self.endpoint.stats.to_dict()
        data["faults_rejected"] = self.rejected
        return data

    def send(self, data: dict[str, Any]) -> None:
        """Answer queries with `data` from now on and publish it (may run off the tick)."""
        self._snapshot = json.dumps(data).encode()
        self._pub.put(self._snapshot)

    def publish(self) -> dict[str, Any]:
        """`snapshot` and `send` at once; returns the snapshot."""
        data = self.snapshot()
        self.send(data)
        return data

    def close(self) -> None:
        for thing in (self._faults_sub, self._queryable, self._pub):
            with contextlib.suppress(zenoh.ZError):
                thing.undeclare()


def put_faults(session: zenoh.Session, keys: Keys, faults: LinkFaults) -> None:
    """Send a fault profile to both hosts (what `omnilab fault` does)."""
    session.put(keys.link_faults, json.dumps(faults.to_json()))


def query_stats(session: zenoh.Session, keys: Keys, timeout_s: float = 1.0) -> dict[str, Any]:
    """The latest statistics of every endpoint that answers, by role."""
    out: dict[str, Any] = {}
    for reply in session.get(f"{keys.link_stats}/*", timeout=timeout_s):
        if reply.ok is not None:
            try:
                data = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            out[str(reply.ok.key_expr).rsplit("/", 1)[-1]] = data
    return out
