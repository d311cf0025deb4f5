"""One end of the serial line, as a host (IPC-1 or IPC-2) uses it.

    ep = SerialEndpoint(robot, role="ipc1", wire=wire, clock=clock, scheduler=sched)
    ep.on_message = handle          # every valid SONAR_SCAN / HEARTBEAT, on the scheduler thread
    ep.on_command = apply_ctrl      # (IPC-2) SENSOR_CTRL -> AckStatus; each cmd_id applied once
    ep.send(SonarScan(...))         # best effort, paced at the baud rate
    ep.send_reliable(SensorCtrl(...), on_done=lambda ok, reason: ...)   # ACKed or reported failed
    ep.state, ep.stats.to_dict()    # "up" | "degraded" | "down"; every counter of the line

The constructor registers three tasks on the host's scheduler: the receive task (an event task
whose flag the wire's receive interrupt sets; it drains the ring, deframes, validates and hands
on), the transmit task (every tick: pacing, delayed chunks, retransmissions, link state) and the
heartbeat task (every `serial.heartbeat_period_s`). Call `send`, `send_reliable` and read
`stats` from the scheduler thread (a host's own tasks); `set_faults` is safe from any thread.

Faults are injected by the sender into what it puts on the wire: an endpoint applies its own TX
direction's profile (IPC-2: `up`, IPC-1: `down`), so `LinkFaults` sent to both hosts breaks each
direction exactly once.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from link.faults import LinkFaults
from link.frames import (
    NO_ECHO_MM,
    Ack,
    AckStatus,
    Deframer,
    Frame,
    Heartbeat,
    Message,
    SensorCtrl,
    SonarScan,
    encode_frame,
)
from link.line import RxRing, Transmitter, Wire
from omnilab.robot import Robot
from omnilab.runtime import Clock, Scheduler, Tick

ROLES = {"ipc1": ("down", "up", "ipc2"), "ipc2": ("up", "down", "ipc1")}  # tx dir, rx dir, peer
# A sparse scheduler runs the tx task at least this often [s], so that what other threads change
# (the peer's liveliness, a new fault profile) takes effect within it.
HOUSEKEEPING_S = 0.02
NO_ECHO_DELAY = 0xFFFFFFFF  # Heartbeat.echo_delay_us when no peer heartbeat was received yet
DoneFn = Callable[[bool, str], None]


class SeqTracker:
    """Classifies incoming sequence numbers (mod 2**16): new, gap, duplicate or late.

    A run of `resync_after` late frames in a row means the peer restarted its counter: the
    tracker follows it instead of dropping everything as old.
    """

    def __init__(self, window: int = 1024, resync_after: int = 8):
        self.last: int | None = None
        self._seen: set[int] = set()
        self._order: deque[int] = deque()
        self.window = window
        self.resync_after = resync_after
        self._late_run = 0

    def reset(self) -> None:
        self.last = None
        self._seen.clear()
        self._order.clear()
        self._late_run = 0

    def _remember(self, seq: int) -> None:
        self._seen.add(seq)
        self._order.append(seq)
        if len(self._order) > self.window:
            self._seen.discard(self._order.popleft())

    def classify(self, seq: int) -> tuple[str, int]:
        """("new", frames missed before it) | ("dup", 0) | ("late", 0)."""
        if self.last is None:
            self.last = seq
            self._remember(seq)
            return "new", 0
        d = (seq - self.last) & 0xFFFF
        if d == 0 or (d >= 0x8000 and seq in self._seen):
            return "dup", 0
        if d < 0x8000:
            self.last = seq
            self._late_run = 0
            self._remember(seq)
            return "new", d - 1
        self._late_run += 1
        self._remember(seq)
        if self._late_run >= self.resync_after:
            self.last = seq
            self._late_run = 0
        return "late", 0


@dataclass
class LinkStats:
    """Everything counted about one end of the line (what `ipc1/status` and the TUI show)."""

    role: str = ""
    state: str = "down"
    state_since_s: float = 0.0
    state_reason: str = "no frame yet"
    bytes_tx: int = 0  # bytes that left this end's UART
    bytes_rx: int = 0
    frames_tx: int = 0
    frames_good: int = 0  # CRC and layout correct
    crc_errors: int = 0
    framing_errors: int = 0  # bad COBS, bad length, garbage longer than any frame
    payload_errors: int = 0  # CRC correct but not a legal message
    resyncs: int = 0
    gaps: int = 0  # times the sequence jumped forward
    lost_frames: int = 0  # frames missing in those jumps
    duplicates: int = 0
    reordered: int = 0  # frames arriving after a newer one
    stale: int = 0  # scans older than serial.max_age_s, or not newer than the last one
    invalid: int = 0  # values out of range for this robot
    queue_drops: int = 0  # frames dropped by the full TX queue
    queue_drop_bytes: int = 0
    ring_overflows: int = 0
    heartbeats_rx: int = 0
    heartbeat_age_s: float | None = None
    last_rx_age_s: float | None = None
    rtt_s: float | None = None
    clock_offset_s: float = 0.0  # peer clock minus ours, from the heartbeat exchange
    commands_sent: int = 0
    retransmits: int = 0
    commands_acked: int = 0
    commands_failed: int = 0
    commands_applied: int = 0
    commands_duplicate: int = 0
    peer_counters: dict[str, int] = field(default_factory=dict)
    # Frames the peer says it sent (its last heartbeat) that are neither here (distinct, good)
    # nor counted lost (a gap in the sequence, which a rejected frame also leaves; across a down
    # line, the peer's count itself): 0 while the bookkeeping holds, since the peer's boot or
    # our first heartbeat of it. None: no heartbeat yet.
    frames_unaccounted: int | None = None
    faults: dict[str, int] = field(default_factory=dict)
    profile: str = ""
    baud: int = 0
    transitions: list[tuple[float, str, str]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["transitions"] = [list(t) for t in self.transitions]
        out["peer_counters"] = dict(self.peer_counters)
        out["faults"] = dict(self.faults)
        return out


@dataclass
class _Pending:
    cmd: SensorCtrl
    on_done: DoneFn | None
    tries: int
    deadline: float


class SerialEndpoint:
    """One end of the serial line on a host's scheduler (see the module docstring)."""

    def __init__(
        self,
        robot: Robot,
        role: str,
        wire: Wire,
        clock: Clock,
        scheduler: Scheduler,
        *,
        seed: int | None = None,
        priority: int = 5,
        degraded_window_s: float = 1.0,
        name: str = "link",
    ):
        if role not in ROLES:
            raise ValueError(f"role must be 'ipc1' or 'ipc2', got {role!r}")
        self.robot = robot
        self.serial = robot.serial
        self.role = role
        self.tx_direction, self.rx_direction, self.peer = ROLES[role]
        self.wire = wire
        self.clock = clock
        self.degraded_window_s = degraded_window_s
        self.on_message: Callable[[Message], None] | None = None
        self.on_command: Callable[[SensorCtrl], int] | None = None
        self.on_state_change: Callable[[str, str], None] | None = None
        self.faults = LinkFaults()
        self._pending_faults: LinkFaults | None = None

        rng = np.random.default_rng(seed)
        self._boot = int(rng.integers(1, 1 << 16))  # distinguishes this run's command ids
        tx_seed = int(rng.integers(0, 2**63 - 1))
        self._cmd_counter = 0
        self._seq = 0
        self.tx = Transmitter(
            baud=self.serial.baud,
            queue_bytes=self.serial.tx_queue_bytes,
            chunk_bytes=self.serial.chunk_bytes,
            send=wire.send,
            seed=tx_seed,
        )
        self.ring = RxRing()
        self.deframer = Deframer()
        self.seq_rx = SeqTracker()
        self._s = LinkStats(role=role, baud=self.serial.baud)
        self._pending: dict[int, _Pending] = {}
        self._applied: dict[int, int] = {}  # cmd_id -> status, for duplicate suppression
        self._applied_order: deque[int] = deque()
        self._last_valid_t: float | None = None
        self._last_error_t: float | None = None
        self._last_hb_t: float | None = None
        self._token_gone_t: float | None = None  # when a tick first saw the peer's token gone
        self._departures_seen = 0  # the wire's departures counted by then
        self._peer_hb: tuple[int, float] | None = None  # (peer t_us, our receive time)
        self._tx_baseline: int | None = None  # the peer's count before the frames we counted
        self._peer_tx_last = 0  # its count in its last heartbeat
        self._seq_reset = False  # the sequence was restarted (line down) since that heartbeat
        self._last_scan_id: int | None = None
        self._offset_known = False
        self._errors_seen = 0
        self._tx_ran_t = -math.inf  # when the tx task last ran (sparse schedules' housekeeping)

        n_sensors = len(robot.sonar.transducer)
        self._n_sensors = n_sensors
        self._max_range_mm = round(robot.sonar.max_range_m * 1000)

        if wire.polled and scheduler.sparse:
            raise ValueError(
                f"{name}: a polled wire needs a dense schedule (it is polled every tick); "
                "a sparse host takes the wire's callback, which wakes it"
            )
        if wire.polled:  # the wire's interrupt runs here, first in the receive's priority
            scheduler.add_periodic(
                f"{name}-poll", scheduler.tick_s, lambda _tick: wire.poll(), priority=priority
            )
        self.flag = scheduler.add_event(f"{name}-rx", self._rx_task, priority=priority)
        ring, flag = self.ring, self.flag

        def irq(data: bytes) -> None:  # the receive interrupt: append, flag, nothing else
            ring.push(data)
            flag.set()

        wire.set_receiver(irq)
        scheduler.add_periodic(
            f"{name}-tx",
            scheduler.tick_s,
            self._tx_task,
            priority=priority + 1,
            next_due=self._tx_next_due,
        )
        scheduler.add_periodic(
            f"{name}-heartbeat",
            self.serial.heartbeat_period_s,
            self._heartbeat_task,
            priority=priority + 2,
        )

    # -- public API ---------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """ "up", "degraded" or "down"."""
        return self._s.state

    @property
    def stats(self) -> LinkStats:
        """A snapshot of the counters, with ages computed now."""
        now = self.clock.now()
        s = self._s
        snap = LinkStats(**{f.name: getattr(s, f.name) for f in fields(s)})
        snap.transitions = list(s.transitions)
        snap.peer_counters = dict(s.peer_counters)
        snap.bytes_tx = self.tx.bytes_sent
        snap.queue_drops = self.tx.queue_drops
        snap.queue_drop_bytes = self.tx.queue_drop_bytes
        snap.ring_overflows = self.ring.overflows
        d = self.deframer
        snap.bytes_rx = d.bytes_in
        snap.crc_errors, snap.framing_errors = d.crc_errors, d.framing_errors
        snap.payload_errors, snap.resyncs = d.payload_errors, d.resyncs
        snap.heartbeat_age_s = None if self._last_hb_t is None else now - self._last_hb_t
        snap.last_rx_age_s = None if self._last_valid_t is None else now - self._last_valid_t
        snap.faults = self.tx.injector.counters.to_dict()
        snap.profile = self.faults.text()
        snap.baud = self.tx.baud
        return snap

    def send(self, message: Message) -> int:
        """Queue `message` for the line (best effort). Returns its frame sequence number."""
        seq = self._seq
        self._seq = (seq + 1) & 0xFFFF
        self.tx.write(encode_frame(message, seq), self.clock.now())
        self._s.frames_tx += 1
        return seq

    def send_reliable(self, cmd: SensorCtrl, on_done: DoneFn | None = None) -> int:
        """Send a command until ACKed, at most 1 + serial.max_retries times; returns its cmd_id.

        `on_done(ok, reason)` is called exactly once, on the scheduler thread: (True, "ok") when
        applied, (False, reason) when the peer refused it or no ACK came after the last try (the
        command may then still have been applied; it is never applied twice).
        """
        self._cmd_counter = (self._cmd_counter % 0xFFFF) + 1
        cmd_id = (self._boot << 16) | self._cmd_counter
        cmd = SensorCtrl(
            cmd.enable_mask,
            cmd.period_ms,
            cmd.firing_groups,
            cmd.gate_mm,
            cmd.max_misses,
            cmd.median_window,
            cmd_id,
        )
        self._s.commands_sent += 1
        self._pending[cmd_id] = _Pending(cmd, on_done, 1, self._retry_deadline(cmd))
        self.send(cmd)
        return cmd_id

    @property
    def pending_commands(self) -> int:
        return len(self._pending)

    def set_faults(self, faults: LinkFaults) -> None:
        """Take a new fault profile (from any thread); applied at the next tick."""
        self._pending_faults = faults

    def peer_time_to_local(self, t_us: int) -> float:
        """A peer timestamp [us] on our clock [s].

        Hosts on one machine (or one virtual clock) share the monotonic clock exactly; the
        heartbeat estimate of the offset is then only half the delay asymmetry of the line,
        noise that would hide a slow direction. So the estimate is used only when it is larger
        than `serial.max_age_s`, i.e. when the clocks really are different machines' clocks.
        """
        offset = self._s.clock_offset_s
        if abs(offset) <= self.serial.max_age_s:
            offset = 0.0
        return t_us * 1e-6 - offset

    # -- tasks --------------------------------------------------------------------------------
    def _rx_task(self, tick: Tick) -> None:
        data = self.ring.drain()
        if not data:
            return
        before = self.deframer.resyncs
        frames = self.deframer.feed(data)
        now = self.clock.now()
        if self.deframer.resyncs != before:
            self._last_error_t = now
        for frame in frames:
            self._handle(frame, now)
        self._update_state(now)  # a valid frame (or garbage) may change it: not only time

    def _tx_task(self, tick: Tick) -> None:
        now = self._tx_ran_t = self.clock.now()
        pending_faults = self._pending_faults
        if pending_faults is not None:
            self._pending_faults = None
            self.faults = pending_faults
            self.tx.set_profile(pending_faults.for_direction(self.tx_direction), now)
        self._retransmit(now)
        self._update_state(now)
        self.tx.tick(now)

    def _tx_next_due(self) -> float:
        """When the tx task next has work, for a sparse scheduler: bytes to pace (every tick), a
        delayed chunk, a retransmission, or the moment the link state would change; and at
        least every `HOUSEKEEPING_S`, for what other threads change (liveliness, fault profile).
        """
        if self._pending_faults is not None:
            return -math.inf
        now = self.clock.now()
        due = min(self.tx.next_due_s(), self._tx_ran_t + HOUSEKEEPING_S)
        for p in self._pending.values():
            due = min(due, p.deadline)  # one already past makes it due now
        if self._state_at(now)[0] != self._s.state:
            return -math.inf
        # Where the link state will change by time alone.
        for since, after in (
            (self._last_valid_t, self.serial.down_timeout_s),
            (self._last_error_t, self.degraded_window_s),
            (self._last_hb_t, 2 * self.serial.heartbeat_period_s),
        ):
            if since is not None and since + after >= now:
                due = min(due, since + after)
        return due

    def _heartbeat_task(self, tick: Tick) -> None:
        now = self.clock.now()
        s = self._s
        if self._peer_hb is None:
            echo_t, echo_delay = 0, NO_ECHO_DELAY
        else:
            echo_t = self._peer_hb[0]
            echo_delay = min(NO_ECHO_DELAY - 1, int((now - self._peer_hb[1]) * 1e6))
        self.send(
            Heartbeat(
                t_us=_us(now),
                echo_t_us=echo_t,
                echo_delay_us=echo_delay,
                tx_frames=s.frames_tx + 1,
                rx_good=s.frames_good,
                rx_crc_errors=self.deframer.crc_errors,
                rx_gaps=s.gaps,
            )
        )

    # -- receive ------------------------------------------------------------------------------
    def _handle(self, frame: Frame, now: float) -> None:
        s = self._s
        s.frames_good += 1
        self._last_valid_t = now
        kind, missed = self.seq_rx.classify(frame.seq)
        if kind == "dup":
            s.duplicates += 1
            self._last_error_t = now
            return
        if kind == "new" and missed:
            s.gaps += 1
            s.lost_frames += missed
            self._last_error_t = now
        msg = frame.message
        late = kind == "late"
        if late:
            s.reordered += 1
            self._last_error_t = now
        if isinstance(msg, SonarScan):
            if not late:
                self._on_scan(msg, now)
        elif isinstance(msg, Heartbeat):
            if not late:
                self._on_heartbeat(msg, now)
        elif isinstance(msg, SensorCtrl):
            self._on_ctrl(msg)
        else:
            self._on_ack(msg)

    def _on_scan(self, msg: SonarScan, now: float) -> None:
        s = self._s
        if len(msg.ranges_mm) != self._n_sensors or any(
            r != NO_ECHO_MM and r > self._max_range_mm * 1.2 and (msg.valid_mask >> i) & 1
            for i, r in enumerate(msg.ranges_mm)
        ):
            s.invalid += 1
            return
        age = now - self.peer_time_to_local(msg.t_us)
        newer = self._last_scan_id is None or (
            ((msg.scan_id - self._last_scan_id) & 0xFFFFFFFF) < (1 << 31)
            and msg.scan_id != self._last_scan_id
        )
        if age > self.serial.max_age_s or not newer:
            s.stale += 1
            return
        self._last_scan_id = msg.scan_id
        self._deliver(msg)

    def _account(self, hb: Heartbeat) -> None:
        """sent = distinct good + lost, at the instant of a heartbeat: every frame the peer sent
        before it has come (in order) or left a gap. A late frame was counted lost at its gap and
        good when it came; a duplicate is good twice. The first heartbeat of a peer (or of a
        peer that restarted: its count went back) sets the baseline."""
        s = self._s
        here = (s.frames_good - s.duplicates) + s.lost_frames - s.reordered
        base = self._tx_baseline
        if base is None or hb.tx_frames < self._peer_tx_last:
            base = self._tx_baseline = hb.tx_frames - here
        missing = hb.tx_frames - base - here
        if self._seq_reset and missing > 0:
            # Across a down line the sequence was restarted, so no gap showed the frames the
            # peer sent meanwhile: its count does. They are lost.
            s.lost_frames += missing
            missing = 0
        self._seq_reset = False
        self._peer_tx_last = hb.tx_frames
        s.frames_unaccounted = missing

    def _on_heartbeat(self, hb: Heartbeat, now: float) -> None:
        s = self._s
        s.heartbeats_rx += 1
        self._account(hb)
        self._last_hb_t = now
        self._peer_hb = (hb.t_us, now)
        s.peer_counters = {
            "tx_frames": hb.tx_frames,
            "rx_good": hb.rx_good,
            "rx_crc_errors": hb.rx_crc_errors,
            "rx_gaps": hb.rx_gaps,
        }
        if hb.echo_delay_us != NO_ECHO_DELAY:
            t1 = hb.echo_t_us * 1e-6  # our send time of the heartbeat the peer echoes
            t3 = hb.t_us * 1e-6  # peer send time of this one
            t2 = t3 - hb.echo_delay_us * 1e-6  # peer receive time of ours
            rtt = (now - t1) - (t3 - t2)
            if rtt >= 0:
                s.rtt_s = rtt
                s.clock_offset_s = ((t2 - t1) + (t3 - now)) / 2
                self._offset_known = True
        self._deliver(hb)

    def _on_ctrl(self, cmd: SensorCtrl) -> None:
        s = self._s
        status = self._applied.get(cmd.cmd_id)
        if status is not None:
            s.commands_duplicate += 1
        else:
            if self.on_command is None:
                status = AckStatus.UNSUPPORTED
            else:
                try:
                    status = int(self.on_command(cmd))
                except Exception:
                    status = AckStatus.REJECTED
            if status not in AckStatus._value2member_map_:
                status = AckStatus.REJECTED
            s.commands_applied += status == AckStatus.OK
            self._applied[cmd.cmd_id] = status
            self._applied_order.append(cmd.cmd_id)
            if len(self._applied_order) > 4096:
                self._applied.pop(self._applied_order.popleft(), None)
        self.send(Ack(cmd.cmd_id, status))

    def _on_ack(self, ack: Ack) -> None:
        p = self._pending.pop(ack.cmd_id, None)
        if p is None:
            return  # the ACK of a command already done (a retransmission's second ACK)
        ok = ack.status == AckStatus.OK
        if ok:
            self._s.commands_acked += 1
        else:
            self._s.commands_failed += 1
        if p.on_done is not None:
            p.on_done(ok, "ok" if ok else f"refused: {AckStatus(ack.status).name}")

    def _deliver(self, msg: Message) -> None:
        if self.on_message is not None:
            self.on_message(msg)

    # -- reliability and state ----------------------------------------------------------------
    def _retry_deadline(self, cmd: SensorCtrl) -> float:
        # Count from when the frame will have left the queue, not from now.
        return self.clock.now() + self.tx.queue_time_s() + self.serial.retransmit_timeout_s

    def _retransmit(self, now: float) -> None:
        if not self._pending:
            return
        tries_max = 1 + self.serial.max_retries
        for cmd_id, p in list(self._pending.items()):
            if now < p.deadline:
                continue
            if p.tries >= tries_max:
                del self._pending[cmd_id]
                self._s.commands_failed += 1
                if p.on_done is not None:
                    p.on_done(False, f"no ACK after {p.tries} tries")
                continue
            p.tries += 1
            self._s.retransmits += 1
            p.deadline = self._retry_deadline(p.cmd)
            self.send(p.cmd)

    def _state_at(self, now: float) -> tuple[str, str]:
        """The link state and its reason at `now`, from what has been received."""
        timeout = self.serial.down_timeout_s
        if self.wire.peer_alive is False:
            # The token's departure is Zenoh's word on the peer, its heartbeats the peer's own:
            # a heartbeat more than a period after the token went (not one in flight as the
            # peer closed) proves it is there, so a departure that arrived late or out of order
            # (an old transport closing after its successor opened) cannot hold the line down
            # while the peer talks.
            gone, hb = self._token_gone_t, self._last_hb_t
            fresh = self.wire.departures != self._departures_seen  # not noted by a tick yet
            if fresh or gone is None or hb is None or hb <= gone + self.serial.heartbeat_period_s:
                return "down", f"{self.peer} liveliness token gone"
        if self._last_valid_t is None:
            return "down", "no valid frame yet"
        if now - self._last_valid_t > timeout:
            return "down", f"no valid frame for {timeout:g} s"
        if self._last_error_t is not None and now - self._last_error_t < self.degraded_window_s:
            return "degraded", "errors in the last second"
        if (
            self._last_hb_t is not None
            and now - self._last_hb_t > 2 * self.serial.heartbeat_period_s
        ):
            return "degraded", "heartbeats late"
        return "up", "ok"

    def _update_state(self, now: float) -> None:
        s = self._s
        wire = self.wire
        if wire.peer_alive is False:
            # A departure not seen before (also one after heartbeats overrode an older one):
            # the line is down from now until the peer's heartbeats prove it there again.
            if self._token_gone_t is None or wire.departures != self._departures_seen:
                self._token_gone_t = now
                self._departures_seen = wire.departures
        else:
            self._token_gone_t = None
        state, reason = self._state_at(now)
        if state != s.state:
            s.state, s.state_since_s, s.state_reason = state, now, reason
            s.transitions.append((now, state, reason))
            del s.transitions[:-32]
            if state == "down":
                # The peer may restart: accept its new sequence and scan numbering afresh.
                self.seq_rx.reset()
                self._seq_reset = True
                self._last_scan_id = None
                self._last_hb_t = None
            if self.on_state_change is not None:
                self.on_state_change(state, reason)


def _us(t_s: float) -> int:
    return max(0, round(t_s * 1e6))
