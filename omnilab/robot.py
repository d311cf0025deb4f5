"""The robot description: one validated TOML file, loaded once, that every process reads.

Like URDF for this platform: wheel geometry, motors and amplifiers, encoders, body, limits, servo
model and gains, the eight sonar transducers, the periods of every task, the serial line and the
network. All values are SI with the unit in the field name or beside it; angles in the file are in
degrees where a person writes them (mounting angles, beam widths) and are converted once here.

Conventions (REP-103): body frame x forward, y left, z up; angles counter-clockwise positive.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from omnilab.errors import ConfigError
from omnilab.schema import FieldProblem, load, read_toml, spec

DEFAULT_ROBOT = "default"


@dataclass(frozen=True, kw_only=True)
class Wheel:
    """One omni wheel: where it is mounted and which way its rim pushes the body."""

    name: str
    mount_angle_deg: float = spec(min=-360.0, max=360.0, unit="deg")  # polar angle of wheel centre
    distance_m: float = spec(min=0.0, max=5.0, min_exclusive=True, unit="m")  # l_i, centre to wheel
    # Direction of the rim's push for a positive wheel speed. Default: the tangent, mount + 90 deg.
    drive_angle_deg: float | None = spec(None, min=-360.0, max=360.0, unit="deg")

    @property
    def mount_angle_rad(self) -> float:
        return math.radians(self.mount_angle_deg)

    @property
    def drive_angle_rad(self) -> float:
        if self.drive_angle_deg is None:
            return self.mount_angle_rad + math.pi / 2
        return math.radians(self.drive_angle_deg)

    @property
    def position_m(self) -> tuple[float, float]:
        """Wheel contact point in the body frame [m]."""
        a = self.mount_angle_rad
        return (self.distance_m * math.cos(a), self.distance_m * math.sin(a))

    @property
    def drive_direction(self) -> tuple[float, float]:
        """Unit vector of the rim's push in the body frame."""
        a = self.drive_angle_rad
        return (math.cos(a), math.sin(a))


@dataclass(frozen=True, kw_only=True)
class Wheels:
    radius_m: float = spec(min=0.005, max=1.0, unit="m")  # R
    inertia_kg_m2: float = spec(0.002, min=0.0, max=10.0, unit="kg m^2")  # wheel + hub, at wheel
    friction_coefficient: float = spec(0.8, min=0.01, max=3.0)  # tyre on floor, mu
    encoder_counts_per_rev: int = spec(2000, min=1, max=10_000_000)  # per MOTOR revolution
    wheel: tuple[Wheel, ...] = spec(default_factory=tuple)

    def check(self) -> None:
        if len(self.wheel) < 3:
            raise FieldProblem(
                "wheel", f"a holonomic base needs at least 3 wheels, got {len(self.wheel)}"
            )
        names = [w.name for w in self.wheel]
        for i, name in enumerate(names):
            if names.index(name) != i:
                raise FieldProblem(f"wheel[{i}].name", f"duplicate wheel name '{name}'")


@dataclass(frozen=True, kw_only=True)
class Motor:
    """A permanent-magnet DC motor with a gearbox (one per wheel, all alike)."""

    resistance_ohm: float = spec(min=0.01, max=1000.0, unit="ohm")
    torque_constant_nm_a: float = spec(min=1e-4, max=10.0, unit="N m/A")  # = back-EMF V s/rad
    rotor_inertia_kg_m2: float = spec(min=0.0, max=1.0, unit="kg m^2")  # at the motor shaft
    viscous_friction_nm_s: float = spec(1e-5, min=0.0, max=1.0, unit="N m s/rad")  # at the shaft
    gear_ratio: float = spec(min=1.0, max=1000.0)  # motor turns per wheel turn
    gear_efficiency: float = spec(0.9, min=0.1, max=1.0)
    current_limit_a: float = spec(min=0.01, max=1000.0, unit="A")  # amplifier current limit


