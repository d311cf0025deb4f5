"""IPC-2's core in one process on the virtual clock: echoes -> scans, late replies, SENSOR_CTRL
from an IPC-1 endpoint over the in-memory serial line (ACKed, applied, sensors stop firing)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from ipc2_sonar.core import DirectPinger, Echoes, SonarCore, resolve_scan_mode, scan_wire_s
from link.endpoint import SerialEndpoint
from link.frames import NO_ECHO_MM, AckStatus, Message, SensorCtrl, SonarScan
from link.line import memory_line
from omnilab.robot import Robot
from omnilab.runtime import Scheduler, Tick, VirtualClock

C_M_S = 343.0


def echo_s(range_m: float) -> float:
    return 2.0 * range_m / C_M_S


def wall_at(ranges: dict[int, float]) -> DirectPinger:
    """A world where sensor i hears a reflector at ranges[i] (noise-free); others hear nothing."""
    return DirectPinger(lambda s, t: echo_s(ranges[s]) if s in ranges else None)


def run_core(core: SonarCore, seconds: float) -> Scheduler:
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    sched.add_periodic("sonar", 0.001, lambda tick: core.tick(tick.t), priority=10)
    sched.run(duration_s=seconds)
    return sched


def test_echo_times_become_filtered_ranges_in_scans(robot: Robot) -> None:
    scans: list[SonarScan] = []
    core = SonarCore(robot, wall_at({0: 2.0, 4: 1.25}), scans.append, scan_mode="group")
    run_core(core, 1.0)
    # one scan per group: a group every 30 ms on a 1 ms tick (29.155 ms window) -> 33 in 1 s
    assert len(scans) == 33
    last = scans[-1]
    assert last.ranges_mm[0] == 2000 and last.ranges_mm[4] == 1250
    assert last.valid_mask == 0b0001_0001
    assert all(last.ranges_mm[i] == NO_ECHO_MM for i in (1, 2, 3, 5, 6, 7))
    # every group's scan names only the sensors of that group as fired
    assert {s.fired_mask for s in scans} == {0b0001_0001, 0b0100_0100, 0b0010_0010, 0b1000_1000}
    # ping to scan: the window closes at the first 1 ms tick after 29.155 ms
    assert core.stats.last_ping_to_scan_s == pytest.approx(0.030)


def test_one_scan_per_cycle_when_asked(robot: Robot) -> None:
    scans: list[SonarScan] = []
    core = SonarCore(robot, wall_at({2: 3.0}), scans.append, scan_mode="cycle")
    run_core(core, 1.0)
    assert len(scans) == 8  # a cycle of 4 groups x 30 ms: 8 complete cycles in 1 s
    assert all(s.fired_mask == 0xFF for s in scans)
    assert scans[-1].ranges_mm[2] == 3000


def test_auto_scan_mode_follows_the_baud_rate(robot: Robot) -> None:
    # 39 bytes x 10 bits: 3.4 ms at 115200 (< half the 29 ms window), 40.6 ms at 9600 (more)
    assert scan_wire_s(115200) == pytest.approx(390 / 115200)
    assert resolve_scan_mode("auto", robot) == "group"
    slow = replace(robot, serial=replace(robot.serial, baud=9600))
    assert resolve_scan_mode("auto", slow) == "cycle"


class LatePinger:
    """Replies only arrive after the window closed: each one must count as late, not as data."""

    def __init__(self) -> None:
        self.inner = wall_at({0: 1.0})
        self.held: list[tuple[int, tuple[int, ...], float]] = []

    def fire(self, ping_id: int, sensors: tuple[int, ...], t_s: float) -> None:
        # the reply of the previous ping arrives now, while this ping is awaited
        for pid, ss, _t in self.held:
            self.inner.slot.put(pid, {s: echo_s(1.0) for s in ss})
        self.held = [(ping_id, sensors, t_s)]
        self.inner.slot.expect(ping_id)

    def take(self, ping_id: int) -> Echoes | None:
        return self.inner.take(ping_id)


def test_a_late_reply_is_no_echo_never_a_stale_number(robot: Robot) -> None:
    scans: list[SonarScan] = []
    pinger = LatePinger()
    core = SonarCore(robot, pinger, scans.append, scan_mode="group")
    run_core(core, 0.5)
    assert scans and all(s.valid_mask == 0 for s in scans)
    # every closed window (one scan each, two sensors a group) had its reply missing
    assert core.stats.echoes == 0 and core.stats.missing == 2 * len(scans)
    assert pinger.inner.slot.late > 0


def test_an_echo_beyond_max_range_is_no_echo(robot: Robot) -> None:
    core = SonarCore(robot, wall_at({}), lambda s: None)
    assert core.echo_to_range_m(echo_s(2.0)) == pytest.approx(2.0)
    assert core.echo_to_range_m(echo_s(6.0)) is None  # beyond 5 m: after the window
    assert core.echo_to_range_m(echo_s(0.05)) == pytest.approx(0.15)  # ring-down: min range


def ipc_pair(
    robot: Robot, core_scan_mode: str = "group"
) -> tuple[Scheduler, SonarCore, SerialEndpoint, list[Message]]:
    """IPC-2 (core + endpoint) and IPC-1 (endpoint) on one virtual-clock scheduler."""
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    w2, w1 = memory_line()
    ep2 = SerialEndpoint(robot, "ipc2", w2, clock, sched, seed=2, name="ipc2-link")
    ep1 = SerialEndpoint(robot, "ipc1", w1, clock, sched, seed=1, name="ipc1-link")
    core = SonarCore(
        robot, wall_at({i: 1.0 + 0.25 * i for i in range(8)}), ep2.send, scan_mode=core_scan_mode
    )
    ep2.on_command = lambda cmd: core.handle_ctrl(cmd, clock.now())

    def sonar_task(tick: Tick) -> None:
        core.tick(tick.t)

    sched.add_periodic("sonar", 0.001, sonar_task, priority=20)
    received: list[Message] = []
    ep1.on_message = received.append
    return sched, core, ep1, received


def test_sensor_ctrl_over_the_line_turns_sensors_off_and_is_acked(robot: Robot) -> None:
    sched, core, ep1, received = ipc_pair(robot)
    sched.run(duration_s=0.5)
    scans = [m for m in received if isinstance(m, SonarScan)]
    assert scans and scans[-1].valid_mask == 0xFF
    done: list[tuple[bool, str]] = []
    ep1.send_reliable(
        SensorCtrl(enable_mask=0b0001_0001), on_done=lambda ok, r: done.append((ok, r))
    )
    sched.run(duration_s=0.2)
    assert done == [(True, "ok")]
    received.clear()
    sched.run(duration_s=1.0)
    scans = [m for m in received if isinstance(m, SonarScan)]
    # only 0 and 4 fire now, alone in the schedule: one group every 30 ms
    assert {s.fired_mask for s in scans} == {0b0001_0001}
    assert 30 <= len(scans) <= 34
    # the others report no reading, not their last one
    last = scans[-1]
    assert last.valid_mask == 0b0001_0001
    assert last.ranges_mm[0] == 1000 and last.ranges_mm[4] == 2000
    assert all(last.ranges_mm[i] == NO_ECHO_MM for i in (1, 2, 3, 5, 6, 7))
    assert core.schedule.rates_hz(sched.clock.now())[0] == pytest.approx(1 / 0.030, rel=1e-3)


def test_a_bad_sensor_ctrl_is_refused_and_changes_nothing(robot: Robot) -> None:
    sched, core, ep1, _ = ipc_pair(robot)
    sched.run(duration_s=0.2)
    done: list[tuple[bool, str]] = []
    # neighbours 0 and 1 in one group would hear each other
    ep1.send_reliable(
        SensorCtrl(enable_mask=0x0F, firing_groups=(0b11,)),
        on_done=lambda ok, r: done.append((ok, r)),
    )
    sched.run(duration_s=0.2)
    assert done == [(False, "refused: REJECTED")]
    assert core.schedule.enabled == (True,) * 8
    assert core.schedule.groups == robot.sonar.firing_groups


def test_period_and_filter_settings_from_sensor_ctrl(robot: Robot) -> None:
    sched, core, ep1, _ = ipc_pair(robot)
    done: list[bool] = []
    ep1.send_reliable(
        SensorCtrl(enable_mask=0xFF, period_ms=250, gate_mm=300, max_misses=5, median_window=5),
        on_done=lambda ok, r: done.append(ok),
    )
    sched.run(duration_s=3.0)
    assert done == [True]
    assert core.schedule.period_s == pytest.approx(0.25)
    assert core.filters.params.gate_m == pytest.approx(0.3)
    assert core.filters.params.max_misses == 5 and core.filters.params.median_window == 5
    # a cycle every 250 ms: each sensor at 4 Hz
    assert core.schedule.rates_hz() == pytest.approx([4.0] * 8, rel=1e-6)


def test_direct_handle_ctrl_repeats_are_answered_not_reapplied(robot: Robot) -> None:
    core = SonarCore(robot, wall_at({}), lambda s: None)
    ctrl = SensorCtrl(enable_mask=0x01, cmd_id=7)
    assert core.handle_ctrl(ctrl, 0.0) == AckStatus.OK
    core.schedule.set_enabled([True] * 8)
    assert core.handle_ctrl(ctrl, 0.1) == AckStatus.OK
    assert core.schedule.enabled == (True,) * 8  # not applied a second time
    assert core.stats.ctrl_duplicates == 1
    assert core.handle_ctrl(SensorCtrl(enable_mask=1 << 8, cmd_id=8), 0.2) == AckStatus.REJECTED
