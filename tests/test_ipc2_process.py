"""`omnilab sim` + `omnilab ipc2` as real processes over real Zenoh; the test is IPC-1.

Geometry of the test world (robot at the origin facing +x, transducers on a 0.25 m ring):
- a wall whose inner face is at x = 2.0 m: transducer 0 (at x = 0.25 m, beam along +x) hears it
  at 2.0 - 0.25 = 1.75 m; the others see it at 45 deg or more, beyond the 22.5 deg grazing
  limit, or not at all, and nothing else is within the 5 m range: no echo.
- at world time EVENT_S a 0.4 m box appears centred at (0, 1.5): its near face is at y = 1.3 m,
  so transducer 2 (at y = 0.25 m, beam along +y) hears it at 1.3 - 0.25 = 1.05 m.
Tolerance 30 mm: range noise 5 mm (robot description), filtered, plus the cone's nearest ray.
"""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Any

import pytest
import zenoh

from link.endpoint import SerialEndpoint
from link.frames import Message, SensorCtrl, SonarScan
from link.keys import Keys
from link.session import open_session
from link.zenoh_wire import ZenohWire
from omnilab.robot import Robot
from omnilab.runtime import Scheduler, Tick, WallClock
from omnilab_app.launcher import ProcessGroup, wait_for

EVENT_S = 6.0
WALL_MM = 1750
BOX_MM = 1050
TOL_MM = 30

WORLD = f"""
name = "one wall, a box later"
[start]
x_m = 0.0
y_m = 0.0
heading_deg = 0.0
[[wall]]
id = "east"
a_m = [2.05, -3.0]
b_m = [2.05, 3.0]
thickness_m = 0.1
[[event]]
at = {EVENT_S}
action = "add"
box = {{ id = "crate", center_m = [0.0, 1.5], size_m = [0.4, 0.4] }}
"""


class FakeIpc1:
    """IPC-1's end of the serial line, on its own scheduler thread, as the real IPC-1 has it."""

    def __init__(self, robot: Robot, session: zenoh.Session, keys: Keys):
        self.clock = WallClock()
        self.sched = Scheduler(self.clock, robot.rates.servo_period_s)
        self.wire = ZenohWire(session, keys, "ipc1", polled=True)
        self.endpoint = SerialEndpoint(robot, "ipc1", self.wire, self.clock, self.sched)
        self.lock = threading.Lock()
        self.scans: list[SonarScan] = []
        self.done: list[tuple[bool, str]] = []
        self._ctrl: SensorCtrl | None = None
        self.endpoint.on_message = self._on_message
        self._send_flag = self.sched.add_event("send-ctrl", self._send_ctrl, priority=30)
        self.thread = threading.Thread(target=self.sched.run, daemon=True)
        self.thread.start()

    def _on_message(self, msg: Message) -> None:
        if isinstance(msg, SonarScan):
            with self.lock:
                self.scans.append(msg)

    def _send_ctrl(self, tick: Tick) -> None:
        if self._ctrl is not None:
            self.endpoint.send_reliable(self._ctrl, on_done=lambda ok, r: self.done.append((ok, r)))
            self._ctrl = None

    def send_ctrl(self, ctrl: SensorCtrl) -> None:
        self._ctrl = ctrl
        self._send_flag.set()  # sent from the scheduler thread, as the endpoint requires

    def latest(self) -> SonarScan | None:
        with self.lock:
            return self.scans[-1] if self.scans else None

    def since(self, index: int) -> list[SonarScan]:
        with self.lock:
            return self.scans[index:]

    def close(self) -> None:
        self.sched.stop()
        self.thread.join(timeout=2.0)
        self.wire.close()


