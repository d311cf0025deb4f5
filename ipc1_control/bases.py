"""The paper's three shared-memory bases (section 4): system, trajectory planning, sensor.

Design
------
* Modules of IPC-1 meet only through these three objects. Each base has exactly ONE writer: the
  first `claim_writer(owner)` hands out the only writer view; a second claim raises RuntimeError
  naming the owner, so a wiring mistake shows up at start-up, not as a race. Readers read plain
  properties; there is nothing to lock because everything runs on the scheduler thread (the serial
  interrupt only sets a flag; sensor receive itself runs on the tick).
* Contents are immutable records (frozen dataclasses, read-only numpy arrays). A writer replaces a
  record whole, so a reader (the report) always sees one consistent tick, and cannot modify the
  base through what it was handed. Replacing a few small records per tick costs microseconds.
* Intended owners: system base -> the control core of the executive (kinematics writes the period
  displacement, servo the wheels and the odometer pose, the overload check the mode: one 1 kHz
  task chain); planning base -> the user mission step (plans, jog twist); sensor base -> sensor
  receive.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from omnilab.geometry import Pose2D, Twist

W = TypeVar("W")


def frozen_array(values: Sequence[float] | np.ndarray) -> np.ndarray:
    """A float copy that cannot be written through (readers get views of the base's state)."""
    out = np.array(values, dtype=float)
    out.flags.writeable = False
    return out


class _SingleWriter(Generic[W]):
    """Hands out one writer view, once."""

    def __init__(self) -> None:
        self._writer_owner: str | None = None

    @property
    def writer_owner(self) -> str | None:
        return self._writer_owner

    def _make_writer(self) -> W:
        raise NotImplementedError

    def claim_writer(self, owner: str) -> W:
        """The only writer of this base; `owner` names who holds it (for the error message)."""
        if self._writer_owner is not None:
            raise RuntimeError(
                f"{type(self).__name__} already has a writer ('{self._writer_owner}'); "
                f"'{owner}' may only read it"
            )
        self._writer_owner = owner
        return self._make_writer()


# -- system information base --------------------------------------------------------------------


class Mode(enum.Enum):
    """What IPC-1 is doing; ESTOP is latched until an explicit reset."""

    IDLE = "idle"
    JOG = "jog"
    MISSION = "mission"
    PAUSED = "paused"
    ESTOP = "estop"


@dataclass(frozen=True)
class PeriodDisplacement:
    """Kinematics' output for one 10 ms period: the body-frame displacement servo must produce.

    `period` counts periods; servo starts a new subdivision when it changes. (dx, dy, dtheta) is the
    integral of a constant body twist over the period (omnilab.geometry.se2_exp convention).
    """

    period: int
    dx_m: float
    dy_m: float
    dtheta_rad: float

    @staticmethod
    def rest(period: int = 0) -> PeriodDisplacement:
        return PeriodDisplacement(period, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class WheelState:
    """Servo's view of every wheel at one tick (arrays in wheel order, read-only)."""

    t_s: float
    target_rad: np.ndarray  # wheel angle targets
    position_rad: np.ndarray  # measured wheel angles
    velocity_rad_s: np.ndarray  # measured wheel speeds
    duty: np.ndarray  # PWM duty sent, [-max_duty, max_duty]
    current_a: np.ndarray  # measured motor currents
    following_error_rad: np.ndarray  # target - position

    @staticmethod
    def zeros(n: int) -> WheelState:
        z = frozen_array(np.zeros(n))
        return WheelState(0.0, z, z, z, z, z, z)


@dataclass(frozen=True)
class KinematicsStatus:
    """What kinematics did last period: which plan and how far (read by the mission step).

    Written by the kinematics task only (a new record each period), read by the mission runner
    to know when a plan is finished.
    """

    plan_id: int = 0
    k: int = 0  # periods of the plan executed
    n: int = 0  # periods the plan has
    jogging: bool = False

    @property
    def plan_done(self) -> bool:
        return self.k >= self.n


class SystemWriter:
    """The writer view of the system base."""

    def __init__(self, base: SystemBase):
        self._base = base

    def set_pose(self, pose: Pose2D) -> None:
        self._base._pose = pose

    def set_velocity(self, twist: Twist) -> None:
        self._base._velocity = twist

    def set_displacement(self, displacement: PeriodDisplacement) -> None:
        self._base._displacement = displacement

    def set_wheels(self, wheels: WheelState) -> None:
        self._base._wheels = wheels
        self._base._wheels_build = None

    def set_wheels_lazy(self, build: Callable[[], WheelState]) -> None:
        """The wheels as a function that makes them, called at the first read (and only then):
        the servo replaces them every 1 ms, readers look every 10 ms at most."""
        self._base._wheels_build = build

    def set_mode(self, mode: Mode, reason: str = "") -> None:
        self._base._mode = mode
        self._base._mode_reason = reason

    def set_kinematics(self, status: KinematicsStatus) -> None:
        self._base._kinematics = status


class SystemBase(_SingleWriter[SystemWriter]):
    """System information base: odometer pose, period displacement, wheels, mode, and
    kinematics' progress through the active plan."""

    def __init__(self, wheel_names: Sequence[str]):
        super().__init__()
        self.wheel_names: tuple[str, ...] = tuple(wheel_names)
        self._pose = Pose2D(0.0, 0.0, 0.0)
        self._velocity = Twist.zero()
        self._displacement = PeriodDisplacement.rest()
        self._wheels = WheelState.zeros(len(self.wheel_names))
        self._wheels_build: Callable[[], WheelState] | None = None  # set_wheels_lazy's, unread
        self._mode = Mode.IDLE
        self._mode_reason = ""
        self._kinematics = KinematicsStatus()

    def _make_writer(self) -> SystemWriter:
        return SystemWriter(self)

    @property
    def pose(self) -> Pose2D:
        """Odometer pose (world frame)."""
        return self._pose

    @property
    def velocity(self) -> Twist:
        """Measured body twist (from the odometer)."""
        return self._velocity

    @property
    def displacement(self) -> PeriodDisplacement:
        """The commanded body displacement of the current 10 ms period."""
        return self._displacement

    @property
    def wheels(self) -> WheelState:
        build = self._wheels_build
        if build is not None:
            self._wheels = build()
            self._wheels_build = None
        return self._wheels

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def mode_reason(self) -> str:
        """Why the mode was entered (the e-stop's wheel and reason, for example)."""
        return self._mode_reason

    @property
    def kinematics(self) -> KinematicsStatus:
        """What kinematics did last period: which plan and how far (the mission step reads it)."""
        return self._kinematics


# -- trajectory planning base -------------------------------------------------------------------


@dataclass(frozen=True)
class PlanProgress:
    """How far the active plan is: periods done of those planned, and which task of the mission."""

    periods_done: int = 0
    periods_total: int = 0
    task_index: int = -1
    label: str = ""

    @property
    def fraction(self) -> float:
        return 1.0 if self.periods_total <= 0 else min(1.0, self.periods_done / self.periods_total)


class PlanningWriter:
    """The writer view of the planning base."""

    def __init__(self, base: PlanningBase):
        self._base = base

    def set_plan(self, plan: object | None) -> int:
        """Install a new active plan (None: no plan); returns its id, which kinematics watches."""
        self._base._plan = plan
        self._base._plan_id += 1
        self._base._progress = PlanProgress()
        return self._base._plan_id

    def set_progress(self, progress: PlanProgress) -> None:
        self._base._progress = progress

    def set_jog(self, twist: Twist | None) -> None:
        """The jog twist (body frame), or None when not jogging."""
        self._base._jog = twist


class PlanningBase(_SingleWriter[PlanningWriter]):
    """Trajectory planning base: the active plan (replaceable at any moment), progress, jog twist.

    The plan object's type belongs to the planner (opaque here); a new plan gets a new `plan_id`, so
    kinematics notices a replan even when the object compares equal.
    """

    def __init__(self) -> None:
        super().__init__()
        self._plan: object | None = None
        self._plan_id = 0
        self._progress = PlanProgress()
        self._jog: Twist | None = None

    def _make_writer(self) -> PlanningWriter:
        return PlanningWriter(self)

    @property
    def plan(self) -> object | None:
        return self._plan

    @property
    def plan_id(self) -> int:
        return self._plan_id

    @property
    def progress(self) -> PlanProgress:
        return self._progress

    @property
    def jog(self) -> Twist | None:
        return self._jog


# -- sensor information base --------------------------------------------------------------------


@dataclass(frozen=True)
class SonarReading:
    """The latest VALID reading of one transducer (only validated data enters the base)."""

    range_m: float = math.nan  # NaN: no echo / never received
    valid: bool = False
    t_s: float = -math.inf  # IPC-1 time the reading was stored [s]
    scan_id: int = -1

    def age_s(self, now_s: float) -> float:
        return now_s - self.t_s


@dataclass(frozen=True)
class LinkState:
    """The serial line as sensor receive sees it."""

    up: bool = False
    last_frame_t_s: float = -math.inf
    stats: dict[str, int] = field(default_factory=dict)  # frames good, CRC errors, gaps, ...


class SensorWriter:
    """The writer view of the sensor base."""

    def __init__(self, base: SensorBase):
        self._base = base

    def store(self, index: int, reading: SonarReading) -> None:
        """Store one validated reading; an out-of-range index is dropped (fail safe) and counted."""
        if 0 <= index < len(self._base._readings):
            self._base._readings[index] = reading
        else:
            self._base._dropped += 1

    def invalidate(self, index: int) -> None:
        """Mark a transducer as having no valid reading (switched off, filter lost it)."""
        if 0 <= index < len(self._base._readings):
            self._base._readings[index] = SonarReading()

    def set_link(self, link: LinkState) -> None:
        self._base._link = link


class SensorBase(_SingleWriter[SensorWriter]):
    """Sensor information base: per transducer the latest valid reading, and the link state."""

    def __init__(self, sensor_count: int):
        super().__init__()
        self._readings: list[SonarReading] = [SonarReading() for _ in range(sensor_count)]
        self._link = LinkState()
        self._dropped = 0

    def _make_writer(self) -> SensorWriter:
        return SensorWriter(self)

    @property
    def readings(self) -> tuple[SonarReading, ...]:
        return tuple(self._readings)

    def reading(self, index: int) -> SonarReading:
        return self._readings[index]

    @property
    def link(self) -> LinkState:
        return self._link

    @property
    def dropped(self) -> int:
        """Readings dropped for a bad transducer index."""
        return self._dropped

    def fresh_ranges_m(self, now_s: float, max_age_s: float) -> np.ndarray:
        """Ranges of valid readings younger than `max_age_s`, NaN elsewhere (obstacle checks)."""
        out = np.full(len(self._readings), math.nan)
        for i, r in enumerate(self._readings):
            if r.valid and r.age_s(now_s) <= max_age_s:
                out[i] = r.range_m
        return out
