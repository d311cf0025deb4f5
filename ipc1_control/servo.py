"""Servo-control models (paper module i): the controller protocol, its registry, the PID's params.

One controller per wheel, scalar in and scalar out, so a user's model is a small class (`update`,
`reset`): a plugin in `omnilab.controllers`, chosen by `[servo] controller`. The registry and the
parameters are checked once, at start-up, so nothing raises inside the loop. The PID's law is
`ipc1_control.pid`, a compiled kernel; its parameters are validated here (`pid_controller`).
Units, gains and the PID: docs/IPC1.md, "Servo loop and servo control".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, Protocol, TypeVar, runtime_checkable

# saturate is here for models to import (examples/controllers): the loop saturates again anyway.
from ipc1_control.pid import PidController, saturate  # noqa: F401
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


def pid_controller(params: Mapping[str, Any], context: ControllerContext) -> PidController:
    """The ``pid`` model of one wheel: its params validated, its tracking gain derived."""
    p = load_params(PidParams, params, context)
    if p.anti_windup != "backcalc":
        kt = 0.0
    elif p.tracking_gain_1_s > 0:
        kt = p.tracking_gain_1_s
    elif p.kd > 0 and p.kp > 0:
        kt = math.sqrt(p.ki / p.kd)  # Astrom & Hagglund: Tt = sqrt(Ti Td)
    elif p.kp > 0:
        kt = p.ki / p.kp  # Tt = Ti
    else:
        raise ConfigError(
            "backcalc needs tracking_gain_1_s when kp is 0",
            source=context.robot.source,
            key="servo.params.tracking_gain_1_s",
        )
    return PidController(
        kp=p.kp,
        ki=p.ki,
        kd=p.kd,
        derivative_filter_hz=p.derivative_filter_hz,
        kff=p.kff,
        anti_windup=p.anti_windup,
        tracking_gain_1_s=kt,
        max_duty=context.max_duty,
    )


# -- the registry -------------------------------------------------------------------------------

CONTROLLERS: PluginRegistry[ControllerFactory] = PluginRegistry(
    ENTRY_POINT_GROUP, "servo controller", "servo.controller", {"pid": pid_controller}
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
