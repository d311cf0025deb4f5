"""Cost and accuracy of the motion core: planning, interpolation, odometry.

Figures and the limit each one chases:
- planning a motion [ms] vs the 10 ms mission period it must fit in (the user mission plans);
- one interpolation step (displacement of the next period) [us] vs the 10 ms kinematics period;
- one odometer update [us] vs the 1 ms servo tick;
- quantisation cost: planned duration minus the continuous trapezoid's [periods] vs its bound of 3;
- odometer drift after 10 s of a constant twist on 1 ms ticks [m]: exact arc vs Euler integration.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from bench import bench_main, percentiles
from ipc1_control.kinematics import Odometer, OmniKinematics
from missions.planning import (
    Interpolator,
    MotionLimits,
    Plan,
    plan_arc,
    plan_line,
    plan_rotate,
    trapezoid,
)
from omnilab.geometry import Pose2D, Twist
from omnilab.robot import load_robot


def _time_us(fn: Callable[[], object], repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e6
    return out


def run(quick: bool) -> dict[str, Any]:
    robot = load_robot()
    limits = MotionLimits.defaults(robot)
    period_s = robot.rates.kinematics_period_s
    start = Pose2D(0.1, -0.2, 0.3)
    repeats = 50 if quick else 500
    planners: dict[str, Callable[[], Plan]] = {
        "line_2m": lambda: plan_line(start, (1.8, 0.9), limits, period_s),
        "goto_2m": lambda: plan_line(start, (1.8, 0.9), limits, period_s, heading_rad=2.0),
        "rotate_2pi": lambda: plan_rotate(start, 2 * math.pi, limits, period_s),
        "arc_pi": lambda: plan_arc(start, (0.0, 0.5), math.pi, limits, period_s),
        "arc_rotate_pi": lambda: plan_arc(start, (0.0, 0.5), math.pi, limits, period_s, True),
    }
    plan_ms = {name: percentiles(_time_us(fn, repeats) / 1e3) for name, fn in planners.items()}

    # One interpolation step, over whole plans (every period of every kind).
    step_us: list[float] = []
    for fn in planners.values():
        interp = Interpolator(fn())
        while not interp.done:
            t0 = time.perf_counter()
            interp.next_displacement()
            step_us.append((time.perf_counter() - t0) * 1e6)

    kin = OmniKinematics.from_robot(robot)
    odo = Odometer(kin, start)
    increments = kin.inverse_displacement(0.0003, 0.0001, 0.0005)
    odo_us = _time_us(lambda: odo.update(increments), 2000 if quick else 20000)

    # Quantisation overhead over random moves.
    rng = np.random.default_rng(1)
    extra = []
    for d in rng.uniform(0.001, 5.0, 200 if quick else 2000):
        p = trapezoid(d, limits.speed_m_s, limits.accel_m_s2, period_s)
        v, a = limits.speed_m_s, limits.accel_m_s2
        t_cont = 2 * math.sqrt(d / a) if d < v * v / a else d / v + v / a
        extra.append(p.duration_s / period_s - t_cont / period_s)

    # Drift: constant twist for 10 s at the servo tick, exact (se2_exp) vs Euler in world frame.
    twist, tick_s, duration_s = Twist(0.3, 0.1, 0.8), robot.rates.servo_period_s, 10.0
    steps = round(duration_s / tick_s)
    exact = Odometer(kin, Pose2D(0.0, 0.0, 0.0))
    inc = kin.inverse(twist) * tick_s
    x = y = h = 0.0
    for _ in range(steps):
        exact.update(inc)
        x += (math.cos(h) * twist.vx_m_s - math.sin(h) * twist.vy_m_s) * tick_s
        y += (math.sin(h) * twist.vx_m_s + math.cos(h) * twist.vy_m_s) * tick_s
        h += twist.omega_rad_s * tick_s
    w = twist.omega_rad_s  # closed form: rotation by w t about the centre (-vy/w, vx/w)
    cx, cy = -twist.vy_m_s / w, twist.vx_m_s / w
    c, s = math.cos(w * duration_s), math.sin(w * duration_s)
    tx, ty = cx + c * (-cx) - s * (-cy), cy + s * (-cx) + c * (-cy)
    exact_err = math.hypot(exact.pose.x_m - tx, exact.pose.y_m - ty)
    euler_err = math.hypot(x - tx, y - ty)

    steps_all = percentiles(step_us)
    odo_all = percentiles(odo_us)
    return {
        "plan_ms": plan_ms,
        "limit_mission_period_ms": robot.rates.mission_period_s * 1e3,
        "interpolation_step_us": steps_all,
        "limit_kinematics_period_us": period_s * 1e6,
        "odometer_update_us": odo_all,
        "limit_servo_tick_us": tick_s * 1e6,
        "quantisation_extra_periods": percentiles(extra),
        "limit_quantisation_extra_periods": 3,
        "odometer_drift_10s_exact_m": exact_err,
        "odometer_drift_10s_euler_m": euler_err,
    }


if __name__ == "__main__":
    bench_main(run, "planning")
