"""IPC-1's flight recorder: the servo's last seconds, noted every tick, kept when the robot
e-stops.

An e-stop says what tripped it (the overload check's evidence is in its event), but not how the
robot got there: whether the duties had been saturated for a second, the world had stalled, the
targets had run away from the wheels. The 10 ms `/wheels` of a recording is too coarse for
that, and most e-stops happen when nothing is being recorded. So the servo task notes each
tick's figures in a ring of the last `capacity_ticks` ticks (floats in lists made at start-up),
and the e-stop freezes a copy of the ring as columns (19 list copies, in the tick that trips):
`omnilab blackbox` fetches it, and a recording running at the time gets it as `/blackbox`.

Pure: no Zenoh, no files.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

FLIGHT_S = 2.0  # how much of the servo's past an e-stop keeps: ten overload windows (0.2 s)
NO_FLIGHT = "no e-stop since IPC-1 started: nothing in the flight recorder yet"


# Per tick: the scalars, then one column per wheel for each of these, in wheel order.
SCALARS = ("t_s", "world_t_s", "lag_ticks", "controller_dt_s")
PER_WHEEL = ("duty", "target_rad", "position_rad", "velocity_rad_s", "current_a")


@dataclass(frozen=True)
class FlightRecord:
    """The servo's ticks before one e-stop, oldest first, one list per figure (`columns`).

    `t_s`: IPC-1's clock at the e-stop; `world_t_s` of a tick is the world time of the drive
    state it closed the loop on (None before the first); `lag_ticks` how far that is behind
    IPC-1's clock; `controller_dt_s` 0 on a tick that held the last duty (no new measurement).
    """

    t_s: float
    reason: str
    message: str
    wheels: tuple[str, ...]
    columns: dict[str, list[Any]]

    @property
    def ticks(self) -> int:
        return len(self.columns["t_s"])

    def header(self) -> dict[str, Any]:
        """What tripped, when, the wheels and how many ticks: the record without its columns."""
        return {
            "t": self.t_s,
            "reason": self.reason,
            "message": self.message,
            "wheels": list(self.wheels),
            "ticks": self.ticks,
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the header and the columns."""
        return {**self.header(), "columns": self.columns}

    def to_json(self) -> str:
        """`to_dict()` as JSON, encoded a column at a time (2000 numbers, ~2 ms each here): one
        `json.dumps` of the whole record holds the GIL for ~50 ms in one C call, in a thread
        that shares it with the 1 ms tick (the offload worker of the `blackbox` command, the
        recorder's writer for `/blackbox`)."""
        columns = ", ".join(
            f"{json.dumps(name)}: {json.dumps(values)}" for name, values in self.columns.items()
        )
        return f'{json.dumps(self.header())[:-1]}, "columns": {{{columns}}}}}'


def flight_reply(record: FlightRecord | None) -> str:
    """The `blackbox` command's JSON reply: the last e-stop's record, or a refusal."""
    if record is None:
        return json.dumps({"ok": False, "cmd": "blackbox", "reason": f"'blackbox': {NO_FLIGHT}"})
    return '{"ok": true, "cmd": "blackbox", "record": ' + record.to_json() + "}"


class FlightRecorder:
    """A ring of the servo's last ticks, one preallocated list of floats per figure; `freeze`
    keeps a copy at an e-stop.

    Floats in lists made at start-up, not a tuple a tick: objects kept alive for two seconds
    would be promoted through the collector's generations and walked by it (28 collections of
    up to 1.5 ms in 20 s, measured, against 2 without), inside IPC-1's tick. Compiled with the
    kernels (omnilab/kernels.py): the stores cost ~0.5 us a tick.
    """

    def __init__(self, wheels: Sequence[str], capacity_ticks: int):
        if capacity_ticks < 1:
            raise ValueError(f"capacity_ticks must be >= 1, got {capacity_ticks}")
        self.wheels: tuple[str, ...] = tuple(wheels)
        self._n = len(self.wheels)
        self._capacity = capacity_ticks
        self._scalars: list[list[float]] = [[0.0] * capacity_ticks for _ in SCALARS]
        self._per_wheel: list[list[float]] = [
            [0.0] * capacity_ticks for _ in range(len(PER_WHEEL) * self._n)
        ]
        self._next = 0  # the slot the next tick goes to
        self._filled = 0  # slots holding a tick

    def note(
        self,
        t_s: float,
        world_t_s: float | None,
        lag_ticks: int,
        controller_dt_s: float,
        duties: tuple[float, ...],
        targets_rad: tuple[float, ...],
        positions_rad: tuple[float, ...],
        velocities_rad_s: tuple[float, ...],
        currents_a: tuple[float, ...],
    ) -> None:
        """One servo tick: its output's tuples (`ServoOutput`) and the drive state's currents
        it closed the loop on, each in wheel order."""
        i = self._next
        scalars = self._scalars
        scalars[0][i] = t_s
        scalars[1][i] = math.nan if world_t_s is None else world_t_s
        scalars[2][i] = float(lag_ticks)
        scalars[3][i] = controller_dt_s
        columns, n = self._per_wheel, self._n
        j = 0
        for values in (duties, targets_rad, positions_rad, velocities_rad_s, currents_a):
            m = len(values)
            for k in range(n):  # a short tuple (a malformed state): not a number
                columns[j + k][i] = values[k] if k < m else math.nan
            j += n
        self._next = i + 1 if i + 1 < self._capacity else 0
        if self._filled < self._capacity:
            self._filled += 1

    def _ordered(self, column: list[float]) -> list[Any]:
        """The column's ticks, oldest first; NaN (no state yet, a malformed one) as None, which
        JSON can say."""
        if self._filled < self._capacity:
            values = column[: self._filled]
        else:
            values = column[self._next :] + column[: self._next]
        return [None if v != v else v for v in values]

    def freeze(self, t_s: float, reason: str, message: str) -> FlightRecord:
        """The ring as it is now, for an e-stop at `t_s` (a copy: the ring goes on)."""
        out: dict[str, list[Any]] = {}
        for name, column in zip(SCALARS, self._scalars, strict=True):
            values = self._ordered(column)
            if name == "lag_ticks":
                values = [int(v) for v in values]
            out[name] = values
        j = 0
        for quantity in PER_WHEEL:
            for wheel in self.wheels:
                out[f"{quantity}_{wheel}"] = self._ordered(self._per_wheel[j])
                j += 1
        return FlightRecord(t_s, reason, message, self.wheels, out)