def _mm(scan: SonarScan | None, sensor: int) -> int | None:
    if scan is None or not (scan.valid_mask >> sensor) & 1:
        return None
    return scan.ranges_mm[sensor]


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_ipc2_sees_the_world_and_obeys_sensor_ctrl(
    processes: ProcessGroup, net_overrides: list[str], net_robot: Robot, tmp_path: Path
) -> None:
    world = tmp_path / "world.toml"
    world.write_text(WORLD)
    sets = [a for o in net_overrides for a in ("--set", o)]
    keys = Keys.of(net_robot.network)
    # The test's session listens on IPC-1's endpoint first, so both processes connect to it.
    session = open_session(net_robot.network, "ipc1")
    ipc1 = FakeIpc1(net_robot, session, keys)
    statuses: list[dict[str, Any]] = []
    alive: list[str] = []
    subs = [
        session.declare_subscriber(
            keys.ipc2_status, lambda s: statuses.append(json.loads(s.payload.to_bytes()))
        ),
        session.liveliness().declare_subscriber(
            keys.alive("ipc2"), lambda s: alive.append(str(s.kind)), history=True
        ),
    ]
    try:
        sim = processes.start_omnilab("sim", ["sim", "--world", str(world), *sets])
        ipc2 = processes.start_omnilab("ipc2", ["ipc2", *sets])

        def logs() -> str:
            return f"\nsim:\n{sim.tail()}\nipc2:\n{ipc2.tail()}"

        # The wall at the right range; before the event, nothing to the left (sensor 2).
        assert wait_for(
            lambda: (r := _mm(ipc1.latest(), 0)) is not None and abs(r - WALL_MM) <= TOL_MM,
            timeout_s=30.0,
        ), f"no wall at {WALL_MM} mm: {ipc1.latest()}{logs()}"
        assert alive and alive[-1].endswith("PUT"), alive
        assert wait_for(lambda: any((s.fired_mask >> 2) & 1 for s in ipc1.since(0)), 5.0)
        first_2 = next(s for s in ipc1.since(0) if (s.fired_mask >> 2) & 1)
        assert not (first_2.valid_mask >> 2) & 1, (
            f"IPC-2 came up after the box appeared at {EVENT_S} s world time{logs()}"
        )
        # The box appears by the world event and is seen at its range.
        assert wait_for(
            lambda: (r := _mm(ipc1.latest(), 2)) is not None and abs(r - BOX_MM) <= TOL_MM,
            timeout_s=EVENT_S + 10.0,
        ), f"no box at {BOX_MM} mm: {ipc1.latest()}{logs()}"
        assert abs((_mm(ipc1.latest(), 0) or 0) - WALL_MM) <= TOL_MM

        # SENSOR_CTRL: only 0 and 2 stay on. ACKed, and the others stop firing.
        ipc1.send_ctrl(SensorCtrl(enable_mask=0b0000_0101))
        assert wait_for(lambda: bool(ipc1.done), timeout_s=5.0), logs()
        assert ipc1.done == [(True, "ok")]
        mark = len(ipc1.since(0))
        statuses.clear()
        # two cycles' worth to let the in-flight group finish, then watch for 1.5 s
        assert wait_for(lambda: len(ipc1.since(mark)) > 30, timeout_s=10.0), logs()
        after = ipc1.since(mark + 2)
        assert {s.fired_mask for s in after} <= {0b001, 0b100}
        assert all(s.valid_mask & ~0b101 == 0 for s in after)
        last = after[-1]
        assert abs((_mm(last, 0) or 0) - WALL_MM) <= TOL_MM
        assert abs((_mm(last, 2) or 0) - BOX_MM) <= TOL_MM
        # IPC-2's own figures: groups (0) and (2) alone, 30 ms each on the 1 ms tick -> 60 ms
        # cycle, 16.7 Hz each; the disabled ones decay towards 0 (1 / time since last firing).
        assert wait_for(lambda: bool(statuses), timeout_s=5.0)
        status = statuses[-1]
        assert status["enabled"] == [True, False, True] + [False] * 5
        rates = status["rate_hz"]
        assert 1 / 0.060 * 0.85 <= rates[0] <= 1 / 0.060 * 1.02, rates
        assert all(rates[i] < 2.0 for i in (1, 3, 4, 5, 6, 7)), rates
        assert status["link"]["state"] in ("up", "degraded"), status["link"]

        # IPC-1 goes away: IPC-2 sees the link down and keeps sensing and sending.
        ipc1.close()
        scans_before = statuses[-1]["stats"]["scans"]
        assert wait_for(lambda: statuses[-1]["link"]["state"] == "down", timeout_s=5.0), logs()
        assert wait_for(lambda: statuses[-1]["stats"]["scans"] > scans_before + 10, 5.0)
        # IPC-1 returns (a new endpoint, a new token): scans arrive again, no restart needed.
        ipc1 = FakeIpc1(net_robot, session, keys)
        assert wait_for(lambda: len(ipc1.since(0)) > 5, timeout_s=10.0), logs()
        assert abs((_mm(ipc1.latest(), 0) or 0) - WALL_MM) <= TOL_MM
        assert wait_for(lambda: statuses[-1]["link"]["state"] == "up", timeout_s=5.0), logs()
        assert ipc2.alive()

        # Clean shutdown on SIGTERM.
        processes.signal("ipc2", signal.SIGTERM)
        assert wait_for(lambda: not ipc2.alive(), timeout_s=5.0), logs()
        assert ipc2.popen.returncode == 0, logs()
        assert "stopped:" in ipc2.tail(5)
    finally:
        for sub in subs:
            sub.undeclare()
        ipc1.close()
        session.close()


@pytest.mark.integration
@pytest.mark.timeout(30)
def test_ipc2_exits_with_code_3_when_the_world_is_not_there(
    processes: ProcessGroup, net_overrides: list[str]
) -> None:
    sets = [a for o in net_overrides for a in ("--set", o)]
    ipc2 = processes.start_omnilab("ipc2", ["ipc2", "--world-timeout", "1", *sets])
    assert wait_for(lambda: not ipc2.alive(), timeout_s=15.0), ipc2.tail()
    assert ipc2.popen.returncode == 3, ipc2.tail()
    assert "not reachable within 1 s" in ipc2.tail()


@pytest.mark.integration
@pytest.mark.timeout(60)
@pytest.mark.parametrize("when", ["waiting for the world", "running"])
def test_ipc2_stops_on_sigterm_at_once(
    processes: ProcessGroup, net_overrides: list[str], when: str
) -> None:
    # SIGTERM is how the launcher, `omnilab up` and a service manager stop it; its handler
    # takes no lock (Scheduler.stop: an Event set from a handler on the thread that waits on
    # it can block forever, as `omnilab up` did), so the process must end by itself, cleanly.
    sets = [a for o in net_overrides for a in ("--set", o)]
    if when == "running":
        processes.start_omnilab("sim", ["sim", *sets])
    ipc2 = processes.start_omnilab("ipc2", ["ipc2", "--world-timeout", "30", *sets])
    ready = "robot '" if when == "running" else "waiting up to"
    assert wait_for(lambda: ready in ipc2.tail(), timeout_s=30.0), ipc2.tail()
    processes.signal("ipc2", signal.SIGTERM)
    # A second at most: the sparse sleep ends at its next due tick (~30 ms), the world wait
    # polls every 0.1 s.
    assert wait_for(lambda: not ipc2.alive(), timeout_s=5.0), ipc2.tail()
    assert ipc2.popen.returncode == 0, ipc2.tail()
    assert "stopped" in ipc2.tail(), ipc2.tail()
