"""IPC-1's flight recorder: the servo's last seconds, noted every tick, kept when the robot
e-stops.

An e-stop says what tripped it (the overload check's evidence is in its event), but not how the
robot got there: whether the duties had been saturated for a second, the world had stalled, the
targets had run away from the wheels. The 10 ms `/wheels` of a recording is too coarse for
that, and most e-stops happen when nothing is being recorded. So the servo task notes each
tick's figures in a ring of the last `capacity_ticks` ticks (a tuple of what it already has:
no copy, no arrays), and the e-stop freezes a copy of the ring (one list copy in the tick). The
columns are built only when someone reads the record: `omnilab blackbox`, or the recording
(`/blackbox`) when one was running.

Pure: no Zenoh, no files.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

FLIGHT_S = 2.0  # how much of the servo's past an e-stop keeps: ten overload windows (0.2 s)
NO_FLIGHT = "no e-stop since IPC-1 started: nothing in the flight recorder yet"


class _Output(Protocol):
    """What the recorder reads of a `ServoOutput` (the tick's plain-float tuples)."""

    @property
    def duties(self) -> tuple[float, ...]: ...
    @property
    def targets_rad(self) -> tuple[float, ...]: ...
    @property
    def positions_rad(self) -> tuple[float, ...]: ...
    @property
    def velocities_rad_s(self) -> tuple[float, ...]: ...


# Per tick: the scalars, then one column per wheel for each of these, in wheel order.
SCALARS = ("t_s", "world_t_s", "lag_ticks", "controller_dt_s")
PER_WHEEL = ("duty", "target_rad", "position_rad", "velocity_rad_s", "current_a")


@dataclass(frozen=True)
class FlightRecord:
    """The servo's ticks before one e-stop, oldest first; `rows` as noted, `columns()` to read.

    `t_s`: IPC-1's clock at the e-stop; `world_t_s` of a tick is the world time of the drive
    state it closed the loop on (None before the first); `lag_ticks` how far that is behind
    IPC-1's clock; `controller_dt_s` 0 on a tick that held the last duty (no new measurement).
    """

    t_s: float
    reason: str
    message: str
    wheels: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    def columns(self) -> dict[str, list[Any]]:
        """One list per figure: t_s, world_t_s, ..., duty_w1, duty_w2, ..., current_a_w3."""
        out: dict[str, list[Any]] = {name: [] for name in SCALARS}
        for quantity in PER_WHEEL:
            for wheel in self.wheels:
                out[f"{quantity}_{wheel}"] = []
        scalars = [out[name] for name in SCALARS]
        per_wheel = [[out[f"{q}_{w}"] for w in self.wheels] for q in PER_WHEEL]
        for t_s, world_t_s, lag, dt_s, output, currents in self.rows:
            for column, value in zip(scalars, (t_s, world_t_s, lag, dt_s), strict=True):
                column.append(value)
            values = (
                output.duties,
                output.targets_rad,
                output.positions_rad,
                output.velocities_rad_s,
                currents,
            )
            for columns, wheel_values in zip(per_wheel, values, strict=True):
                for column, value in zip(columns, wheel_values, strict=False):
                    column.append(float(value))
        return out

    def header(self) -> dict[str, Any]:
        """What tripped, when, the wheels and how many ticks: the record without its columns."""
        return {
            "t": self.t_s,
            "reason": self.reason,
            "message": self.message,
            "wheels": list(self.wheels),
            "ticks": len(self.rows),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the header and the columns (the `/blackbox` message of a recording)."""
        return {**self.header(), "columns": self.columns()}


def flight_reply(record: FlightRecord | None) -> str:
    """The `blackbox` command's JSON reply: the last e-stop's record, or a refusal.

    Encoded a column at a time (~2000 numbers, about a millisecond each): one `json.dumps` of the
    whole record would hold the GIL for tens of milliseconds in one C call, in a thread that
    shares it with the 1 ms tick."""
    if record is None:
        return json.dumps({"ok": False, "cmd": "blackbox", "reason": f"'blackbox': {NO_FLIGHT}"})
    head = record.header()
    columns = ", ".join(
        f"{json.dumps(name)}: {json.dumps(values)}" for name, values in record.columns().items()
    )
    return (
        '{"ok": true, "cmd": "blackbox", "record": '
        f'{json.dumps(head)[:-1]}, "columns": {{{columns}}}}}}}'
    )


class FlightRecorder:
    """A ring of the servo's last ticks; `freeze` keeps a copy at an e-stop."""

    def __init__(self, wheels: Sequence[str], capacity_ticks: int):
        if capacity_ticks < 1:
            raise ValueError(f"capacity_ticks must be >= 1, got {capacity_ticks}")
        self.wheels = tuple(wheels)
        self._ring: deque[tuple[Any, ...]] = deque(maxlen=capacity_ticks)

    def note(
        self,
        t_s: float,
        world_t_s: float | None,
        lag_ticks: int,
        controller_dt_s: float,
        output: _Output,
        currents_a: Sequence[float],
    ) -> None:
        """One servo tick (its output and the drive state's currents it closed the loop on)."""
        self._ring.append((t_s, world_t_s, lag_ticks, controller_dt_s, output, currents_a))

    def freeze(self, t_s: float, reason: str, message: str) -> FlightRecord:
        """The ring as it is now, for an e-stop at `t_s` (a copy: the ring goes on)."""
        return FlightRecord(t_s, reason, message, self.wheels, tuple(self._ring))
