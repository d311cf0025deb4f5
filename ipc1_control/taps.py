"""IPC-1's 10 ms recording channels and its scans, read from the executive's bases.

Two sinks use them: the recorder (task `record`, every mission period) and the live stream
(task `live`, `rates.live_period_s`, ipc1_control/live.py).

A scheduler task after the executive's (PRIO_RECORD) writes /odometry from the system base,
/plan from the active plan at the period just interpolated (each period once, the plan's last
one included, nothing while no plan moves on) and /wheels from the servo's wheel state; a scan
listener of the executive writes /sonar as the sensor base holds each scan just stored. Costs a
few dicts per 10 ms, and nothing while not recording (docs/RECORDING.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from ipc1_control.bases import SensorBase, SystemBase
from missions.planning import Interpolator
from omnilab.recording import pose_record
from omnilab.runtime import Scheduler, Tick

PRIO_RECORD = 6  # after every IPC-1 task of the tick (executive.py: 0..5)


class RecordSink(Protocol):
    """What the taps need of a recorder (the executive's Recorder protocol, in part)."""

    @property
    def active(self) -> bool: ...

    def write(self, channel: str, t_s: float, record: dict[str, Any]) -> None: ...


class TapSource(Protocol):
    """What the taps read of IPC-1 (the executive's Controller is one)."""

    system: SystemBase
    sensor: SensorBase
    interpolator: Interpolator

    def add_scan_listener(self, listener: Callable[[int, float], None]) -> None: ...


class Ipc1Taps:
    """IPC-1's recording taps: `install` registers the 10 ms task and the scan listener."""

    def __init__(self, source: TapSource, recorder: RecordSink):
        self.c = source
        self.recorder = recorder
        self._last_step: tuple[int, int] = (0, -1)

    def install(self, scheduler: Scheduler, period_s: float, name: str = "record") -> None:
        scheduler.add_periodic(name, period_s, self.period_task, priority=PRIO_RECORD)
        self.c.add_scan_listener(self.scan)

    def period_task(self, tick: Tick) -> None:
        rec = self.recorder
        if not rec.active:
            return
        t = float(tick.t)
        c = self.c
        pose = c.system.pose
        rec.write("odometry", t, pose_record(t, pose.x_m, pose.y_m, pose.heading_rad))
        interp = c.interpolator
        step = (id(interp.plan), interp.k)
        if interp.plan is not None and step != self._last_step:  # each period once, the end too
            self._last_step = step
            p = interp.plan.pose_at(interp.k)
            rec.write("plan", t, pose_record(t, p.x_m, p.y_m, p.heading_rad))
        w = c.system.wheels
        rec.write(
            "wheels",
            t,
            {
                "t": t,
                "target_rad": w.target_rad.tolist(),
                "position_rad": w.position_rad.tolist(),
                "velocity_rad_s": w.velocity_rad_s.tolist(),
                "duty": w.duty.tolist(),
            },
        )

    def scan(self, scan_id: int, t_s: float) -> None:
        """A scan the executive just stored (its scan listener): /sonar as the base holds it."""
        if not self.recorder.active:
            return
        readings = self.c.sensor.readings
        self.recorder.write(
            "sonar",
            t_s,
            {
                "t": t_s,
                "scan_id": int(scan_id),
                "ranges_m": [r.range_m if math.isfinite(r.range_m) else None for r in readings],
                "valid": [bool(r.valid) for r in readings],
            },
        )
