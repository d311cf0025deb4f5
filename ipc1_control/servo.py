"""Servo-control models (paper module i): the controller protocol, its registry, and the PID.

One controller per wheel, scalar in and scalar out, so a user's model is a small class (`update`,
`reset`): a plugin in `omnilab.controllers`, chosen by `[servo] controller`. The registry and the
parameters are checked once, at start-up, so nothing raises inside the loop.
Units, gains and the PID: docs/IPC1.md, "Servo loop and servo control".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, Protocol, TypeVar, runtime_checkable

from omnilab.errors import ConfigError
from omnilab.plugins import PluginRegistry
from omnilab.robot import Robot
from omnilab.schema import load, spec

ENTRY_POINT_GROUP = "omnilab.controllers"

P = TypeVar("P")


@dataclass(frozen=True)
class ControllerContext:
    """What a controller may know about the wheel it drives (fixed for the run)."""

    robot: Robot
    wheel_index: int

    @property
    def wheel_name(self) -> str:
        return self.robot.wheels.wheel[self.wheel_index].name

    @property
    def period_s(self) -> float:
        """The servo tick [s] (paper: 1 ms)."""
        return self.robot.rates.servo_period_s

    @property
    def max_duty(self) -> float:
        """Saturation of |duty| (the amplifier's)."""
        return self.robot.amplifier.max_duty

    @property
    def back_emf_duty_per_rad_s(self) -> float:
        """Duty that balances the back-EMF at 1 rad/s of WHEEL speed [duty s/rad].

        V = k_e * gear * w_wheel and duty = V / V_supply; the natural velocity feed-forward gain.
        """
        m = self.robot.motor
        return m.torque_constant_nm_a * m.gear_ratio / self.robot.amplifier.supply_voltage_v


@runtime_checkable
class Controller(Protocol):
    """A servo-control model for one wheel. Called every servo tick; must never raise or block."""

    def update(
        self, target_rad: float, measured_rad: float, target_velocity_rad_s: float, dt_s: float
    ) -> float:
        """One tick: wheel angle target and measurement [rad] -> duty in [-max_duty, max_duty]."""
        ...

    def reset(self, measured_rad: float) -> None:
        """Forget all history (integral, filters), as if starting at rest at `measured_rad`."""
        ...


ControllerFactory = Callable[[Mapping[str, Any], ControllerContext], Controller]


def load_params(cls: type[P], params: Mapping[str, Any], context: ControllerContext) -> P:
    """Validate a model's params table into its frozen dataclass; errors name servo.params.<key>."""
    return load(cls, params, source=context.robot.source, key="servo.params")


def saturate(value: float, limit: float) -> float:
    """Clamp to [-limit, limit]; NaN becomes 0 (fail safe: a bad number never reaches a motor)."""
    # Comparisons, not min/max and isfinite: this runs four times a wheel every millisecond.
    # Every comparison with NaN is False, so NaN falls through to the last line; +-inf clamp.
    if value > limit:
        return limit
    if value < -limit:
        return -limit
    return value if value == value else 0.0


# -- the built-in PID ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class PidParams:
    """``[servo] params`` of the ``pid`` model."""

    kp: float = spec(min=0.0, max=1e4, unit="duty/rad")
    ki: float = spec(min=0.0, max=1e6, unit="duty/(rad s)")
    kd: float = spec(min=0.0, max=1e3, unit="duty s/rad")
    derivative_filter_hz: float = spec(50.0, min=0.0, max=1e5, unit="Hz")  # 0: no filter
    kff: float = spec(0.0, min=0.0, max=1e3, unit="duty s/rad")  # velocity feed-forward
    anti_windup: Literal["clamp", "backcalc", "none"] = spec("clamp")
    # Back-calculation tracking gain 1/Tt [1/s]; 0: Tt = sqrt(Ti Td) (Astrom), or Ti without kd.
    tracking_gain_1_s: float = spec(0.0, min=0.0, max=1e6, unit="1/s")


class PidController:
    """PID position loop of one wheel with saturation, anti-windup and a filtered derivative.

    duty = sat( kp e + I - kd w_f + kff w_ref ),  e = target - measured,
    w_f = low-passed d(measured)/dt (first order, cut-off derivative_filter_hz), I = integral ki e.
    """

    def __init__(self, params: Mapping[str, Any], context: ControllerContext):
        p = load_params(PidParams, params, context)
        self.params = p
        self.max_duty = context.max_duty
        self._integral = 0.0  # duty
        self._last_measured: float | None = None
        self._velocity_f = 0.0  # filtered wheel speed [rad/s]
        # Derivative low-pass time constant [s], fixed by the params (0: no filter).
        self._tau_s = (
            1.0 / (2.0 * math.pi * p.derivative_filter_hz) if p.derivative_filter_hz > 0 else 0.0
        )
        if p.anti_windup == "backcalc":
            if p.tracking_gain_1_s > 0:
                self._kt = p.tracking_gain_1_s
            elif p.kd > 0 and p.kp > 0:
                self._kt = math.sqrt(p.ki / p.kd)  # Astrom & Hagglund: Tt = sqrt(Ti Td)
            elif p.kp > 0:
                self._kt = p.ki / p.kp  # Tt = Ti
            else:
                raise ConfigError(
                    "backcalc needs tracking_gain_1_s when kp is 0",
                    source=context.robot.source,
                    key="servo.params.tracking_gain_1_s",
                )
        else:
            self._kt = 0.0
        self.last_terms = (0.0, 0.0, 0.0, 0.0)  # P, I, D, FF of the last tick [duty], for plots

    def reset(self, measured_rad: float) -> None:
        self._integral = 0.0
        self._last_measured = measured_rad
        self._velocity_f = 0.0

    def update(
        self, target_rad: float, measured_rad: float, target_velocity_rad_s: float, dt_s: float
    ) -> float:
        p = self.params
        if not (math.isfinite(target_rad) and math.isfinite(measured_rad)) or dt_s <= 0:
            return 0.0  # fail safe: bad input never drives a motor
        if self._last_measured is None:
            self._last_measured = measured_rad
        raw_velocity = (measured_rad - self._last_measured) / dt_s
        self._last_measured = measured_rad
        if p.derivative_filter_hz > 0:
            alpha = dt_s / (dt_s + self._tau_s)  # backward-Euler first-order low-pass
            self._velocity_f += alpha * (raw_velocity - self._velocity_f)
        else:
            self._velocity_f = raw_velocity
        error = target_rad - measured_rad
        p_term = p.kp * error
        d_term = -p.kd * self._velocity_f
        ff_term = p.kff * target_velocity_rad_s if math.isfinite(target_velocity_rad_s) else 0.0
        increment = p.ki * error * dt_s
        unsat = p_term + self._integral + increment + d_term + ff_term
        duty = saturate(unsat, self.max_duty)
        if p.anti_windup == "clamp":
            # Integrate only when that does not push further into saturation.
            if unsat == duty or (unsat > duty) != (increment > 0):
                self._integral += increment
        elif p.anti_windup == "backcalc":
            self._integral += increment + self._kt * (duty - unsat) * dt_s
        else:
            self._integral += increment
        self.last_terms = (p_term, self._integral, d_term, ff_term)
        return duty


# -- the registry -------------------------------------------------------------------------------

CONTROLLERS: PluginRegistry[ControllerFactory] = PluginRegistry(
    ENTRY_POINT_GROUP, "servo controller", "servo.controller", {"pid": PidController}
)


def register_controller(name: str, factory: ControllerFactory) -> None:
    """Register a model in code (tests, notebooks); packages use the entry-point group instead."""
    CONTROLLERS.register(name, factory)


def available_controllers() -> list[str]:
    """Every model name a robot file may select, sorted."""
    return CONTROLLERS.available()


def controller_factory(name: str, *, source: str | None = None) -> ControllerFactory:
    """Find a model by name: built-in, registered in code, or an installed entry point."""
    return CONTROLLERS.factory(name, source=source)


def make_controllers(robot: Robot) -> list[Controller]:
    """One controller per wheel, as the robot description selects. Raises ConfigError."""
    name = robot.servo.controller
    controllers: list[Controller] = []
    for index in range(robot.wheel_count):
        context = ControllerContext(robot=robot, wheel_index=index)
        controller = CONTROLLERS.make(
            name,
            robot.servo.params,
            context,
            source=robot.source,
            params_key="servo.params",
            methods=("update", "reset"),
            signature="update(target_rad, measured_rad, target_velocity_rad_s, dt_s) and "
            "reset(measured_rad)",
        )
        controllers.append(controller)
    return controllers