@dataclass(frozen=True, kw_only=True)
class Amplifier:
    """The PWM amplifier between the controller's duty and the motor's voltage."""

    supply_voltage_v: float = spec(min=1.0, max=100.0, unit="V")
    max_duty: float = spec(0.95, min=0.05, max=1.0)  # saturation of |duty|
    watchdog_s: float = spec(0.05, min=0.002, max=10.0, unit="s")  # no command -> zero output
    # IPC-1's side of the same contract: no new drive state for this long -> hold (zero duties,
    # targets frozen where the wheels are, mission paused). 40 ms is 40 world ticks: longer than
    # the 28-34 ms a world on a starved 2-core VM went quiet with nothing wrong (each a pause and
    # a replan at 20 ms), shorter than the world's watchdog (50 ms), so IPC-1 still knows the
    # bus is quiet before the amplifiers cut the motors.
    drive_timeout_s: float = spec(0.04, min=0.001, max=10.0, unit="s")

    def check(self) -> None:
        if self.drive_timeout_s >= self.watchdog_s:
            raise FieldProblem(
                "drive_timeout_s",
                f"{self.drive_timeout_s} s must be shorter than watchdog_s ({self.watchdog_s} s): "
                "IPC-1 must notice a quiet drive bus before the amplifiers cut the motors",
            )


@dataclass(frozen=True, kw_only=True)
class MissionPolicy:
    """What a mission does when the robot could not be driven for a while (docs/IPC1.md)."""

    # After a drive hold (IPC-1 lost the drive bus: a cut cable, a stalled world): "resume"
    # replans from the measured pose and carries on once the way ahead is clear; "wait" stays
    # paused, cause "operator", until the operator resumes (a lab that wants a person to look).
    after_drive_loss: Literal["resume", "wait"] = spec("resume")


@dataclass(frozen=True, kw_only=True)
class Body:
    mass_kg: float = spec(min=0.1, max=1000.0, unit="kg")
    radius_m: float = spec(min=0.01, max=5.0, unit="m")  # round chassis
    yaw_inertia_kg_m2: float | None = spec(None, min=0.0, max=1000.0, unit="kg m^2")  # default disk

    @property
    def inertia_kg_m2(self) -> float:
        if self.yaw_inertia_kg_m2 is not None:
            return self.yaw_inertia_kg_m2
        return 0.5 * self.mass_kg * self.radius_m**2


@dataclass(frozen=True, kw_only=True)
class Limits:
    """Motion limits that no plan, jog or command may exceed."""

    max_speed_m_s: float = spec(min=0.01, max=10.0, unit="m/s")
    max_accel_m_s2: float = spec(min=0.01, max=50.0, unit="m/s^2")
    max_turn_rate_deg_s: float = spec(min=1.0, max=3600.0, unit="deg/s")
    max_turn_accel_deg_s2: float = spec(min=1.0, max=36000.0, unit="deg/s^2")
    default_speed_m_s: float = spec(0.3, min=0.01, max=10.0, unit="m/s")
    default_accel_m_s2: float = spec(0.5, min=0.01, max=50.0, unit="m/s^2")
    default_turn_rate_deg_s: float = spec(45.0, min=1.0, max=3600.0, unit="deg/s")
    default_turn_accel_deg_s2: float = spec(90.0, min=1.0, max=36000.0, unit="deg/s^2")
    stop_margin_m: float = spec(0.15, min=0.0, max=5.0, unit="m")  # added to braking distance
    jog_speed_m_s: float = spec(0.2, min=0.01, max=10.0, unit="m/s")
    jog_deadman_s: float = spec(0.6, min=0.05, max=10.0, unit="s")

    @property
    def max_turn_rate_rad_s(self) -> float:
        return math.radians(self.max_turn_rate_deg_s)

    @property
    def max_turn_accel_rad_s2(self) -> float:
        return math.radians(self.max_turn_accel_deg_s2)

    def check(self) -> None:
        pairs = [
            ("default_speed_m_s", self.default_speed_m_s, self.max_speed_m_s),
            ("default_accel_m_s2", self.default_accel_m_s2, self.max_accel_m_s2),
            ("default_turn_rate_deg_s", self.default_turn_rate_deg_s, self.max_turn_rate_deg_s),
            (
                "default_turn_accel_deg_s2",
                self.default_turn_accel_deg_s2,
                self.max_turn_accel_deg_s2,
            ),
            ("jog_speed_m_s", self.jog_speed_m_s, self.max_speed_m_s),
        ]
        for key, value, limit in pairs:
            if value > limit:
                raise FieldProblem(key, f"{value} exceeds its maximum {limit}")


