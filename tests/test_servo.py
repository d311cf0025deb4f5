"""Servo-control models (paper module i): PID on a DC-motor plant, plugins, the per-tick servo step.

The plant is the DC motor of the default robot, written here from the physics, not from sim/:
    J dw/dt = k i - b w - tau_load / G,   i = (V - k w) / R,   V = duty * V_supply
at the motor shaft (w motor speed), J = rotor inertia + wheel inertia / G^2, wheel angle = motor
angle / G. No inductance (the electrical time constant is far below a 1 ms tick).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest

from ipc1_control.bases import PeriodDisplacement
from ipc1_control.servo import (
    ENTRY_POINT_GROUP,
    ControllerContext,
    PidController,
    available_controllers,
    make_controllers,
    pid_controller,
)
from ipc1_control.servo_loop import ServoLoop
from omnilab.errors import ConfigError
from omnilab.geometry import Pose2D
from omnilab.robot import Robot, Servo

FFPID_DIR = Path(__file__).resolve().parent.parent / "examples" / "controllers" / "omnilab-ffpid"


class MotorPlant:
    """One wheel's DC motor + gearbox, integrated with sub-steps inside each servo tick."""

    def __init__(self, robot: Robot, load_torque_nm: float = 0.0, substeps: int = 10):
        m = robot.motor
        self.k = m.torque_constant_nm_a  # [N m/A] = [V s/rad]
        self.r = m.resistance_ohm
        self.b = m.viscous_friction_nm_s
        self.gear = m.gear_ratio
        self.j = m.rotor_inertia_kg_m2 + robot.wheels.inertia_kg_m2 / self.gear**2
        self.v_supply = robot.amplifier.supply_voltage_v
        self.load_nm = load_torque_nm  # at the wheel
        self.substeps = substeps
        self.w_motor = 0.0  # [rad/s]
        self.angle_wheel = 0.0  # [rad]
        self.current = 0.0  # [A]

    def step(self, duty: float, dt_s: float) -> float:
        h = dt_s / self.substeps
        voltage = duty * self.v_supply
        for _ in range(self.substeps):
            self.current = (voltage - self.k * self.w_motor) / self.r
            torque = self.k * self.current - self.b * self.w_motor - self.load_nm / self.gear
            self.w_motor += h * torque / self.j
            self.angle_wheel += h * self.w_motor / self.gear
        return self.angle_wheel


def with_servo(robot: Robot, controller: str, params: Mapping[str, object]) -> Robot:
    """The robot with another [servo] table, still naming its file in errors."""
    out = dataclasses.replace(robot, servo=Servo(controller=controller, params=dict(params)))
    object.__setattr__(out, "source", robot.source)  # `source` is not an init field
    return out


def pid(robot: Robot, **params: object) -> PidController:
    base: dict[str, object] = dict(robot.servo.params)
    base.update(params)
    return pid_controller(base, ControllerContext(robot=robot, wheel_index=0))


