"""The IPC-2 process: the sonar core on the wall clock, the world's sonar bus and the serial line.

One sparse scheduler on a 1 ms grid (robot.rates.servo_period_s) runs, in priority order: the
serial endpoint's receive, transmit and heartbeat tasks, the sonar task (`SonarCore.tick`) and the
status task (5 Hz). The grid is the servo tick, not coarser, because the transmitter paces bytes
per tick (11.5 bytes a tick at 115200 baud) and a scan should leave the moment its window closes;
but IPC-2 has nothing to do on most ticks, so the scheduler only wakes for what is next: the
next firing or window close, the next tick of bytes to pace, the heartbeat, the status, a
received chunk (the receive interrupt rings it), and the link's housekeeping.

Pings never block the tick: a group is fired with a querier's `get` sent from the offload
worker, its replies queued by Zenoh in a FIFO of that ping's own (no Python on Zenoh's thread).
The sonar task drains and decodes them when the window closes; a reply that comes later is
counted late and thrown away.

Exit codes: 0 after SIGINT/SIGTERM or --duration; 3 when the world's liveliness token is not
seen within --world-timeout (the world is not running, or on another endpoint); 2 for a bad
robot description or option.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from types import FrameType
from typing import IO, Any

import zenoh

from ipc2_sonar.core import Echoes, build_ipc2
from link.bus import BusError, decode_ping_reply, encode_ping_request
from link.keys import Keys
from link.session import close_all, open_session
from link.zenoh_wire import LinkControl, ZenohWire
from omnilab.errors import OmnilabError
from omnilab.robot import Robot
from omnilab.runtime import Scheduler, Tick, WallClock, try_realtime

STATUS_PERIOD_S = 0.2  # the operator console's refresh (5 Hz)
REALTIME_PRIORITY = 40  # SCHED_FIFO of the tick thread: below the servo and the world (50)
EXIT_WORLD_UNREACHABLE = 3


class WorldUnreachable(OmnilabError):
    """The world process did not show up in time: IPC-2 has nothing to ping. Exit code 3."""

    exit_code = EXIT_WORLD_UNREACHABLE


# Replies a ping's FIFO holds: one world answers each query, and a timeout adds an error reply.
PING_REPLY_FIFO = 4
STALE_PINGS = 8  # older pings whose late replies are still counted (the timeout is 2 windows)


class ZenohPinger:
    """Fires a group as one `sonar/ping` query; its replies wait in a FIFO of their own until
    the sonar task takes them when the window closes. The query goes through a querier
    declared once, not `session.get` with its key each time.

    `post` (the scheduler's offload) sends each query off the tick thread: `get` takes Zenoh's
    locks, which its own threads of normal priority hold too, so the real-time tick could wait
    behind one of them preempted (the sonar task was the longest task in most of IPC-2's
    overrunning ticks). The tick only notes which ping it awaits; the query leaves in the
    worker's next gap between ticks (about a millisecond; at most `OFFLOAD_MAX_DEFER_S`, 20 ms,
    which still leaves the world's answer inside the 29 ms listening window).

    The replies are queued by Zenoh in Rust (a `FifoChannel`), not handed to a Python callback:
    a callback takes the GIL on Zenoh's thread just when the world's answer comes, about 2 ms
    after the firing, and IPC-2's tick at that deadline waited for it (traced idle runs: 217 of
    the 233 ticks more than 90 us late fell 2 ms after a firing, where one tick in five of the
    others does). The tick drains the FIFO when the window closes; replies that come after it,
    or the timeout's error reply, are counted late when the next group fires."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        timeout_s: float,
        post: Callable[[Callable[[], None]], None],
    ):
        self._querier = session.declare_querier(
            keys.sonar_ping, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE
        )
        self._post = post
        self._lock = threading.Lock()  # the tick's fire/take against the worker's send
        self._awaited: int | None = None
        self._replies: Any = None  # the awaited ping's FIFO, once its query has left
        self._stale: deque[Any] = deque(maxlen=STALE_PINGS)  # older pings' FIFOs
        self.replies = 0
        self.late = 0  # replies after their window closed (or for an older ping)
        self.errors = 0  # error replies and undecodable payloads
        self.send_errors = 0

    def fire(self, ping_id: int, sensors: tuple[int, ...], t_s: float) -> None:
        self._count_late()
        with self._lock:
            if self._replies is not None:
                self._stale.append(self._replies)
            self._awaited, self._replies = ping_id, None
        payload = encode_ping_request(sensors)

        def send() -> None:
            try:
                replies = self._querier.get(
                    zenoh.handlers.FifoChannel(PING_REPLY_FIFO), payload=payload
                )
            except zenoh.ZError:
                self.send_errors += 1
                return
            with self._lock:
                if self._awaited == ping_id:
                    self._replies = replies
                else:  # its window closed before the query left: whatever comes is late
                    self._stale.append(replies)

        self._post(send)

    def _count_late(self) -> None:
        """Count what reached the older pings' FIFOs; forget those Zenoh has closed."""
        with self._lock:
            stale = list(self._stale)
        for replies in stale:
            late, closed = _drain(replies)
            self.late += len(late)
            if closed:
                with self._lock, contextlib.suppress(ValueError):
                    self._stale.remove(replies)

    def undeclare(self) -> None:
        self._querier.undeclare()

    def take(self, ping_id: int) -> Echoes | None:
        with self._lock:
            if ping_id != self._awaited:
                return None
            replies, self._awaited = self._replies, None
            self._replies = None
        if replies is None:  # the query has not left yet: `send` files it as stale
            return None
        got, closed = _drain(replies)
        if not closed:
            with self._lock:
                self._stale.append(replies)
        payloads = []
        for reply in got:
            ok = reply.ok
            if ok is None:
                self.errors += 1
            else:
                payloads.append(ok.payload.to_bytes())
        if not payloads:
            return None
        echoes: Echoes = {}
        for data in payloads:
            try:
                readings = decode_ping_reply(data)
            except BusError:
                self.errors += 1
                continue
            self.replies += 1
            for r in readings:
                echoes[r.sensor] = r.echo_s
        return echoes

    def counters(self) -> dict[str, int]:
        return {
            "replies": self.replies,
            "late": self.late,
            "errors": self.errors,
            "send_errors": self.send_errors,
        }