@dataclass(frozen=True, kw_only=True)
class Servo:
    """The servo-control model (a registered plugin) and its parameters."""

    controller: str = spec("pid")  # name in the omnilab.controllers registry
    params: dict[str, Any] = spec(default_factory=dict)  # handed to the controller's factory


@dataclass(frozen=True, kw_only=True)
class Overload:
    """Paper module g: when a joint axis counts as overloaded, which triggers the e-stop.

    ipc1_control/overload.py has the model; docs/IPC1.md derives the default numbers."""

    # Current its motion does not explain (pushing a wall, an obstacle, a blocked wheel).
    load_current_limit_a: float = spec(1.5, min=0.01, max=1000.0, unit="A")
    # Box of the speed estimate; the load estimate spans twice this (quantisation vs. delay).
    window_s: float = spec(0.02, min=0.002, max=0.2, unit="s")
    # Motor protection: |current| above this means a blocked rotor (keep below the amplifier's).
    current_limit_a: float = spec(5.0, min=0.01, max=1000.0, unit="A")
    following_error_limit_rad: float = spec(2.0, min=0.001, max=1000.0, unit="rad")  # at the wheel
    time_s: float = spec(0.2, min=0.0, max=10.0, unit="s")  # how long above a limit
    stall_speed_rad_s: float = spec(0.5, min=0.0, max=100.0, unit="rad/s")  # wheel "not turning"


@dataclass(frozen=True, kw_only=True)
class Transducer:
    """One ultrasonic transducer on the body."""

    x_m: float = spec(min=-5.0, max=5.0, unit="m")
    y_m: float = spec(min=-5.0, max=5.0, unit="m")
    angle_deg: float = spec(min=-360.0, max=360.0, unit="deg")  # beam axis, body frame

    @property
    def angle_rad(self) -> float:
        return math.radians(self.angle_deg)


@dataclass(frozen=True, kw_only=True)
class SonarFilter:
    """Per-sensor filter settings (IPC-2): the model, its own params, and the settings every
    model gets (a SENSOR_CTRL may change the gate, the median window and the miss limit)."""

    model: str = spec("kalman")  # name in the omnilab.sonar_filters registry
    params: dict[str, Any] = spec(default_factory=dict)  # the model's own, checked by it

    measurement_std_m: float = spec(0.02, min=0.0001, max=1.0, unit="m")
    process_accel_std_m_s2: float = spec(2.0, min=0.0, max=100.0, unit="m/s^2")
    gate_m: float = spec(0.5, min=0.01, max=10.0, unit="m")  # innovation gate for spikes
    median_window: int = spec(3, min=1, max=15)
    max_misses: int = spec(3, min=0, max=100)  # lost echoes before "no valid reading"


