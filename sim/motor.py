"""The drive train of each wheel: PWM amplifier, DC motor, gearbox, wheel, encoder.

Pure model (no pymunk): the plant hands it the traction force each wheel's tyre exerts on the
floor and gets back the wheel speeds, so the same code is checked alone against the motor
equations. Per wheel, with duty u, supply Vs, resistance R, torque constant k (= back-EMF
constant in SI), gear ratio N, efficiency eta, shaft viscous friction b, wheel radius r_w:

    V   = clamp(u, +-max_duty) * Vs                          amplifier (PWM average voltage)
    i   = clamp((V - k N w) / R, +-I_limit)                  armature, inductance neglected
    J w' = eta N (k i - b N w) - F r_w                       wheel, J = J_wheel + J_rotor N^2

The inductance is left out because its time constant L/R (typically 0.1..1 ms for a motor of this
size) is at or below the physics step; the amplifier's current limit is the clamp on i. With
u = 0 the H-bridge shorts the motor (V = 0), so back-EMF brakes the wheel, as on real hardware.
The motor side is explicit Euler (stable while dt < 2 J / c, c = eta N^2 (k^2 / R + b) the
electrical damping at the wheel: 26 ms for the default robot). The plant couples the tyre to
the wheel implicitly (see sim/plant.py), because the tyre is far stiffer than the motor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from omnilab.robot import Robot


@dataclass(frozen=True)
class MotorParams:
    """The numbers of one drive train, gathered from the robot description."""

    supply_voltage_v: float
    max_duty: float
    resistance_ohm: float
    torque_constant_nm_a: float
    current_limit_a: float
    gear_ratio: float
    gear_efficiency: float
    viscous_friction_nm_s: float  # at the motor shaft
    inertia_kg_m2: float  # at the wheel: J_wheel + J_rotor N^2
    wheel_radius_m: float
    counts_per_motor_rev: int

    @classmethod
    def from_robot(cls, robot: Robot) -> MotorParams:
        m = robot.motor
        return cls(
            supply_voltage_v=robot.amplifier.supply_voltage_v,
            max_duty=robot.amplifier.max_duty,
            resistance_ohm=m.resistance_ohm,
            torque_constant_nm_a=m.torque_constant_nm_a,
            current_limit_a=m.current_limit_a,
            gear_ratio=m.gear_ratio,
            gear_efficiency=m.gear_efficiency,
            viscous_friction_nm_s=m.viscous_friction_nm_s,
            inertia_kg_m2=robot.wheels.inertia_kg_m2 + m.rotor_inertia_kg_m2 * m.gear_ratio**2,
            wheel_radius_m=robot.wheels.radius_m,
            counts_per_motor_rev=robot.wheels.encoder_counts_per_rev,
        )

    def voltage_v(self, duty: float) -> float:
        """Amplifier output for a duty (saturating at max_duty)."""
        # max(-m, min(m, duty)) by comparisons (cheaper; `not <=` gives m for NaN, as min did)
        m = self.max_duty
        if not duty <= m:
            duty = m
        elif duty < -m:
            duty = -m
        return duty * self.supply_voltage_v

    def free_speed_rad_s(self, duty: float) -> float:
        """Steady wheel speed with no load: k i = b w_m and i = (V - k w_m) / R give
        w_m = k V / (k^2 + b R); the wheel turns N times slower. Valid while |i| < I_limit."""
        k, r, b = self.torque_constant_nm_a, self.resistance_ohm, self.viscous_friction_nm_s
        return k * self.voltage_v(duty) / (k * k + b * r) / self.gear_ratio

    def stall_current_a(self, duty: float) -> float:
        """Current with the wheel held still: V / R, limited by the amplifier."""
        i = self.voltage_v(duty) / self.resistance_ohm
        return max(-self.current_limit_a, min(self.current_limit_a, i))

    def stable_step_s(self) -> float:
        """Explicit Euler is stable below 2 J / c, c the electrical damping at the wheel."""
        c = (
            self.gear_efficiency
            * self.gear_ratio**2
            * (self.torque_constant_nm_a**2 / self.resistance_ohm + self.viscous_friction_nm_s)
        )
        return 2.0 * self.inertia_kg_m2 / c


class DriveTrain:
    """The n drive trains of the robot: wheel speeds, angles and currents, stepped together."""

    def __init__(self, params: MotorParams, n: int):
        self.p = params
        self.n = n
        self.speed_rad_s = [0.0] * n  # wheel speed, positive drives along the wheel direction
        self.angle_rad = [0.0] * n  # wheel angle since start
        self.current_a = [0.0] * n
        self.duty = [0.0] * n  # written by set_duties only (it also sets the voltages)
        self._voltage_v = [0.0] * n  # amplifier output for each duty, constant between commands
        # Constants of the torque equation, gathered once: the plant asks for a torque per wheel
        # per physics substep (several thousand times a simulated second).
        self._torque_gain = params.gear_efficiency * params.gear_ratio  # eta N
        self._counts_per_rad = params.counts_per_motor_rev * params.gear_ratio / (2.0 * math.pi)

    def set_duties(self, duties: Sequence[float]) -> None:
        """Duties in [-1, 1] (the amplifier saturates them); missing wheels get 0, NaN gets 0."""
        given, voltage_v = len(duties), self.p.voltage_v
        for i in range(self.n):
            d = float(duties[i]) if i < given else 0.0
            d = d if math.isfinite(d) else 0.0
            self.duty[i] = d
            self._voltage_v[i] = voltage_v(d)

    def motor_torque_nm(self, i: int) -> float:
        """Torque of motor i at its wheel now [N m]; records its current."""
        p = self.p
        k, limit_a = p.torque_constant_nm_a, p.current_limit_a
        w_motor = p.gear_ratio * self.speed_rad_s[i]
        current = (self._voltage_v[i] - k * w_motor) / p.resistance_ohm
        # The amplifier's current limit, as max(-I, min(I, i)) but cheaper on this hot path
        # (`not <=` keeps min's answer for NaN: the limit).
        if not current <= limit_a:
            current = limit_a
        elif current < -limit_a:
            current = -limit_a
        self.current_a[i] = current
        return self._torque_gain * (k * current - p.viscous_friction_nm_s * w_motor)

    def advance(self, i: int, torque_nm: float, dt: float) -> None:
        """Integrate wheel i under a net torque at the wheel [N m] for dt [s]."""
        speed = self.speed_rad_s[i] + torque_nm / self.p.inertia_kg_m2 * dt
        self.speed_rad_s[i] = speed
        self.angle_rad[i] += speed * dt

    def step(self, traction_n: Sequence[float], dt: float) -> None:
        """Advance by dt [s] with each tyre pushing the floor with traction_n[i] [N]."""
        for i in range(self.n):
            torque = self.motor_torque_nm(i) - traction_n[i] * self.p.wheel_radius_m
            self.advance(i, torque, dt)

    def encoder_counts(self) -> tuple[int, ...]:
        """Counts at the motor shaft, quantised (floor) like a real counter."""
        scale = self._counts_per_rad
        return tuple([math.floor(a * scale) for a in self.angle_rad])

    def rim_speed_m_s(self, i: int) -> float:
        return self.speed_rad_s[i] * self.p.wheel_radius_m