def run_step(
    robot: Robot, controller: PidController, target: float, seconds: float, load_nm: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Closed loop on the plant; returns (wheel angles, duties) per tick."""
    plant = MotorPlant(robot, load_nm)
    dt = robot.rates.servo_period_s
    n = round(seconds / dt)
    angles, duties = np.zeros(n), np.zeros(n)
    measured = 0.0
    controller.reset(measured)
    for k in range(n):
        duty = controller.update(target, measured, 0.0, dt)
        measured = plant.step(duty, dt)
        angles[k], duties[k] = measured, duty
    return angles, duties


# -- PID ---------------------------------------------------------------------------------------


def test_pid_converges_to_a_step_with_zero_error_under_load_and_never_exceeds_max_duty(
    robot: Robot,
) -> None:
    # A constant load torque opposing the motion (0.3 N m at the wheel) needs, at rest,
    # i = 0.3 / (G k) = 0.3 A, V = i R = 0.6 V, duty = 0.6 / 24 = 0.025. With P alone the loop
    # settles where kp e = 0.025, e = 0.0125 rad (default kp 2). The integral removes it.
    load = 0.3
    kp = robot.servo.params["kp"]
    duty_hold = (abs(load) / (robot.motor.gear_ratio * robot.motor.torque_constant_nm_a)) * (
        robot.motor.resistance_ohm / robot.amplifier.supply_voltage_v
    )
    angles, duties = run_step(robot, pid(robot), target=1.0, seconds=3.0, load_nm=load)
    max_duty = robot.amplifier.max_duty
    assert np.max(np.abs(duties)) <= max_duty + 1e-12
    assert np.max(np.abs(duties)) == pytest.approx(max_duty)  # kp * 1 rad = 2 > 0.95: saturated
    assert abs(1.0 - angles[-1]) < 1e-4  # zero steady-state error (well below 0.0125)
    assert duties[-1] == pytest.approx(duty_hold, rel=0.02)  # what holds the load is the integral

    p_angles, _ = run_step(robot, pid(robot, ki=0.0), target=1.0, seconds=3.0, load_nm=load)
    assert 1.0 - p_angles[-1] == pytest.approx(duty_hold / kp, rel=0.02)


def overshoot(robot: Robot, anti_windup: str, target: float = 20.0) -> float:
    angles, duties = run_step(robot, pid(robot, anti_windup=anti_windup), target, seconds=8.0)
    assert np.max(np.abs(duties)) <= robot.amplifier.max_duty + 1e-12
    assert abs(angles[-1] - target) < 1e-3  # every variant gets there in the end
    return float(angles.max() - target)


def test_anti_windup_bounds_the_overshoot_after_a_long_saturation(robot: Robot) -> None:
    # A 20 rad step saturates the duty for about a second (no-load wheel speed at 0.95 duty:
    # w = k V / (R b + k^2) / G ~ 22 rad/s). Without anti-windup the integral collects
    # ki * (area of the error) ~ 5 * 20 * 1 / 2 = 50 duty while saturated and can only unwind
    # through an equal negative error area: an overshoot of several rad. With conditional
    # integration the integral stays near 0 and the loop leaves saturation with the P + D terms
    # only; at ~22 rad/s the braking distance under full reverse duty is about
    # w^2 / (2 (K 0.95 + a w)) ~ 0.25 rad < e at leaving saturation (0.95 / kp = 0.475 rad), so the
    # overshoot is small. Back-calculation pulls the integral toward the value that just
    # desaturates the output (tracking time sqrt(Ti Td)): also bounded.
    wound = overshoot(robot, "none")
    clamped = overshoot(robot, "clamp")
    backcalc = overshoot(robot, "backcalc")
    assert wound > 1.0
    assert clamped < 0.1
    assert backcalc < 0.1
    assert wound > 10 * max(clamped, backcalc, 1e-3)


def test_derivative_filter_attenuates_a_step_of_measurement_noise(robot: Robot) -> None:
    # Only the derivative acts (kp = ki = 0). A one-sample glitch of delta on the measurement gives
    # a raw derivative delta / dt; the first-order filter passes alpha of it on that tick,
    # alpha = dt / (dt + tau), tau = 1 / (2 pi f_c), then decays by (1 - alpha) a tick.
    dt = robot.rates.servo_period_s
    kd, fc, delta = 0.02, 50.0, 0.01
    tau = 1.0 / (2.0 * math.pi * fc)
    alpha = dt / (dt + tau)

    def response(filter_hz: float) -> list[float]:
        c = pid(robot, kp=0.0, ki=0.0, kd=kd, derivative_filter_hz=filter_hz)
        c.reset(0.0)
        out = [c.update(0.0, 0.0, 0.0, dt) for _ in range(5)]
        out.append(c.update(0.0, delta, 0.0, dt))  # the step
        out += [c.update(0.0, delta, 0.0, dt) for _ in range(3)]
        return out

    raw = response(0.0)
    filtered = response(fc)
    assert raw[5] == pytest.approx(-kd * delta / dt)  # -0.2 duty
    assert raw[6] == pytest.approx(0.0)
    assert filtered[5] == pytest.approx(-kd * delta / dt * alpha)
    assert filtered[6] == pytest.approx(-kd * delta / dt * alpha * (1 - alpha))
    assert abs(filtered[5]) < 0.3 * abs(raw[5])  # alpha ~ 0.24 at 50 Hz and 1 ms


def test_derivative_on_measurement_gives_no_kick_on_a_target_step(robot: Robot) -> None:
    c = pid(robot, ki=0.0)
    c.reset(0.0)
    dt = robot.rates.servo_period_s
    kp = robot.servo.params["kp"]
    assert c.update(0.1, 0.0, 0.0, dt) == pytest.approx(kp * 0.1)  # P only: no derivative spike


def test_velocity_feed_forward_adds_kff_times_target_speed(robot: Robot) -> None:
    c = pid(robot, kp=0.0, ki=0.0, kd=0.0, kff=0.04)
    c.reset(0.0)
    assert c.update(0.0, 0.0, 10.0, 0.001) == pytest.approx(0.4)


@pytest.mark.parametrize(
    ("params", "key", "words"),
    [
        ({"kp": 1.0, "ki": 1.0, "kd": 0.0, "kq": 1.0}, "servo.params.kq", "unknown key"),
        ({"ki": 1.0, "kd": 0.0}, "servo.params.kp", "missing"),
        ({"kp": -1.0, "ki": 1.0, "kd": 0.0}, "servo.params.kp", "at least 0"),
        ({"kp": "big", "ki": 1.0, "kd": 0.0}, "servo.params.kp", "expected a number"),
        (
            {"kp": 1.0, "ki": 1.0, "kd": 0.0, "anti_windup": "maybe"},
            "servo.params.anti_windup",
            "one of",
        ),
    ],
)
def test_bad_pid_params_name_the_key(
    robot: Robot, params: dict[str, object], key: str, words: str
) -> None:
    bad = with_servo(robot, "pid", params)
    with pytest.raises(ConfigError) as info:
        make_controllers(bad)
    assert info.value.key == key
    assert words in str(info.value)
    assert "default.toml" in str(info.value)


def test_unknown_controller_names_the_key_and_lists_known_ones(robot: Robot) -> None:
    bad = with_servo(robot, "pidd", {})
    with pytest.raises(ConfigError) as info:
        make_controllers(bad)
    assert info.value.key == "servo.controller"
    assert "pidd" in str(info.value)
    assert "pid" in str(info.value).split("known servo controllers:")[1]


@pytest.fixture
def ffpid_installed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """Install the example package the way pip would: a dist-info with its entry points.

    The entry point is read from the example's own pyproject.toml, so this also checks that file.
    """
    project = tomllib.loads((FFPID_DIR / "pyproject.toml").read_text())
    eps = project["project"]["entry-points"][ENTRY_POINT_GROUP]
    dist = tmp_path / "omnilab_ffpid-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: omnilab-ffpid\nVersion: 0.1.0\n")
    lines = [f"[{ENTRY_POINT_GROUP}]"] + [f"{name} = {value}" for name, value in eps.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(FFPID_DIR))
    monkeypatch.delitem(sys.modules, "omnilab_ffpid", raising=False)
    return "ffpid"


def test_user_controller_is_found_by_entry_point_and_selected_by_config(
    robot: Robot, ffpid_installed: str
) -> None:
    assert ffpid_installed in available_controllers()
    params = {"kp": 2.0, "ki": 5.0, "kd": 0.02}
    chosen = with_servo(robot, "ffpid", params)
    controllers = make_controllers(chosen)
    assert len(controllers) == robot.wheel_count
    assert type(controllers[0]).__module__ == "omnilab_ffpid"
    # Its feed-forward is the back-EMF duty: k G / V_supply per rad/s of wheel speed.
    c = controllers[0]
    c.reset(0.0)
    w = 10.0
    expected = robot.motor.torque_constant_nm_a * robot.motor.gear_ratio / 24.0 * w
    duty = c.update(0.0, 0.0, w, 0.001)  # zero error; kd acts on (w_ref - filtered speed 0)
    assert duty == pytest.approx(expected + params["kd"] * w)

    bad = with_servo(robot, "ffpid", {"kp": 1, "kz": 2})
    with pytest.raises(ConfigError) as info:
        make_controllers(bad)
    assert info.value.key == "servo.params.kz"


def test_user_feed_forward_tracks_a_ramp_closer_than_plain_pid(
    robot: Robot, ffpid_installed: str
) -> None:
    # Cruise at 10 rad/s at the wheel (0.5 m/s rim speed). Plain PID must build the back-EMF duty
    # k G w / V = 0.42 from the error and the integral, so it lags by ~0.42 / kp ~ 0.2 rad at
    # first; feed-forward supplies it directly and leaves only acceleration and friction.
    params = {"kp": 2.0, "ki": 5.0, "kd": 0.02}
    dt = robot.rates.servo_period_s
    w = 10.0

    def peak_error(controller: str) -> float:
        chosen = with_servo(robot, controller, params)
        c = make_controllers(chosen)[0]
        plant = MotorPlant(robot)
        c.reset(0.0)
        measured, worst = 0.0, 0.0
        for k in range(1, 1001):
            target = w * k * dt
            duty = c.update(target, measured, w, dt)
            measured = plant.step(duty, dt)
            worst = max(worst, abs(target - measured))
        return worst

    pid_peak, ff_peak = peak_error("pid"), peak_error("ffpid")
    assert pid_peak > 0.1
    assert ff_peak < 0.5 * pid_peak


# -- the servo step ----------------------------------------------------------------------------


def paper_wheel_increments(robot: Robot, dx: float, dy: float, dtheta: float) -> np.ndarray:
    """Paper section 5, all +l_i: R q1 = -(sqrt3/2) dx + dy/2 + l dth, R q2 = -dy + l dth, ..."""
    r = robot.wheels.radius_m
    ls = [w.distance_m for w in robot.wheels.wheel]
    s3 = math.sqrt(3.0) / 2.0
    return np.array(
        [
            (-s3 * dx + 0.5 * dy + ls[0] * dtheta) / r,
            (-dy + ls[1] * dtheta) / r,
            (s3 * dx + 0.5 * dy + ls[2] * dtheta) / r,
        ]
    )


class PerfectPlant:
    """measured = target: the encoder reports exactly the commanded wheel angle (float counts)."""

    def __init__(self, loop: ServoLoop):
        self.loop = loop
        self.counts = np.zeros(3)

    def follow(self) -> None:
        self.counts = np.asarray(self.loop.targets_rad) / self.loop.rad_per_count


def test_targets_advance_by_the_period_wheel_increments_in_ten_equal_parts(robot: Robot) -> None:
    loop = ServoLoop.from_robot(robot)
    assert loop.subdivisions == 10
    d = PeriodDisplacement(1, 0.004, -0.002, 0.01)
    expected = paper_wheel_increments(robot, 0.004, -0.002, 0.01)
    counts = np.zeros(3)
    loop.tick(counts, PeriodDisplacement.rest(0))  # at rest: targets = measured = 0
    start = np.array(loop.targets_rad)
    steps = []
    for _ in range(10):
        before = np.array(loop.targets_rad)
        loop.tick(counts, d)
        steps.append(np.array(loop.targets_rad) - before)
    np.testing.assert_allclose(np.array(loop.targets_rad) - start, expected, rtol=1e-12, atol=1e-15)
    for s in steps:
        np.testing.assert_allclose(s, expected / 10, rtol=1e-12)
    # No new period: the targets hold (stale command = zero velocity).
    held = np.array(loop.targets_rad)
    out = loop.tick(counts, d)
    np.testing.assert_array_equal(out.target_rad, held)
    np.testing.assert_array_equal(out.target_velocity_rad_s, np.zeros(3))


def test_perfect_plant_makes_the_odometer_retrace_a_commanded_circle(robot: Robot) -> None:
    # Constant body twist (v, 0, omega) from the origin, heading 0: a counter-clockwise circle of
    # radius r = v / omega centred at (0, r): x = r sin(phi), y = r (1 - cos(phi)), heading = phi.
    v, omega = 0.3, 0.6  # r = 0.5 m; one turn = 2 pi / 0.6 = 10.47 s
    period = robot.rates.kinematics_period_s
    loop = ServoLoop.from_robot(robot)
    plant = PerfectPlant(loop)
    r = v / omega
    periods = math.ceil(2 * math.pi / omega / period)
    worst = 0.0
    for p in range(1, periods + 1):
        d = PeriodDisplacement(p, v * period, 0.0, omega * period)
        for _ in range(10):
            loop.tick(plant.counts, d)
            plant.follow()
        loop.tick(plant.counts, d)  # the measurement of the last part arrives one tick later
        plant.follow()
        pose = loop.pose
        phi = omega * period * p
        worst = max(
            worst,
            math.hypot(pose.x_m - r * math.sin(phi), pose.y_m - r * (1 - math.cos(phi))),
            abs(math.remainder(pose.heading_rad - phi, 2 * math.pi)),
        )
        # (the extra tick carries no new target: the period is fully output)
    assert worst < 1e-9
    assert loop.odometer.distance_m == pytest.approx(v * period * periods, rel=1e-9)


def test_set_pose_moves_the_odometer(robot: Robot) -> None:
    loop = ServoLoop.from_robot(robot)
    loop.tick(np.zeros(3), PeriodDisplacement.rest())
    loop.set_pose(Pose2D(1.0, 2.0, 0.5))
    out = loop.tick(np.zeros(3), PeriodDisplacement.rest())
    assert out.pose == Pose2D(1.0, 2.0, 0.5)


def test_disabled_loop_sends_zero_and_resumes_without_a_jump(robot: Robot) -> None:
    loop = ServoLoop.from_robot(robot)
    loop.tick(np.zeros(3), PeriodDisplacement.rest())
    loop.disable()
    # The wheels are pushed by hand while disabled: duties stay 0, targets follow.
    counts = np.array([1000.0, -500.0, 250.0])
    out = loop.tick(counts, PeriodDisplacement(1, 0.01, 0.0, 0.0))
    np.testing.assert_array_equal(out.duty, np.zeros(3))
    np.testing.assert_allclose(out.following_error_rad, np.zeros(3))
    loop.enable()
    out = loop.tick(counts, PeriodDisplacement(1, 0.01, 0.0, 0.0))
    np.testing.assert_allclose(out.following_error_rad, np.zeros(3))
    np.testing.assert_allclose(out.duty, np.zeros(3), atol=1e-12)


def test_a_landing_ramps_the_targets_to_rest_and_drives_every_tick(robot: Robot) -> None:
    # land(v, T): n = ceil(T / tick) ticks, tick j moves the targets by v (n - 1 - j) / n tick,
    # so over the ramp they move by v tick (n - 1) / 2 and then stand; every tick closes the
    # loop (finite duties, the wheels driven towards the moving targets).
    loop = ServoLoop.from_robot(robot)
    counts = np.zeros(3)
    loop.tick(counts, PeriodDisplacement.rest())
    v = (2.0, -1.0, 0.5)  # [rad/s]
    tick_s = loop.tick_s
    loop.land(v, 0.05)
    n = math.ceil(0.05 / tick_s - 1e-9)
    assert loop.landing and n == 50
    outs = [loop.tick(counts, PeriodDisplacement.rest()) for _ in range(n)]
    assert not loop.landing
    moved = np.array(loop.targets_rad)
    np.testing.assert_allclose(moved, np.array(v) * tick_s * (n - 1) / 2, rtol=1e-12)
    for j, out in enumerate(outs):
        np.testing.assert_allclose(
            out.target_velocity_rad_s, np.array(v) * (n - 1 - j) / n, rtol=1e-12, atol=1e-15
        )
        assert np.all(np.isfinite(out.duty)) and np.all(np.sign(out.duty) == np.sign(v))
    after = loop.tick(counts, PeriodDisplacement.rest())
    np.testing.assert_array_equal(after.target_rad, moved)  # at rest


class RecordingController:
    """A controller that records what the loop gives it (target, measured, dt) and answers 0."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, float, float]] = []

    def update(
        self, target_rad: float, measured_rad: float, target_velocity_rad_s: float, dt_s: float
    ) -> float:
        self.calls.append((target_rad, measured_rad, dt_s))
        return 0.1 * len(self.calls)  # a new duty each call: a held one is told apart

    def reset(self, measured_rad: float) -> None:
        return None


def _recording_loop(robot: Robot) -> tuple[ServoLoop, list[RecordingController]]:
    controllers = [RecordingController() for _ in range(3)]
    loop = ServoLoop.from_robot(robot, controllers)
    loop.tick(np.zeros(3), PeriodDisplacement.rest(0))  # at rest: targets = measured = 0
    return loop, controllers


def test_the_targets_follow_the_worlds_time_not_ipc1s_ticks(robot: Robot) -> None:
    # One period of 10 equal parts p (the paper's subdivision). The world's counts move on by
    # the ticks given (0: the same state again); after T of IPC-1's ticks and W of the world's
    # the targets are W parts on (W <= T: the plan has them) and lag_ticks = T - W. The
    # controllers run only on a new measurement, with dt = the world time since they last ran.
    loop, controllers = _recording_loop(robot)
    d = PeriodDisplacement(1, 0.004, -0.002, 0.01)
    part = paper_wheel_increments(robot, 0.004, -0.002, 0.01) / 10
    tick_s = loop.tick_s
    world = [1, 0, 0, 0, 3, 1, 0, 2, 0, 2]  # T = 1..10, W = 1, 1, 1, 1, 4, 5, 5, 7, 7, 9
    w, duty = 0, None
    for t, s in enumerate(world, start=1):
        calls_before = len(controllers[0].calls)
        out = loop.tick(np.zeros(3), d, world_ticks=s)
        w += s
        np.testing.assert_allclose(out.target_rad, w * part, rtol=1e-12, atol=1e-15)
        assert loop.lag_ticks == t - w
        if s == 0:  # no new measurement: the duty of the last one, the controllers not run
            assert len(controllers[0].calls) == calls_before and duty is not None
            np.testing.assert_array_equal(out.duty, duty)
        else:
            assert controllers[0].calls[-1][2] == pytest.approx(s * tick_s, rel=1e-12)
        duty = out.duty.copy()
    assert loop.held_ticks == world.count(0)


def test_a_world_ahead_closes_the_loop_at_once_and_ipc1s_catch_up_meets_it(robot: Robot) -> None:
    # IPC-1 away 4 ticks while the world ran 5: its first late tick sees counts 5 ticks on and
    # 4 more of its own ticks due. The plan has 1 part of the 5: the controllers run at once on
    # it (waiting for the catch-up starved the loop of a machine whose IPC-1 stayed behind: a
    # held duty drove a robot to 0.85 m/s), with dt = the 5 ticks of world time; the 4 catch-up
    # ticks, no new measurement among them, hold that duty and bring the targets to the world's
    # time (5 parts, lag 0), where the next measurement finds them.
    loop, controllers = _recording_loop(robot)
    d = PeriodDisplacement(1, 0.004, 0.0, 0.0)
    part = paper_wheel_increments(robot, 0.004, 0.0, 0.0) / 10
    first = loop.tick(np.zeros(3), d, world_ticks=5, due_ticks=4)
    assert loop.lag_ticks == -4 and len(controllers[0].calls) == 2  # (and the rest tick's)
    target, _, dt = controllers[0].calls[-1]
    assert target == pytest.approx(part[0], rel=1e-12)
    assert dt == pytest.approx(5 * loop.tick_s, rel=1e-12)
    for k, due in enumerate((3, 2, 1, 0), start=2):
        out = loop.tick(np.zeros(3), d, world_ticks=0, due_ticks=due)
        np.testing.assert_array_equal(out.duty, first.duty)
        np.testing.assert_allclose(out.target_rad, k * part, rtol=1e-12, atol=1e-15)
    assert loop.lag_ticks == 0 and len(controllers[0].calls) == 2
    out = loop.tick(np.zeros(3), d, world_ticks=1)
    assert controllers[0].calls[-1][0] == pytest.approx(6 * part[0], rel=1e-12)
    # Ahead on a tick with nothing due (a clock running slow): no catch-up will come, the
    # credit is forgiven.
    out = loop.tick(np.zeros(3), d, world_ticks=3, due_ticks=0)
    assert loop.lag_ticks == 0


def test_a_world_further_behind_than_the_ring_holds_is_counted(robot: Robot) -> None:
    loop = ServoLoop.from_robot(robot)
    # from_robot keeps the drive timeout (40 ticks, where IPC-1 holds) and a period more.
    assert loop.max_lag_ticks == 50
    loop.tick(np.zeros(3), PeriodDisplacement.rest(0))
    for _ in range(53):
        loop.tick(np.zeros(3), PeriodDisplacement.rest(0), world_ticks=0)
    assert loop.lag_ticks == 50 and loop.lag_clamped == 3


def _lag_after(loop: ServoLoop, ticks: int, missing_every: int) -> tuple[int, int]:
    """IPC-1's `ticks` with a world whose clock is slower by 1/missing_every: every
    missing_every-th tick brings no new state. Returns the largest lag seen and the tick it
    first reached the drive timeout's 40 (or -1)."""
    rest = PeriodDisplacement.rest(0)
    loop.tick(np.zeros(3), rest)
    worst, hold_at = 0, -1
    for k in range(1, ticks + 1):
        loop.tick(np.zeros(3), rest, world_ticks=0 if k % missing_every == 0 else 1)
        worst = max(worst, loop.lag_ticks)
        if hold_at < 0 and loop.lag_ticks >= 40:
            hold_at = k
    return worst, hold_at


def test_a_world_on_a_slower_crystal_never_drifts_into_a_hold(robot: Robot) -> None:
    # Hosts on two machines: the world's clock 500 ppm slower than IPC-1's (a tick without a new
    # state every 2000). Unforgiven, the lag grows a tick per 2000: 30 after 60,000 ticks (one
    # minute), the drive timeout's 40 after 80,000 (IPC-1 holds, "world behind"). Forgiven one
    # tick per 1000 behind (CLOCK_RATE_TOLERANCE), it never passes 1.
    loop = ServoLoop.from_robot(robot)
    worst, _ = _lag_after(loop, 60_000, 2000)
    assert worst == 1
    # 30 missing states (ticks 2000, 4000 .. 60,000), each lag of 1 forgiven 1000 ticks later:
    # all but the last, which is still 1 behind.
    assert (loop.lag_forgiven, loop.lag_ticks) == (29, 1)


def test_a_starved_world_still_falls_behind_into_the_hold(robot: Robot) -> None:
    # A world at 99.5 % of real time (a tick without a state every 200) is not a crystal: the
    # lag grows by 1/200 - 1/1000 = 0.004 a tick, so it reaches 40 after ~10,000 ticks (the
    # first 200 ticks at lag 0 aside) and IPC-1 holds as before.
    loop = ServoLoop.from_robot(robot)
    _, hold_at = _lag_after(loop, 12_000, 200)
    assert 9_800 <= hold_at <= 10_600


def test_bad_encoder_sample_is_dropped_with_zero_duty(robot: Robot) -> None:
    loop = ServoLoop.from_robot(robot)
    loop.tick(np.zeros(3), PeriodDisplacement.rest())
    out = loop.tick(np.array([0.0, math.nan, 0.0]), PeriodDisplacement(1, 0.01, 0.0, 0.0))
    np.testing.assert_array_equal(out.duty, np.zeros(3))
    assert loop.bad_inputs == 1


def test_pid_servo_on_three_motor_plants_retraces_the_circle_without_overload(
    robot: Robot,
) -> None:
    # The whole servo chain on three independent wheel motors (wheels off the ground), encoders
    # quantised to whole counts. A circle commanded as period displacements s(k) (v T, 0, w T) with
    # s ramping 0 -> 1 -> 0: every wheel's target is the same profile s times its own ratio, and
    # three identical LINEAR loops (no saturation, asserted) delay that profile identically, so the
    # measured increments stay proportional to A (v, 0, w): the odometer stays on the circle of
    # radius v / w, late but not off it, and stops where the command stops. Only the +-1 count
    # quantisation (2 pi / 40000 rad of wheel = 8 um of rim) separates them.
    from ipc1_control.overload import OverloadMonitor
    from omnilab.geometry import se2_exp

    v, omega = 0.3, 0.6
    r = v / omega
    period = robot.rates.kinematics_period_s
    loop = ServoLoop.from_robot(robot)
    monitor = OverloadMonitor.from_robot(robot)
    plants = [MotorPlant(robot, substeps=4) for _ in range(3)]
    ramp, cruise = 30, 250  # periods
    profile = [k / ramp for k in range(1, ramp + 1)] + [1.0] * cruise
    profile += profile[ramp - 1 :: -1][1:] + [0.0] * 100  # ramp down, then 1 s at rest
    commanded = Pose2D(0.0, 0.0, 0.0)
    worst_radius, worst_duty, worst_error = 0.0, 0.0, 0.0
    for p, s in enumerate(profile, start=1):
        d = PeriodDisplacement(p, s * v * period, 0.0, s * omega * period)
        commanded = se2_exp(commanded, d.dx_m, d.dy_m, d.dtheta_rad)
        for _ in range(10):
            counts = [round(pl.angle_wheel / loop.rad_per_count) for pl in plants]
            out = loop.tick(counts, d)
            for pl, duty in zip(plants, out.duty, strict=True):
                pl.step(float(duty), loop.tick_s)
            currents = [pl.current for pl in plants]
            assert (
                monitor.update(loop.tick_s, out.following_error_rad, currents, out.velocity_rad_s)
                is None
            )
            worst_duty = max(worst_duty, float(np.max(np.abs(out.duty))))
            worst_error = max(worst_error, float(np.max(np.abs(out.following_error_rad))))
            pose = out.pose
            worst_radius = max(worst_radius, abs(math.hypot(pose.x_m, pose.y_m - r) - r))
    assert worst_duty < robot.amplifier.max_duty  # linear all along: the argument above holds
    assert worst_error < robot.overload.following_error_limit_rad
    assert worst_radius < 2e-4
    # 1 s after the command ends the integral's slow pole (~ ki / kp = 2.5 1/s) still leaves a lag,
    # along the circle; the wheels' remaining following error, through the forward kinematics, is
    # exactly that missing arc.
    pose = se2_exp(loop.pose, *loop.kinematics.forward_displacement(out.following_error_rad))
    assert math.hypot(pose.x_m - commanded.x_m, pose.y_m - commanded.y_m) < 1e-5  # ~1 count
    assert abs(math.remainder(pose.heading_rad - commanded.heading_rad, 2 * math.pi)) < 1e-5


def _straight_run_with_a_stall(robot: Robot, *, tell_stale: bool) -> tuple[float, float, float]:
    """Three motor plants (wheels off the ground) on a straight line at 0.3 m/s; at cruise the
    world stalls for 35 ticks (under the drive hold's 40 ms): IPC-1 ticks on, seeing the same
    counts, while the plants stand still in world time; then the world catches up those 35
    steps with the last duty IPC-1 sent, as a world process that wakes late does. Returns the
    wheels' cruise speed and their peak after the stall [rad/s], and how far the odometer ends
    from the commanded pose [m]."""
    from omnilab.geometry import se2_exp

    v = 0.3
    period = robot.rates.kinematics_period_s
    loop = ServoLoop.from_robot(robot)
    plants = [MotorPlant(robot, substeps=4) for _ in range(3)]
    ramp, cruise = 30, 150  # periods
    profile = [k / ramp for k in range(1, ramp + 1)] + [1.0] * cruise
    profile += profile[ramp - 1 :: -1][1:] + [0.0] * 300  # ramp down, then 3 s at rest
    stall_at, stall_ticks = (ramp + 100) * 10, 35
    commanded = Pose2D(0.0, 0.0, 0.0)
    tick, duty = 0, [0.0, 0.0, 0.0]
    cruise_speed, peak_after = 0.0, 0.0
    steps = 1  # plant steps since the loop's last tick: the world ticks its counts moved on
    for p, s in enumerate(profile, start=1):
        d = PeriodDisplacement(p, s * v * period, 0.0, 0.0)
        commanded = se2_exp(commanded, d.dx_m, d.dy_m, d.dtheta_rad)
        for _ in range(10):
            stalled = stall_at <= tick < stall_at + stall_ticks
            counts = [round(pl.angle_wheel / loop.rad_per_count) for pl in plants]
            # Not told: every tick taken for a new measurement one tick on.
            out = loop.tick(counts, d, world_ticks=steps if tell_stale else 1)
            steps = 0
            duty = [float(x) for x in out.duty]
            if tick == stall_at - 1:
                cruise_speed = max(abs(pl.w_motor) for pl in plants) / plants[0].gear
            if tick == stall_at + stall_ticks - 1:  # the world wakes: the steps it missed
                for _ in range(stall_ticks):
                    for pl, u in zip(plants, duty, strict=True):
                        pl.step(u, loop.tick_s)
                    steps += 1
                    speed = max(abs(pl.w_motor) for pl in plants) / plants[0].gear
                    peak_after = max(peak_after, speed)
            if not stalled:
                for pl, u in zip(plants, duty, strict=True):
                    pl.step(u, loop.tick_s)
                steps += 1
                if tick >= stall_at:
                    speed = max(abs(pl.w_motor) for pl in plants) / plants[0].gear
                    peak_after = max(peak_after, speed)
            tick += 1
    miss = math.hypot(loop.pose.x_m - commanded.x_m, loop.pose.y_m - commanded.y_m)
    return cruise_speed, peak_after, miss


def test_a_stalled_world_gets_the_last_duty_held_and_no_lurch_when_it_wakes(
    robot: Robot,
) -> None:
    # At cruise the motors run at a steady duty; a world that misses 35 steps and then makes
    # them up with the duty IPC-1 sent last keeps that speed if the duty is the cruise one
    # (a DC motor at its steady-state duty stays at its speed), and the targets, held at the
    # world's time while it stood still and moved on by the 35 ticks its counts then moved, are
    # where the wheels are: speed within 2 %, and the line ends where commanded (within 0.5 mm,
    # the integral's slow settling after 3 s at rest; nothing is lost).
    cruise, peak, miss = _straight_run_with_a_stall(robot, tell_stale=True)
    assert cruise > 0 and peak <= cruise * 1.02, (cruise, peak)
    assert miss < 5e-4, miss
    # The same stall with the loop not told (a PID on a position that stands still while its
    # targets move on): its duty winds up and the catch-up drives the wheels well past cruise.
    cruise, peak, _ = _straight_run_with_a_stall(robot, tell_stale=False)
    assert peak > cruise * 1.1, (cruise, peak)


def test_the_pid_laws_anti_windup_modes_are_the_choices_the_robot_file_may_give() -> None:
    # PidParams (validated by the schema) and ipc1_control.pid (the compiled law) name the modes
    # twice: a choice the schema accepted but the law did not know would fail at construction
    # with a KeyError instead of a ConfigError naming servo.params.anti_windup.
    import typing

    from ipc1_control.pid import ANTI_WINDUP_MODES
    from ipc1_control.servo import PidParams

    choices = typing.get_args(typing.get_type_hints(PidParams)["anti_windup"])
    assert set(choices) == set(ANTI_WINDUP_MODES)
