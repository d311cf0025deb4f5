"""One end of the serial line as a real process, for tests, benchmarks and trying faults by hand.

    python -m link.selftest --role ipc2 [--robot FILE] [--set KEY=VALUE ...] [--scan-period 0.02]

As IPC-2 it sends a synthetic SONAR_SCAN every `--scan-period` seconds (ranges that follow the
scan id, so a receiver can check them) and applies SENSOR_CTRL commands, printing
``applied <cmd_id>`` for each (a duplicate would print twice). As IPC-1 it only heartbeats.
Either way it takes fault profiles from `link/faults` and answers `link/stats/<role>`. It runs
until SIGTERM/SIGINT and closes its Zenoh session on the way out.

`LinkHost` is the same thing in-process (a scheduler on its own thread), used by the tests.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType

from link.endpoint import SerialEndpoint
from link.frames import AckStatus, SensorCtrl, SonarScan
from link.keys import Keys
from link.session import open_session
from link.zenoh_wire import LinkControl, ZenohWire
from omnilab.robot import Robot, load_robot
from omnilab.runtime import Scheduler, Tick, WallClock


def synthetic_ranges(scan_id: int, n: int) -> tuple[int, ...]:
    """Ranges a receiver can recompute from the scan id: sensor i reads 300 + 10 i + id % 100 mm."""
    return tuple(300 + 10 * i + scan_id % 100 for i in range(n))


class LinkHost:
    """A SerialEndpoint over real Zenoh on the wall clock, its scheduler running on a thread."""

    def __init__(
        self,
        robot: Robot,
        role: str,
        *,
        scan_period_s: float = 0.0,
        tick_s: float = 0.001,
        seed: int | None = None,
        on_applied: Callable[[SensorCtrl], None] | None = None,
    ):
        self.robot = robot
        self.keys = Keys.of(robot.network)
        self.session = open_session(robot.network, role)
        self.clock = WallClock()
        self.scheduler = Scheduler(self.clock, tick_s)
        self.wire = ZenohWire(self.session, self.keys, role)
        self.endpoint = SerialEndpoint(
            robot, role, self.wire, self.clock, self.scheduler, seed=seed
        )
        self.control = LinkControl(self.session, self.keys, self.endpoint)
        self.applied: list[int] = []
        self._on_applied = on_applied
        self.endpoint.on_command = self._apply
        self._scan_id = 0
        self._n = len(robot.sonar.transducer)
        if scan_period_s > 0:
            self.scheduler.add_periodic("scan", scan_period_s, self._scan, priority=20)
        self.scheduler.add_periodic("stats", 0.2, self._publish, priority=30)
        self._calls: list[Callable[[], None]] = []
        self._calls_lock = threading.Lock()
        self.scheduler.add_periodic("calls", tick_s, self._run_calls, priority=1)
        self._thread: threading.Thread | None = None

    def _publish(self, tick: Tick) -> None:
        self.control.publish()

    def _apply(self, cmd: SensorCtrl) -> int:
        self.applied.append(cmd.cmd_id)
        if self._on_applied is not None:
            self._on_applied(cmd)
        return AckStatus.OK

    def _scan(self, tick: Tick) -> None:
        self._scan_id += 1
        ranges = synthetic_ranges(self._scan_id, self._n)
        mask = (1 << self._n) - 1
        self.endpoint.send(
            SonarScan(self._scan_id, int(self.clock.now() * 1e6), ranges, mask, mask)
        )

    def call(self, fn: Callable[[], None]) -> None:
        """Run `fn` on the scheduler thread at the next tick (endpoint calls belong there)."""
        with self._calls_lock:
            self._calls.append(fn)

    def _run_calls(self, tick: Tick) -> None:
        if not self._calls:
            return
        with self._calls_lock:
            calls, self._calls = self._calls, []
        for fn in calls:
            fn()

    def start(self) -> LinkHost:
        self._thread = threading.Thread(target=self.scheduler.run, name="link-host", daemon=True)
        self._thread.start()
        return self

    def run(self) -> None:
        self.scheduler.run()

    def close(self) -> None:
        self.scheduler.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.control.close()
        self.wire.close()
        self.session.close()

    def __enter__(self) -> LinkHost:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m link.selftest", description=__doc__)
    parser.add_argument("--role", choices=("ipc1", "ipc2"), required=True)
    parser.add_argument("--robot", default=None)
    parser.add_argument("--set", action="append", default=[], dest="overrides")
    parser.add_argument("--scan-period", type=float, default=0.02, help="[s]; 0: no scans")
    parser.add_argument("--seed", type=int, default=None)
    args = parser.parse_args(argv)
    robot = load_robot(args.robot, args.overrides)

    def printed(cmd: SensorCtrl) -> None:
        print(f"applied {cmd.cmd_id} {cmd.enable_mask}", flush=True)

    host = LinkHost(
        robot,
        args.role,
        scan_period_s=args.scan_period if args.role == "ipc2" else 0.0,
        seed=args.seed,
        on_applied=printed,
    )

    def stop(signum: int, frame: FrameType | None) -> None:
        host.scheduler.stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"ready {args.role}", flush=True)
    try:
        host.run()
    finally:
        host.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
