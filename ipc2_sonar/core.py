"""IPC-2's work, without Zenoh: schedule -> ping -> echo -> filter -> SONAR_SCAN, and SENSOR_CTRL.

`SonarCore.tick(t)` is called every scheduler tick. It asks the `FiringSchedule` what happens at
`t`; when a listening window has closed it takes whatever replies arrived for that ping from the
`Pinger` (nothing, or a reply after the window, is "no echo" for that ping: a late number is never
used), turns echo times into ranges, runs each sensor's filter, and, after every group or every
full cycle, hands one `SonarScan` to `send`. When a group is due it fires it through the pinger,
which must not block: the Zenoh pinger issues a query whose callback only stores the reply, the
in-process pinger (virtual-clock runs) asks the world's sonar model directly.

`handle_ctrl` applies a SENSOR_CTRL atomically (all of it or, if any part is invalid, none) and
returns the ACK status. The process shell (host.py) owns the clock, Zenoh and the serial endpoint.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

from ipc2_sonar.filter import Reading, SonarFilterBank
from ipc2_sonar.schedule import Firing, FiringSchedule, check_groups
from link.endpoint import SerialEndpoint
from link.frames import MAX_RANGE_MM, NO_ECHO_MM, AckStatus, SensorCtrl, SonarScan
from link.line import Wire
from omnilab.robot import Robot, SonarFilter
from omnilab.runtime import Clock, Scheduler, Tick

SCAN_FRAME_BYTES = 39  # encoded SONAR_SCAN of 8 sensors: 37-byte body + COBS byte + 0x00
SCAN_MODES = ("group", "cycle", "auto")
Echoes = dict[int, float | None]  # sensor -> echo round-trip time [s] or None (no echo)


class Pinger(Protocol):
    """The sonar bus as IPC-2 sees it: fire a group now, collect its echoes later."""

    def fire(self, ping_id: int, sensors: tuple[int, ...], t_s: float) -> None:
        """Fire `sensors` together; must return at once (the reply comes later, or never)."""
        ...

    def take(self, ping_id: int) -> Echoes | None:
        """The echoes of `ping_id` if its reply arrived, else None; later replies are dropped."""
        ...


class ReplySlot:
    """Where a reply callback (any thread) leaves the echoes of the one ping being listened to.

    Only the awaited ping's reply is kept: a reply for an older ping, or one arriving after
    `take` closed the window, is counted as late and thrown away, never used as a reading.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._awaited: int | None = None
        self._echoes: Echoes | None = None
        self.replies = 0
        self.late = 0
        self.errors = 0

    def expect(self, ping_id: int) -> None:
        with self._lock:
            self._awaited = ping_id
            self._echoes = None

    def put(self, ping_id: int, echoes: Echoes) -> None:
        with self._lock:
            if ping_id != self._awaited:
                self.late += 1
                return
            self.replies += 1
            if self._echoes is None:
                self._echoes = dict(echoes)
            else:
                self._echoes.update(echoes)

    def error(self) -> None:
        with self._lock:
            self.errors += 1

    def take(self, ping_id: int) -> Echoes | None:
        with self._lock:
            if ping_id != self._awaited:
                return None
            out = self._echoes
            self._awaited = None
            self._echoes = None
            return out


class DirectPinger:
    """A pinger that asks a sonar model in the same process (virtual-clock runs, tests).

    `ping(sensor, t_s)` returns the echo time [s] or None; the reply is stored at once, which is
    what a world answering within the listening window looks like.
    """

    def __init__(self, ping: Callable[[int, float], float | None]):
        self._ping = ping
        self.slot = ReplySlot()

    def fire(self, ping_id: int, sensors: tuple[int, ...], t_s: float) -> None:
        self.slot.expect(ping_id)
        self.slot.put(ping_id, {s: self._ping(s, t_s) for s in sensors})

    def take(self, ping_id: int) -> Echoes | None:
        return self.slot.take(ping_id)


def scan_wire_s(baud: int, n_sensors: int = 8) -> float:
    """Time one SONAR_SCAN takes on the line (8N1: 10 bits a byte) [s]."""
    return (SCAN_FRAME_BYTES + 2 * (n_sensors - 8)) * 10.0 / baud


def resolve_scan_mode(mode: str, robot: Robot) -> str:
    """`auto`: a scan per group if it takes under half a listening window on the line, else per
    cycle (at 9600 baud a scan takes 41 ms, longer than the 29 ms window)."""
    if mode not in SCAN_MODES:
        raise ValueError(f"scan mode must be one of {', '.join(SCAN_MODES)}, got {mode!r}")
    if mode != "auto":
        return mode
    wire = scan_wire_s(robot.serial.baud, len(robot.sonar.transducer))
    return "group" if wire < 0.5 * robot.sonar.listen_window_s else "cycle"