@dataclass(frozen=True, kw_only=True)
class Sonar:
    speed_of_sound_m_s: float = spec(343.0, min=100.0, max=2000.0, unit="m/s")
    beam_width_deg: float = spec(30.0, min=0.1, max=180.0, unit="deg")  # full cone angle
    min_range_m: float = spec(0.15, min=0.0, max=10.0, unit="m")
    max_range_m: float = spec(5.0, min=0.1, max=50.0, unit="m")
    noise_std_m: float = spec(0.005, min=0.0, max=1.0, unit="m")
    grazing_limit_deg: float = spec(22.5, min=0.0, max=90.0, unit="deg")  # beyond: echo lost
    firing_groups: tuple[tuple[int, ...], ...] = spec(default_factory=tuple)  # fired together
    scan_period_s: float = spec(0.0, min=0.0, max=10.0, unit="s")  # 0: as fast as acoustics allow
    transducer: tuple[Transducer, ...] = spec(default_factory=tuple)
    filter: SonarFilter = spec(default_factory=SonarFilter)

    @property
    def listen_window_s(self) -> float:
        """Time an echo from max range needs to come back: 2 r / c [s]."""
        return 2.0 * self.max_range_m / self.speed_of_sound_m_s

    def check(self) -> None:
        if not self.transducer:
            raise FieldProblem("transducer", "at least one transducer is needed")
        if self.min_range_m >= self.max_range_m:
            raise FieldProblem("min_range_m", "must be below max_range_m")
        n = len(self.transducer)
        seen: set[int] = set()
        for g, group in enumerate(self.firing_groups):
            for j, index in enumerate(group):
                if not 0 <= index < n:
                    raise FieldProblem(
                        f"firing_groups[{g}][{j}]", f"no transducer {index} (there are {n})"
                    )
                if index in seen:
                    raise FieldProblem(
                        f"firing_groups[{g}][{j}]", f"transducer {index} fires twice"
                    )
                seen.add(index)


@dataclass(frozen=True, kw_only=True)
class Rates:
    """Every period of the platform, declared in one place (tasks never sleep)."""

    servo_period_s: float = spec(0.001, min=0.0001, max=0.1, unit="s")  # base tick, paper: 1 ms
    kinematics_period_s: float = spec(0.010, min=0.0001, max=1.0, unit="s")  # paper: 10 ms
    mission_period_s: float = spec(0.010, min=0.0001, max=1.0, unit="s")
    report_period_s: float = spec(0.200, min=0.001, max=10.0, unit="s")  # paper: 200 ms
    physics_period_s: float = spec(0.001, min=0.0001, max=0.1, unit="s")  # world step
    truth_period_s: float = spec(0.020, min=0.001, max=10.0, unit="s")  # sim/truth, 50 Hz
    # ipc1/live/*: odometry, plan, wheels and scans for live viewers (Foxglove, ROS 2), 50 Hz,
    # sent only while one is subscribed
    live_period_s: float = spec(0.020, min=0.001, max=10.0, unit="s")
    # Where in each tick each host wakes, on the machine's monotonic clock (its time modulo the
    # tick), when the hosts share one machine: in turn, not together. The world steps first and
    # its state is there when IPC-1 wakes (a fresh measurement every tick, not every other one);
    # IPC-2, whose tick thread has the lowest real-time priority, wakes when neither is busy
    # (at random phases its wake waited for both: p99 500-750 us). Not used by virtual runs.
    world_phase_s: float = spec(0.0, min=0.0, max=0.1, unit="s")
    ipc1_phase_s: float = spec(0.0003, min=0.0, max=0.1, unit="s")
    ipc2_phase_s: float = spec(0.00065, min=0.0, max=0.1, unit="s")

    def ticks(self, period_s: float) -> int:
        """A period as a whole number of servo ticks."""
        return round(period_s / self.servo_period_s)

    def check(self) -> None:
        for name in ("kinematics_period_s", "mission_period_s", "report_period_s", "live_period_s"):
            value = getattr(self, name)
            ratio = value / self.servo_period_s
            if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
                raise FieldProblem(
                    name, f"must be a whole multiple of servo_period_s ({self.servo_period_s})"
                )
        for name, tick_s in (
            ("world_phase_s", self.physics_period_s),
            ("ipc1_phase_s", self.servo_period_s),
            ("ipc2_phase_s", self.servo_period_s),
        ):
            if not getattr(self, name) < tick_s:
                raise FieldProblem(name, f"must be less than the host's tick ({tick_s} s)")


