"""The whole line in memory on the virtual clock: pacing, queueing, reliability, state, faults."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from link.endpoint import SerialEndpoint
from link.faults import parse_link_faults
from link.frames import AckStatus, Message, SensorCtrl, SonarScan
from link.line import MemoryWire, memory_line
from omnilab.robot import load_robot
from omnilab.runtime import Scheduler, Tick, VirtualClock

SCAN_BYTES = 41  # encoded SONAR_SCAN of 8 sensors: 4 header + 33 payload + 2 CRC, +1 COBS, +1 0x00


@dataclass
class Pair:
    clock: VirtualClock
    sched: Scheduler
    ipc1: SerialEndpoint
    ipc2: SerialEndpoint
    scans: list[SonarScan] = field(default_factory=list)
    scan_times: list[float] = field(default_factory=list)
    applied: list[int] = field(default_factory=list)

    def scan(self, i: int) -> SonarScan:
        return SonarScan(i, int(self.clock.now() * 1e6), (400 + i % 50,) * 8, 0xFF, 0xFF)


def make_pair(
    overrides: list[str] | None = None,
    *,
    seed: int = 1,
    tick_s: float = 0.001,
    sparse: bool = False,
) -> Pair:
    robot = load_robot(None, overrides or [])
    clock = VirtualClock()
    sched = Scheduler(clock, tick_s, sparse=sparse)
    a, b = memory_line()
    pair = Pair(
        clock,
        sched,
        SerialEndpoint(robot, "ipc1", a, clock, sched, seed=seed, name="l1"),
        SerialEndpoint(robot, "ipc2", b, clock, sched, seed=seed + 1, name="l2"),
    )

    def got(m: Message) -> None:
        if isinstance(m, SonarScan):
            pair.scans.append(m)
            pair.scan_times.append(clock.now())

    def apply(c: SensorCtrl) -> int:
        pair.applied.append(c.cmd_id)
        return AckStatus.OK

    pair.ipc1.on_message = got
    pair.ipc2.on_command = apply
    return pair


def with_scans(pair: Pair, period_s: float = 0.02) -> None:
    count = [0]

    def task(t: Tick) -> None:
        count[0] += 1
        pair.ipc2.send(pair.scan(count[0]))

    pair.sched.add_periodic("scans", period_s, task, priority=20)


def test_scan_frame_size_is_the_documented_one() -> None:
    p = make_pair()
    p.ipc2.send(p.scan(1))
    assert p.ipc2.tx.queued_bytes == SCAN_BYTES


@pytest.mark.parametrize("baud", [9600, 19200, 115200])
def test_pacing_gives_the_wire_time_of_8n1(baud: int) -> None:
    """A burst of frames takes bytes * 10 / baud to cross the line (8N1: 10 bits a byte)."""
    p = make_pair(
        [
            f"serial.baud={baud}",
            "serial.tx_queue_bytes=100000",
            "serial.heartbeat_period_s=10",
            "serial.max_age_s=60",
        ]
    )
    n = 100
    for i in range(1, n + 1):
        p.ipc2.send(p.scan(i))
    p.sched.run(until=lambda: len(p.scans) == n, max_ticks=20_000)
    assert [s.scan_id for s in p.scans] == list(range(1, n + 1))
    # The scans were queued before the t = 0 heartbeat, so they are the first n * 41 bytes.
    wire_s = n * SCAN_BYTES * 10 / baud
    assert abs(p.scan_times[-1] - wire_s) / wire_s < 0.05


def test_a_fault_profile_can_change_the_baud_rate() -> None:
    p = make_pair(
        ["serial.tx_queue_bytes=100000", "serial.heartbeat_period_s=10", "serial.max_age_s=60"]
    )
    p.ipc2.set_faults(parse_link_faults("up:baud=9600"))
    p.sched.run(max_ticks=1)  # the profile is taken at a tick
    t0 = p.clock.now()
    for i in range(1, 41):
        p.ipc2.send(p.scan(i))
    p.sched.run(until=lambda: len(p.scans) == 40, max_ticks=20_000)
    expected_s = 40 * SCAN_BYTES * 10 / 9600
    assert abs((p.scan_times[-1] - t0) - expected_s) / expected_s < 0.05


def test_an_overfull_queue_drops_the_oldest_and_counts_it() -> None:
    p = make_pair(["serial.tx_queue_bytes=1024", "serial.heartbeat_period_s=10"])
    for i in range(1, 101):
        p.ipc2.send(p.scan(i))
    p.sched.run(duration_s=0.5)
    ids = [s.scan_id for s in p.scans]
    assert ids and ids == list(range(101 - len(ids), 101))  # the newest survive, in order
    assert len(ids) <= 1024 // SCAN_BYTES
    assert p.ipc2.stats.queue_drops >= 100 - len(ids)


def test_commands_arrive_exactly_once_under_30_percent_loss() -> None:
    """30 % of chunks lost each way; with a 10 ms tick a chunk carries whole frames (115 bytes a
    tick at 115200), so a command and its ACK both pass with p ~ 0.7^2 = 0.49; 16 tries leave a
    command unconfirmed with p ~ 0.51^16 = 2e-5."""
    p = make_pair(["serial.max_retries=15", "serial.chunk_bytes=256"], tick_s=0.01)
    p.ipc1.set_faults(parse_link_faults("drop=0.3"))
    p.ipc2.set_faults(parse_link_faults("drop=0.3"))
    results: dict[int, list[tuple[bool, str]]] = {}
    sent: list[int] = []

    def commander(t: Tick) -> None:
        if len(sent) < 50:
            i = len(sent)

            def done(ok: bool, why: str) -> None:
                results.setdefault(i, []).append((ok, why))

            sent.append(p.ipc1.send_reliable(SensorCtrl(0xFF, 20), done))

    p.sched.add_periodic("cmd", 0.05, commander, priority=20)
    p.sched.run(until=lambda: len(results) == 50 and p.ipc1.pending_commands == 0, max_ticks=5000)
    assert all(r == [(True, "ok")] for r in results.values()) and len(results) == 50
    assert sorted(p.applied) == sorted(sent) and len(set(sent)) == 50  # each applied once
    assert p.ipc1.stats.retransmits > 0 and p.ipc2.stats.commands_duplicate > 0


def test_a_command_nobody_acknowledges_is_reported_failed() -> None:
    p = make_pair(["serial.max_retries=3"])
    p.ipc1.set_faults(parse_link_faults("down:drop=1"))
    done: list[tuple[bool, str]] = []
    p.sched.run(max_ticks=1)
    p.ipc1.send_reliable(SensorCtrl(0x0F), lambda ok, why: done.append((ok, why)))
    p.sched.run(duration_s=2.0)
    assert done == [(False, "no ACK after 4 tries")]
    assert p.applied == [] and p.ipc1.stats.commands_failed == 1


def test_link_goes_down_on_a_cut_and_comes_back() -> None:
    p = make_pair()
    with_scans(p, 0.02)
    p.sched.run(duration_s=1.0)
    assert p.ipc1.state == "up"
    p.ipc2.set_faults(parse_link_faults("up:cut=1s@0.5s"))
    p.sched.run(duration_s=3.0)
    cut_start, cut_end = 1.5, 2.5  # the profile is taken at t = 1.0 s
    down = [t for t, s, _ in p.ipc1.stats.transitions if s == "down"]
    back = [t for t, s, _ in p.ipc1.stats.transitions if s != "down" and t > down[0]]
    timeout = p.ipc1.serial.down_timeout_s
    # The last frame before the cut left at most one scan period (plus its wire time) earlier.
    assert cut_start + timeout - 0.025 <= down[0] <= cut_start + timeout + 0.002
    assert cut_end <= back[0] <= cut_end + 0.03
    assert p.ipc1.state != "down"
    assert p.ipc2.state == "up"  # the other direction was never cut


def test_peer_liveliness_gone_is_down_at_once() -> None:
    p = make_pair()
    with_scans(p)
    p.sched.run(duration_s=0.5)
    p.ipc2.wire.close()  # the memory wire tells the peer, as a liveliness token would
    p.sched.run(max_ticks=2)
    assert p.ipc1.state == "down" and "liveliness" in p.ipc1.stats.state_reason


def test_heartbeats_after_the_peers_token_went_bring_the_line_back() -> None:
    # Zenoh says the peer's token went (a departure that came late, out of order with the
    # new transport's arrival) while the peer keeps sending: down at once, as above; its next
    # heartbeat more than a period (0.1 s) later proves it is there, so the line is up again
    # within two periods and a bit, never held down while the peer talks.
    p = make_pair()
    with_scans(p)
    p.sched.run(duration_s=0.5)
    p.ipc1.wire.peer_alive = False  # only IPC-1's wire hears of it; IPC-2 sends on
    p.ipc1.wire.departures += 1
    p.sched.run(max_ticks=2)
    assert p.ipc1.state == "down" and "liveliness" in p.ipc1.stats.state_reason
    gone_t = p.clock.now()
    p.sched.run(duration_s=0.25)
    back = [t for t, s, _ in p.ipc1.stats.transitions if s == "up" and t > gone_t]
    hb = p.ipc1.serial.heartbeat_period_s
    assert back and back[0] - gone_t <= 2 * hb + 0.01, p.ipc1.stats.transitions
    # Then the peer really goes (a departure of its own, not the one seen before): down at
    # once again, not only after the down timeout, and it stays so.
    p.ipc2.wire.close()
    p.sched.run(max_ticks=2)
    assert p.ipc1.state == "down" and "liveliness" in p.ipc1.stats.state_reason
    p.sched.run(duration_s=1.0)
    assert p.ipc1.state == "down"


class PolledWire:
    """IPC-1's end as a polled wire (as ZenohWire(polled=True)): the chunks the memory line
    brings wait here until the tick polls; each poll notes the time of the tick it ran in."""

    def __init__(self, inner: MemoryWire, clock: VirtualClock) -> None:
        self.inner, self.clock = inner, clock
        self.polled = True
        self.waiting: list[bytes] = []
        self.delivered_at: list[float] = []  # the times of the polls that handed chunks on
        self._irq: Callable[[bytes], None] | None = None
        inner.set_receiver(lambda chunk: self.waiting.append(chunk))

    @property
    def peer_alive(self) -> bool | None:
        return self.inner.peer_alive

    @property
    def departures(self) -> int:
        return self.inner.departures

    def send(self, data: bytes) -> None:
        self.inner.send(data)

    def set_receiver(self, irq: Callable[[bytes], None]) -> None:
        self._irq = irq

    def poll(self) -> None:
        if self.waiting and self._irq is not None:
            self.delivered_at.append(self.clock.now())
            chunks, self.waiting = self.waiting, []
            for chunk in chunks:
                self._irq(chunk)

    def close(self) -> None:
        self.inner.close()


def test_a_polled_wire_hands_each_scan_on_in_the_tick_that_polled_it() -> None:
    # The poll task runs first at the receive's priority, so the receive task drains what
    # the poll handed over in the same tick: every scan reaches IPC-1's handler at the time
    # of a poll that delivered chunks (a receive before the poll would hand it on a tick later,
    # when that poll has nothing). 1 s of scans every 20 ms: about 50 of them.
    robot = load_robot()
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    a, b = memory_line()
    wire = PolledWire(a, clock)
    ipc1 = SerialEndpoint(robot, "ipc1", wire, clock, sched, seed=1, name="l1")
    ipc2 = SerialEndpoint(robot, "ipc2", b, clock, sched, seed=2, name="l2")
    got: list[float] = []
    ipc1.on_message = lambda m: got.append(clock.now()) if isinstance(m, SonarScan) else None
    count = [0]

    def scans(_tick: Tick) -> None:
        count[0] += 1
        ipc2.send(SonarScan(count[0], int(clock.now() * 1e6), (500,) * 8, 0xFF, 0xFF))

    sched.add_periodic("scans", 0.02, scans, priority=20)
    sched.run(duration_s=1.0)
    assert len(got) >= 45
    assert set(got) <= set(wire.delivered_at)
    with pytest.raises(ValueError, match="dense"):  # a sparse host takes the callback
        SerialEndpoint(robot, "ipc1", wire, clock, Scheduler(clock, 0.001, sparse=True))


def test_duplicates_and_reordering_are_counted_and_never_handed_on() -> None:
    p = make_pair(["serial.chunk_bytes=256"], tick_s=0.01)
    with_scans(p, 0.01)
    p.ipc2.set_faults(parse_link_faults("up:dup=0.2,reorder=0.2"))
    p.sched.run(duration_s=5.0)
    ids = [s.scan_id for s in p.scans]
    assert ids == sorted(set(ids))  # strictly increasing: no duplicate, no old scan after a new
    st = p.ipc1.stats
    assert st.duplicates > 0 and st.reordered > 0 and len(ids) > 300


def test_delayed_scans_are_stale() -> None:
    p = make_pair()
    with_scans(p)
    p.ipc2.set_faults(parse_link_faults("up:delay=600ms"))  # older than serial.max_age_s = 0.5 s
    p.sched.run(duration_s=2.0)
    late = [t for s, t in zip(p.scans, p.scan_times, strict=True) if t > 0.7]
    assert late == [] and p.ipc1.stats.stale > 50
    assert p.ipc1.state != "down"  # frames still arrive: the line is up, the data is old


def _faulty_run(seed: int) -> tuple[list[SonarScan], dict[str, object], dict[str, object]]:
    p = make_pair(seed=seed)
    with_scans(p)
    faults = "ber=1e-3,drop=0.05,dup=0.01,reorder=0.01,garbage=0.01,delay=3ms,jitter=2ms"
    p.ipc1.set_faults(parse_link_faults(faults))
    p.ipc2.set_faults(parse_link_faults(faults))
    p.sched.run(duration_s=3.0)
    return p.scans, p.ipc1.stats.to_dict(), p.ipc2.stats.to_dict()


def test_a_virtual_run_is_reproducible_bit_for_bit() -> None:
    a, b, c = _faulty_run(5), _faulty_run(5), _faulty_run(6)
    assert a == b
    assert a != c
    assert a[1]["crc_errors"] and a[1]["gaps"]  # the faults did something


@pytest.mark.parametrize("profile", ["", "cut=0.5s@0.6s", "drop=0.2,ber=1e-4"])
def test_a_sparse_schedule_delivers_exactly_what_a_dense_one_does(profile: str) -> None:
    """IPC-2 wakes only for work (runtime `sparse`): the same scans must arrive at the same
    times, and the link must change state at the same moments, as on a tick every 1 ms."""

    def run(sparse: bool) -> tuple[list[SonarScan], list[float], list[tuple[float, str, str]]]:
        pair = make_pair(sparse=sparse)
        if profile:
            faults = parse_link_faults(profile)
            pair.ipc1.set_faults(faults)
            pair.ipc2.set_faults(faults)
        with_scans(pair, 0.03)
        pair.sched.run(duration_s=2.0)
        return pair.scans, pair.scan_times, list(pair.ipc1.stats.transitions)

    dense, sparse = run(False), run(True)
    assert len(dense[0]) >= 10  # 66 scans sent in 2 s; the faults lose some, drop=0.2 most
    assert sparse == dense