@dataclass
class CoreStats:
    pings: int = 0  # group firings
    sensor_pings: int = 0
    echoes: int = 0  # sensor pings with an echo in range
    no_echo: int = 0  # the world heard nothing in range
    missing: int = 0  # sensor pings without a reply in time (late or lost): no echo
    out_of_range: int = 0
    scans: int = 0
    ctrl_applied: int = 0
    ctrl_rejected: int = 0
    ctrl_duplicates: int = 0
    last_ping_to_scan_s: float = 0.0  # fire of a group to its scan handed to the line [s]


class SonarCore:
    """Schedule, echo acquisition, filter, scan assembly and sensor control of IPC-2."""

    def __init__(
        self,
        robot: Robot,
        pinger: Pinger,
        send: Callable[[SonarScan], object],
        *,
        scan_mode: str = "auto",
    ):
        self.robot = robot
        self.sonar = robot.sonar
        self.n = len(robot.sonar.transducer)
        self.pinger = pinger
        self.send = send
        self.scan_mode = resolve_scan_mode(scan_mode, robot)
        self.schedule = FiringSchedule.from_sonar(robot.sonar)
        self.filters = SonarFilterBank.from_robot(robot)
        self.stats = CoreStats()
        self._scan_id = 0
        self._fired_since_scan = 0  # mask of sensors fired since the last scan
        self._first_fire_since_scan: float | None = None
        self._recent_cmds: list[int] = []
        self._recent_status: dict[int, AckStatus] = {}
        self.last_scan: SonarScan | None = None

    # -- the tick -----------------------------------------------------------------------------
    def tick(self, t_s: float) -> None:
        step = self.schedule.step(t_s)
        if step.closed is not None:
            self._close(step.closed, t_s)
        if step.fired is not None:
            self.stats.pings += 1
            self.stats.sensor_pings += len(step.fired.sensors)
            if self._first_fire_since_scan is None:
                self._first_fire_since_scan = step.fired.t_fire_s
            self.pinger.fire(step.fired.ping_id, step.fired.sensors, t_s)

    def next_due_s(self) -> float:
        """The time `tick` next has work (a sparse scheduler sleeps until then)."""
        return self.schedule.next_event_s()

    def echo_to_range_m(self, echo_s: float | None) -> float | None:
        """r = c t / 2; an echo outside [min, max] range (or after the window) is no echo."""
        if echo_s is None or not math.isfinite(echo_s) or echo_s < 0:
            return None
        if echo_s > self.schedule.listen_window_s + 1e-9:
            self.stats.out_of_range += 1
            return None
        r = self.sonar.speed_of_sound_m_s * echo_s / 2.0
        if r > self.sonar.max_range_m + 1e-9:
            self.stats.out_of_range += 1
            return None
        return max(r, self.sonar.min_range_m)

    def _close(self, firing: Firing, t_s: float) -> None:
        echoes = self.pinger.take(firing.ping_id)
        for s in firing.sensors:
            if echoes is None or s not in echoes:
                self.stats.missing += 1
                raw = None
            else:
                raw = self.echo_to_range_m(echoes[s])
                if raw is None:
                    self.stats.no_echo += 1
                else:
                    self.stats.echoes += 1
            if self.schedule.enabled[s]:
                self.filters.update(s, firing.t_fire_s, raw)
            self._fired_since_scan |= 1 << s
        if self.scan_mode == "group" or firing.last_in_cycle:
            self._emit(t_s)

    def _emit(self, t_s: float) -> None:
        ranges: list[int] = []
        valid = 0
        for r in self.filters.latest():
            if r.valid and r.filtered_m is not None:
                ranges.append(min(MAX_RANGE_MM, round(r.filtered_m * 1000.0)))
                valid |= 1 << r.sensor
            else:
                ranges.append(NO_ECHO_MM)
        self._scan_id = (self._scan_id + 1) & 0xFFFFFFFF
        scan = SonarScan(
            scan_id=self._scan_id,
            t_us=round(t_s * 1e6),
            ranges_mm=tuple(ranges),
            valid_mask=valid,
            fired_mask=self._fired_since_scan,
        )
        if self._first_fire_since_scan is not None:
            self.stats.last_ping_to_scan_s = t_s - self._first_fire_since_scan
        self._fired_since_scan = 0
        self._first_fire_since_scan = None
        self.stats.scans += 1
        self.last_scan = scan
        self.send(scan)

    # -- sensor control -----------------------------------------------------------------------
    def handle_ctrl(self, ctrl: SensorCtrl, t_s: float) -> AckStatus:
        """Apply a SENSOR_CTRL, all or nothing; a repeated `cmd_id` is answered, not re-applied.

        Fields: enable_mask (bit i: sensor i fires), period_ms (cycle period, 0: as fast as the
        acoustics allow), firing_groups (bitmasks in firing order; empty: keep the current
        groups), gate_mm, max_misses, median_window (the filter).
        """
        if ctrl.cmd_id in self._recent_status:
            self.stats.ctrl_duplicates += 1
            return self._recent_status[ctrl.cmd_id]
        status = self._apply(ctrl, t_s)
        self._recent_cmds.append(ctrl.cmd_id)
        self._recent_status[ctrl.cmd_id] = status
        if len(self._recent_cmds) > 64:
            self._recent_status.pop(self._recent_cmds.pop(0), None)
        if status == AckStatus.OK:
            self.stats.ctrl_applied += 1
        else:
            self.stats.ctrl_rejected += 1
        return status

    def _apply(self, ctrl: SensorCtrl, t_s: float) -> AckStatus:
        n = self.n
        if not 0 <= ctrl.enable_mask < (1 << n):
            return AckStatus.REJECTED
        groups: list[tuple[int, ...]] | None = None
        if ctrl.firing_groups:
            groups = [tuple(i for i in range(16) if (m >> i) & 1) for m in ctrl.firing_groups]
            if check_groups(groups, n, self.schedule.neighbours) is not None:
                return AckStatus.REJECTED
        period_s = ctrl.period_ms / 1000.0
        params = _filter_params(self.filters.params, ctrl)
        if params is None:
            return AckStatus.REJECTED
        enabled = [bool((ctrl.enable_mask >> i) & 1) for i in range(n)]
        if groups is not None:
            self.schedule.set_groups(groups)
        self.schedule.set_period(period_s)
        before = self.schedule.enabled
        self.schedule.set_enabled(enabled)
        for i in range(n):
            if before[i] and not enabled[i]:
                self.filters.tracks[i].reset(t_s)  # off: no reading, not its last one
        self.filters.set_params(params)
        return AckStatus.OK

    # -- status -------------------------------------------------------------------------------
    def status(self, t_s: float) -> dict[str, Any]:
        """The figures the operator console shows (JSON-ready)."""
        sched = self.schedule
        return {
            "t": t_s,
            "scan_mode": self.scan_mode,
            "enabled": list(sched.enabled),
            "groups": [list(g) for g in sched.groups],
            "period_s": sched.period_s,
            "listen_window_s": sched.listen_window_s,
            "cycle_s": sched.cycle_s(),
            "rate_hz": [round(float(r), 3) for r in sched.rates_hz(t_s)],
            "acoustic_limit_hz": [round(float(r), 3) for r in sched.acoustic_limit_hz()],
            "filter": {
                "model": self.filters.params.model,
                "params": {
                    "measurement_std_m": self.filters.params.measurement_std_m,
                    "process_accel_std_m_s2": self.filters.params.process_accel_std_m_s2,
                    "gate_m": self.filters.params.gate_m,
                    "median_window": self.filters.params.median_window,
                    "max_misses": self.filters.params.max_misses,
                },
                "sensors": [t.state() for t in self.filters.tracks],
            },
            "stats": asdict(self.stats),
            "scan_id": self._scan_id,
        }

    def readings(self) -> Sequence[Reading]:
        return self.filters.latest()