@dataclass(frozen=True, kw_only=True)
class Serial:
    """The emulated UART between IPC-2 and IPC-1."""

    baud: int = spec(115200, min=300, max=4_000_000, unit="bit/s")  # 8N1: 10 bits a byte
    down_timeout_s: float = spec(0.3, min=0.01, max=60.0, unit="s")  # no valid frame -> down
    heartbeat_period_s: float = spec(0.1, min=0.01, max=10.0, unit="s")
    retransmit_timeout_s: float = spec(0.1, min=0.001, max=10.0, unit="s")
    max_retries: int = spec(5, min=0, max=100)
    tx_queue_bytes: int = spec(4096, min=64, max=10_000_000)  # beyond: drop oldest
    chunk_bytes: int = spec(64, min=1, max=65536)  # bytes per Zenoh message at most
    max_age_s: float = spec(0.5, min=0.001, max=60.0, unit="s")  # older scans are stale


_ROS_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True, kw_only=True)
class Ros2:
    """`omnilab ros2`: how the robot looks to a ROS 2 system on rmw_zenoh (docs/ECOSYSTEM.md)."""

    router: str = spec("tcp/127.0.0.1:7447")  # the ROS side's Zenoh router: rmw_zenoh's default
    domain_id: int = spec(0, min=0, max=232)  # ROS_DOMAIN_ID
    namespace: str = spec("/")  # "/" or "/robot1": every topic under it
    node_name: str = spec("omnilab")
    odom_frame: str = spec("odom")  # /odom's frame, parent of base_frame in /tf
    base_frame: str = spec("base_link")
    world_frame: str = spec("world")  # /ground_truth's frame (the room's)

    def check(self) -> None:
        if self.router and "/" not in self.router:
            raise FieldProblem("router", f"expected a Zenoh endpoint, got {self.router!r}")
        parts = self.namespace.split("/")
        if self.namespace != "/" and (
            parts[0] or not all(_ROS_NAME.fullmatch(p) for p in parts[1:])
        ):
            raise FieldProblem(
                "namespace", f"expected '/' or like '/robot1', got {self.namespace!r}"
            )
        for name in ("node_name", "odom_frame", "base_frame", "world_frame"):
            if not _ROS_NAME.fullmatch(getattr(self, name)):
                raise FieldProblem(name, "a ROS name: letters, digits and '_', not first a digit")


@dataclass(frozen=True, kw_only=True)
class Network:
    """Zenoh: where each process listens. Loopback only unless changed on purpose."""

    robot_id: str = spec("omni1")
    # 7450.. : a ROS 2 user's Zenoh router (rmw_zenoh's zenohd) keeps its default 7447 beside us
    world: str = spec("tcp/127.0.0.1:7450")
    ipc1: str = spec("tcp/127.0.0.1:7451")
    ipc2: str = spec("tcp/127.0.0.1:7452")
    foxglove: str = spec("tcp/127.0.0.1:7453")  # `omnilab foxglove`'s session (docs/ECOSYSTEM.md)
    ros2: str = spec("tcp/127.0.0.1:7454")  # `omnilab ros2`'s session on the platform's side
    console: str = spec("")  # the console only connects by default
    # A Zenoh router for discovery (docs/LABNET.md, "two layouts"): when set, every process
    # connects to it alone and learns the others' endpoints from it (gossip), then talks to them
    # directly, so the drive bus and the serial line stay peer to peer. `omnilab router` runs one.
    router: str = spec("")
    lease_s: float = spec(1.0, min=0.1, max=60.0, unit="s")
    zenoh_config: str = spec("")  # optional JSON5 file merged in (TLS, user/password auth)
    # The drive bus between IPC-1 and the world: "shm", a shared-memory segment (world and IPC-1 on
    # one machine, as the paper's interface cards on IPC-1's bus); "zenoh", two pub/sub streams
    # (world and IPC-1 on different machines). docs/BUSES.md.
    drive_bus: Literal["shm", "zenoh"] = spec("shm")

    @property
    def endpoints(self) -> dict[str, str]:
        return {
            "world": self.world,
            "ipc1": self.ipc1,
            "ipc2": self.ipc2,
            "foxglove": self.foxglove,
            "ros2": self.ros2,
            "console": self.console,
        }

    def check(self) -> None:
        for name in (*self.endpoints, "router"):
            value = getattr(self, name)
            if value and "/" not in value:
                raise FieldProblem(
                    name, f"expected a Zenoh endpoint like 'tcp/127.0.0.1:7450', got {value!r}"
                )
        if not self.robot_id or any(c in self.robot_id for c in "/*$?# "):
            raise FieldProblem(
                "robot_id", "must be a non-empty name without '/', '*', '$', '?', '#' or spaces"
            )


