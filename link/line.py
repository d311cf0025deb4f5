"""The line itself, transport-agnostic: a paced transmitter, a receive ring, and the `Wire`.

The transmitter is a UART: frames are written into a bounded TX queue and leave it at the baud
rate (8N1: 10 bits on the wire per byte), a few bytes per scheduler tick, each tick's bytes as
one chunk through the sender's `FaultInjector` onto the `Wire`. A queue asked to hold more than
`tx_queue_bytes` drops its oldest frames that have not started, and counts them. The receive ring
is what the receive interrupt appends to; the receive task drains it.

Two wires: `ZenohWire` (link/zenoh_wire.py; real processes) and `MemoryWire` here (both ends in
one process on the virtual clock). Nothing in this module imports Zenoh.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Callable
from typing import Protocol

from link.faults import FaultInjector, FaultProfile

BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit

Receiver = Callable[[bytes], None]


class Wire(Protocol):
    """Carries chunks of bytes to the other end and calls the receive interrupt with its chunks.

    `peer_alive` is True/False once the wire has seen the peer's liveliness come or go, None when
    it cannot tell (the endpoint then relies on its down timeout alone); `departures` counts the
    times it saw it go, so that a new departure is told from one already seen.

    A `polled` wire calls the receive interrupt only from `poll`, which the endpoint's tick
    calls once a tick: what arrived waits in the wire's own bounded FIFO meanwhile (a UART's),
    so no other thread runs Python for it.
    """

    peer_alive: bool | None
    departures: int
    polled: bool

    def send(self, data: bytes) -> None:
        """Put one chunk on the line. Called from the scheduler thread only."""
        ...

    def set_receiver(self, irq: Receiver) -> None:
        """Install the receive interrupt: called with each chunk, from any thread (a polled
        wire: from `poll`)."""
        ...

    def poll(self) -> None:
        """A polled wire: hand what arrived since the last call to the receive interrupt, in
        order. Otherwise nothing. Called from the scheduler thread only."""
        ...

    def close(self) -> None: ...


class RxRing:
    """Chunks from the interrupt to the receive task. `push` is one deque append: no lock, no
    parsing, never blocks. When full the oldest chunk is lost, counted in `overflows`."""

    def __init__(self, capacity_chunks: int = 8192):
        self._q: deque[bytes] = deque(maxlen=capacity_chunks)
        self.pushed = 0
        self.popped = 0

    def push(self, data: bytes) -> None:
        self._q.append(data)
        self.pushed += 1

    def drain(self) -> bytes:
        """Everything received so far, in order, as one byte string."""
        out: list[bytes] = []
        q = self._q
        while q:
            try:
                out.append(q.popleft())
            except IndexError:
                break
        self.popped += len(out)
        return b"".join(out)

    @property
    def overflows(self) -> int:
        return max(0, self.pushed - self.popped - len(self._q))


class Transmitter:
    """A UART transmit side paced by the baud rate; call `tick(now)` every scheduler tick.

    A tick may send floor(budget) bytes, where the budget grows by baud/10 bytes a second while
    there is something to send (an idle line banks no credit). The bytes go through the fault
    injector; delayed chunks wait in a heap and leave at the first tick at or after their due
    time, so everything, faults included, runs on the host's clock.
    """

    def __init__(
        self,
        *,
        baud: int,
        queue_bytes: int,
        chunk_bytes: int,
        send: Callable[[bytes], None],
        seed: int | None = None,
    ):
        self.base_baud = baud
        self.baud = baud
        self.queue_bytes = queue_bytes
        self.chunk_bytes = chunk_bytes
        self._send = send
        self._seed = seed
        self.injector = FaultInjector(FaultProfile(), seed)
        self._profile_t0 = 0.0
        self._frames: deque[bytes] = deque()
        self._head_offset = 0  # bytes of the first frame already on the wire
        self._queued = 0
        self._budget = 0.0
        self._last_t: float | None = None
        self._delayed: list[tuple[float, int, bytes]] = []
        self._n_delayed = 0
        self.bytes_written = 0
        self.bytes_sent = 0  # bytes that left the UART (before faults)
        self.chunks_sent = 0
        self.queue_drops = 0  # frames dropped because the TX queue was full
        self.queue_drop_bytes = 0
        # Called with each frame whose last byte just went on the wire (benchmarks, tracing).
        self.on_frame_done: Callable[[bytes], None] | None = None
        self._done: list[bytes] = []

    # -- configuration ------------------------------------------------------------------------
    def set_profile(self, profile: FaultProfile, now: float) -> None:
        """Apply a new fault profile from `now` on (its cut times count from here)."""
        self.injector = self.injector.with_profile(profile, self._seed)
        self._profile_t0 = now
        self.baud = profile.baud or self.base_baud

    @property
    def bytes_per_s(self) -> float:
        return self.baud / BITS_PER_BYTE

    @property
    def queued_bytes(self) -> int:
        return self._queued

    def queue_time_s(self) -> float:
        """How long the bytes already queued take on the wire."""
        return self._queued / self.bytes_per_s

    # -- writing ------------------------------------------------------------------------------
    def write(self, frame: bytes, now: float) -> bool:
        """Queue one encoded frame. Returns False if it (or older frames) had to be dropped."""
        ok = True
        if len(frame) > self.queue_bytes:
            self.queue_drops += 1
            self.queue_drop_bytes += len(frame)
            return False
        # Drop the oldest frames not yet started until the new one fits.
        while self._queued + len(frame) > self.queue_bytes:
            if len(self._frames) > 1 or (self._frames and self._head_offset == 0):
                idx = 1 if self._head_offset else 0
                old = self._frames[idx]
                del self._frames[idx]
                self._queued -= len(old)
                self.queue_drops += 1
                self.queue_drop_bytes += len(old)
                ok = False
            else:
                self.queue_drops += 1
                self.queue_drop_bytes += len(frame)
                return False
        if self._queued == 0 and (self._last_t is None or now > self._last_t):
            # The line was idle: the first bit starts now, with no banked credit.
            self._last_t = now
            self._budget = 0.0
        self._frames.append(frame)
        self._queued += len(frame)
        self.bytes_written += len(frame)
        return ok

    def next_due_s(self) -> float:
        """When `tick` next has work: every tick while bytes are queued (-inf), the first delayed
        chunk's due time, or never (inf) on an idle line."""
        if self._queued:
            return -math.inf
        return self._delayed[0][0] if self._delayed else math.inf

    # -- the tick -----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        if not self._queued:
            # Idle line (most ticks): no credit banks up, only delayed chunks may be due.
            self._last_t = now
            self._budget = 0.0
            if self._delayed:
                self._release(now)
            return
        if self._last_t is None:
            self._last_t = now
        if self._queued:
            self._budget += max(0.0, now - self._last_t) * self.bytes_per_s
        self._last_t = now
        n = min(math.floor(self._budget + 1e-9), self._queued)
        if n > 0:
            self._budget -= n
            data = self._take(n)
            for i in range(0, len(data), self.chunk_bytes):
                self._emit(data[i : i + self.chunk_bytes], now)
            if self._done:
                done, self._done = self._done, []
                if self.on_frame_done is not None:
                    for frame in done:
                        self.on_frame_done(frame)
        if not self._queued:
            self._budget = 0.0
        self._release(now)

    def _take(self, n: int) -> bytes:
        parts: list[bytes] = []
        self._queued -= n
        while n > 0:
            head = self._frames[0]
            avail = len(head) - self._head_offset
            k = min(avail, n)
            parts.append(head[self._head_offset : self._head_offset + k])
            n -= k
            if k == avail:
                finished = self._frames.popleft()
                if self.on_frame_done is not None:
                    self._done.append(finished)
                self._head_offset = 0
            else:
                self._head_offset += k
        return b"".join(parts)

    def _emit(self, chunk: bytes, now: float) -> None:
        self.bytes_sent += len(chunk)
        for delay_s, data in self.injector.apply(chunk, now - self._profile_t0):
            if not data:
                continue
            if delay_s <= 0.0:
                self._put(data)
            else:
                self._n_delayed += 1
                heapq.heappush(self._delayed, (now + delay_s, self._n_delayed, data))

    def _release(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now + 1e-12:
            _, _, data = heapq.heappop(self._delayed)
            self._put(data)

    def _put(self, data: bytes) -> None:
        self.chunks_sent += 1
        self._send(data)


class MemoryWire:
    """One end of an in-memory line: `send` calls the other end's receive interrupt at once.

    Made in pairs by `memory_line()`. The line's delay, pacing and faults are the transmitter's,
    on the host's (virtual) clock, so a virtual run equals a real one given the seed.
    """

    def __init__(self) -> None:
        self.peer: MemoryWire | None = None
        self.peer_alive: bool | None = None
        self.departures = 0
        self.polled = False  # `send` interrupts the peer at once
        self._irq: Receiver | None = None
        self.closed = False

    def send(self, data: bytes) -> None:
        peer = self.peer
        if peer is not None and peer._irq is not None and not peer.closed and not self.closed:
            peer._irq(data)

    def set_receiver(self, irq: Receiver) -> None:
        self._irq = irq

    def poll(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True
        if self.peer is not None:
            self.peer.peer_alive = False
            self.peer.departures += 1


def memory_line() -> tuple[MemoryWire, MemoryWire]:
    """A connected pair of in-memory wire ends (give one to each endpoint)."""
    a, b = MemoryWire(), MemoryWire()
    a.peer, b.peer = b, a
    a.peer_alive = b.peer_alive = True
    return a, b