def _filter_params(current: SonarFilter, ctrl: SensorCtrl) -> SonarFilter | None:
    """The filter settings a SENSOR_CTRL asks for, or None if outside the description's bounds."""
    gate_m = ctrl.gate_mm / 1000.0
    if not 0.01 <= gate_m <= 10.0 or not 0 <= ctrl.max_misses <= 100:
        return None
    if not 1 <= ctrl.median_window <= 15:
        return None
    return replace(
        current, gate_m=gate_m, max_misses=ctrl.max_misses, median_window=ctrl.median_window
    )


PRIO_LINK = 5  # the serial line's receive, transmit and heartbeat tasks
PRIO_SONAR = 10  # firing, listening windows and scans, after the line


def build_ipc2(
    robot: Robot,
    sched: Scheduler,
    clock: Clock,
    wire: Wire,
    pinger: Pinger,
    *,
    scan_mode: str = "auto",
    seed: int | None = None,
) -> tuple[SonarCore, SerialEndpoint]:
    """IPC-2 on the scheduler it is given (sparse in the process: the sonar task says when it
    next has work), from its end of the serial line and the pinger that reaches the world. The
    one build for the process (host.py, Zenoh ports) and the virtual run (in-memory ports)."""
    endpoint = SerialEndpoint(robot, "ipc2", wire, clock, sched, seed=seed, priority=PRIO_LINK)
    core = SonarCore(robot, pinger, endpoint.send, scan_mode=scan_mode)
    endpoint.on_command = lambda cmd: core.handle_ctrl(cmd, clock.now())

    def sonar_task(tick: Tick) -> None:
        core.tick(tick.t)

    sched.add_periodic(
        "sonar",
        robot.rates.servo_period_s,
        sonar_task,
        priority=PRIO_SONAR,
        next_due=core.next_due_s,
    )
    return core, endpoint