def _drain(replies: Any) -> tuple[list[zenoh.Reply], bool]:
    """What a ping's FIFO holds now, and whether Zenoh has closed it (no more will come)."""
    got: list[zenoh.Reply] = []
    while True:
        try:
            reply = replies.try_recv()
        except zenoh.ZError:  # empty and closed: the query is finished
            return got, True
        if reply is None:
            return got, False
        got.append(reply)


def wait_for_world(
    session: zenoh.Session, keys: Keys, timeout_s: float, stopped: Callable[[], bool]
) -> bool:
    """Whether the world's liveliness token shows up within `timeout_s` (or until `stopped`)."""
    deadline = time.monotonic() + timeout_s
    while not stopped():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        try:
            for reply in session.liveliness().get(keys.alive("world"), timeout=min(0.5, left)):
                if reply.ok is not None:
                    return True
        except zenoh.ZError:
            pass
        time.sleep(min(0.1, max(0.0, deadline - time.monotonic())))
    return False


def run_ipc2(
    robot: Robot,
    *,
    scan_mode: str = "auto",
    world_timeout_s: float = 10.0,
    duration_s: float | None = None,
    out: IO[str] | None = None,
) -> dict[str, Any]:
    """Run IPC-2 until SIGINT/SIGTERM (or `duration_s`); return its final statistics.

    Raises WorldUnreachable (exit code 3) when the world is not seen within `world_timeout_s`.
    """
    stream = out or sys.stdout

    def say(text: str) -> None:
        print(f"[ipc2] {text}", file=stream, flush=True)

    keys = Keys.of(robot.network)
    stopping = [False]  # a plain flag: a signal handler must take no lock (Scheduler.stop)
    sched_box: list[Scheduler] = []

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        stopping[0] = True
        for s in sched_box:
            s.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    say(try_realtime(REALTIME_PRIORITY))
    session = open_session(robot.network, "ipc2")
    closers: list[Any] = []
    try:
        say(f"waiting up to {world_timeout_s:g} s for the world on {robot.network.world}")
        if not wait_for_world(session, keys, world_timeout_s, lambda: stopping[0]):
            if stopping[0]:
                say("stopped before the world appeared")
                return {"stopped": True}
            raise WorldUnreachable(
                f"the world (liveliness {keys.alive('world')}) was not reachable within "
                f"{world_timeout_s:g} s on {robot.network.world}; is `omnilab sim` running "
                "with the same network settings?"
            )
        clock = WallClock(spin_s=0.0)
        sched = Scheduler(
            clock, robot.rates.servo_period_s, sparse=True, phase_s=robot.rates.ipc2_phase_s
        )
        sched_box.append(sched)
        if stopping[0]:
            sched.stop()
        wire = ZenohWire(session, keys, "ipc2")  # declares the liveliness token alive/ipc2
        closers.append(wire)
        pinger = ZenohPinger(
            session,
            keys,
            timeout_s=max(0.05, 2 * robot.sonar.listen_window_s),
            post=lambda send: sched.offload.post("ping", send),
        )
        closers.append(pinger)
        core, endpoint = build_ipc2(robot, sched, clock, wire, pinger, scan_mode=scan_mode)
        link = LinkControl(session, keys, endpoint)
        closers.append(link)
        endpoint.on_state_change = lambda state, reason: say(f"link {state}: {reason}")
        status_pub = session.declare_publisher(keys.ipc2_status)
        closers.append(status_pub)

        def status_task(tick: Tick) -> None:
            data = core_status(tick.t)  # in the tick: one consistent state; the rest off it
            counters = sched.stats.counters()
            sched.offload.post("status", lambda: send_status(data, counters))

        def send_status(data: dict[str, Any], counters: dict[str, Any]) -> Iterator[None]:
            # In stages, each in a gap between ticks (omnilab.runtime.Offload).
            with_scheduler(data, counters)
            yield
            link.send(data["link"])
            yield
            status_pub.put(json.dumps(data).encode())

        def core_status(t: float) -> dict[str, Any]:
            data = core.status(t)
            data["world"] = pinger.counters()
            data["link"] = link.snapshot()
            return data

        def with_scheduler(
            data: dict[str, Any], counters: dict[str, Any] | None = None
        ) -> dict[str, Any]:
            # percentiles of the last ticks: the same a few ticks later; the tick's counts
            data["scheduler"] = sched.summary(counters)
            return data

        def status(t: float) -> dict[str, Any]:
            return with_scheduler(core_status(t))

        sched.add_periodic("status", STATUS_PERIOD_S, status_task, priority=20, offset_ticks=1)
        say(
            f"robot '{robot.name}' id {robot.network.robot_id} on {robot.network.ipc2}: "
            f"{core.n} transducers, groups {[list(g) for g in core.schedule.groups]}, "
            f"window {core.schedule.listen_window_s * 1e3:.2f} ms, scans per {core.scan_mode}"
        )
        sched.run(
            duration_s=duration_s,
            realtime_priority=REALTIME_PRIORITY,
            offload_thread=True,
            trace_as="ipc2",
        )
        final = status(clock.now())
        say(
            "stopped: "
            + json.dumps(
                {
                    "stats": final["stats"],
                    "rate_hz": final["rate_hz"],
                    "world": final["world"],
                    "scheduler": final["scheduler"],
                }
            )
        )
        return final
    finally:
        close_all(closers, session)
        for s, handler in old.items():
            signal.signal(s, handler)