@dataclass(frozen=True, kw_only=True)
class Robot:
    """The whole robot description."""

    name: str
    body: Body
    wheels: Wheels
    motor: Motor
    amplifier: Amplifier
    limits: Limits
    sonar: Sonar
    servo: Servo = spec(default_factory=Servo)
    overload: Overload = spec(default_factory=Overload)
    rates: Rates = spec(default_factory=Rates)
    serial: Serial = spec(default_factory=Serial)
    network: Network = spec(default_factory=Network)
    ros2: Ros2 = spec(default_factory=Ros2)
    mission: MissionPolicy = spec(default_factory=MissionPolicy)
    source: str = field(default="<memory>", init=False, compare=False)

    @property
    def wheel_count(self) -> int:
        return len(self.wheels.wheel)

    @cached_property
    def wheel_positions_m(self) -> np.ndarray:
        """(n, 2) wheel contact points in the body frame [m]."""
        return np.array([w.position_m for w in self.wheels.wheel], dtype=float)

    @cached_property
    def wheel_directions(self) -> np.ndarray:
        """(n, 2) unit drive directions in the body frame."""
        return np.array([w.drive_direction for w in self.wheels.wheel], dtype=float)

    @property
    def encoder_counts_per_wheel_rev(self) -> float:
        return self.wheels.encoder_counts_per_rev * self.motor.gear_ratio

    def check(self) -> None:
        if self.overload.current_limit_a >= self.motor.current_limit_a:
            # The amplifier never lets the current past its own limit: a protection limit at or
            # above it could never trip, and a blocked rotor would never be reported.
            raise FieldProblem(
                "overload.current_limit_a",
                f"{self.overload.current_limit_a} A must be below the amplifier's limit "
                f"motor.current_limit_a ({self.motor.current_limit_a} A), or it can never trip",
            )
        for i, w in enumerate(self.wheels.wheel):
            if w.distance_m > self.body.radius_m * 1.5:
                raise FieldProblem(
                    f"wheels.wheel[{i}].distance_m",
                    f"{w.distance_m} m is far outside the body (radius {self.body.radius_m} m)",
                )


def _merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_override(text: str) -> dict[str, Any]:
    """`network.world=tcp/127.0.0.1:17447` or `limits.max_speed_m_s=1.2` -> nested dict.

    The value is read as TOML where it parses (numbers, booleans, arrays) and as a string otherwise.
    """
    if "=" not in text:
        raise ConfigError(f"expected KEY=VALUE, got {text!r}", source="--set")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"expected a dotted key before '=', got {text!r}", source="--set")
    try:
        value: Any = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    nested: dict[str, Any] = {}
    cursor = nested
    parts = key.split(".")
    for part in parts[:-1]:
        cursor = cursor.setdefault(part, {})
    cursor[parts[-1]] = value
    return nested


def robot_path(name_or_path: str | Path | None) -> Path:
    """A robot file by path, or a shipped robot by name (`default`)."""
    if name_or_path is None:
        name_or_path = DEFAULT_ROBOT
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists() or "/" in str(name_or_path):
        return path
    shipped = resources.files("omnilab") / "robots" / f"{name_or_path}.toml"
    return Path(str(shipped))


def load_robot(
    name_or_path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()
) -> Robot:
    """Load and validate a robot description; raise one ConfigError naming file and key."""
    path = robot_path(name_or_path)
    data = read_toml(path)
    for text in overrides:
        data = _merge(data, parse_override(text))
    robot = load(Robot, data, source=path)
    object.__setattr__(robot, "source", str(path))
    return robot
