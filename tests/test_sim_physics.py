"""The robot plant against the motor equations, the kinematics and a wall.

Expected values come from the equations written next to each test, never from the plant itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipc1_control.kinematics import OmniKinematics
from omnilab.geometry import Twist
from omnilab.robot import Robot, load_robot
from sim.motor import DriveTrain, MotorParams
from sim.plant import Plant
from sim.process import WorldCore
from sim.worldfile import Start, Wall, World, load_world

DT = 0.001


def duty_for_speed(robot: Robot, wheel_speed_rad_s: float) -> float:
    """Duty whose no-load steady speed is the given wheel speed.

    Steady state without load: k i = b w_m and i = (V - k w_m) / R, so w_m = k V / (k^2 + b R),
    V = duty * Vs, w_m = N w  =>  duty = N w (k^2 + b R) / (k Vs).
    """
    m = robot.motor
    k, r, b = m.torque_constant_nm_a, m.resistance_ohm, m.viscous_friction_nm_s
    return (
        m.gear_ratio * wheel_speed_rad_s * (k * k + b * r) / (k * robot.amplifier.supply_voltage_v)
    )


def run(plant: Plant, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        plant.step(DT)


def run_at_wheel_speeds(plant: Plant, robot: Robot, speeds: np.ndarray, seconds: float) -> None:
    """Hold the wheels at `speeds` [rad/s] with a PI loop on the duty (a test rig, not IPC-1).

    Feed-forward is the no-load duty; the integral takes the load (drag, and the centripetal force
    m omega v a turning, translating robot needs, 4 N at 0.25 m/s and 0.8 rad/s).
    """
    integral = np.zeros(len(speeds))
    for _ in range(round(seconds / DT)):
        error = speeds - np.array(plant.drive.speed_rad_s)
        integral += error * DT
        ff = np.array([duty_for_speed(robot, w) for w in speeds])
        plant.set_duties(list(ff + 0.1 * error + 1.0 * integral))
        plant.step(DT)


@pytest.mark.parametrize(
    "twist",
    [Twist(0.3, 0.0, 0.0), Twist(0.0, -0.25, 0.0), Twist(0.2, 0.1, 0.5), Twist(-0.15, 0.2, -0.8)],
)
def test_inverse_kinematics_wheel_speeds_give_the_commanded_twist(
    robot: Robot, twist: Twist
) -> None:
    # Wheel speeds from q' = A p' (ipc1_control.kinematics). Once the wheels turn at them, the body
    # moves with the commanded twist up to the tyre slip, F / k_tyre: the largest steady force is
    # the centripetal m omega v = 20 * 0.8 * 0.25 = 4 N, shared by three tyres at 10^4 N s/m, so
    # under 1 mm/s. Tolerance: 1 % of the command + 2 mm/s (+ 5 mrad/s for omega).
    speeds = OmniKinematics.from_robot(robot).inverse(twist)
    plant = Plant(robot, load_world())
    run_at_wheel_speeds(plant, robot, speeds, 1.5)
    vx, vy, omega = plant.body_twist()
    assert vx == pytest.approx(twist.vx_m_s, abs=0.01 * abs(twist.vx_m_s) + 0.002)
    assert vy == pytest.approx(twist.vy_m_s, abs=0.01 * abs(twist.vy_m_s) + 0.002)
    assert omega == pytest.approx(twist.omega_rad_s, abs=0.01 * abs(twist.omega_rad_s) + 0.005)


def test_no_load_duties_give_the_twist_of_a_pure_translation(robot: Robot) -> None:
    # Open loop: duties whose no-load speed is the inverse-kinematics speed. The only load of a
    # straight translation is the floor drag (2 N s/m): at 0.3 m/s a wheel carries about 0.4 N,
    # 0.02 N m, against the electrical damping eta N^2 k^2 / R = 0.45 N m s at the wheel:
    # 0.04 rad/s of 6 rad/s, under 1 %. Tolerance 2 % + 2 mm/s.
    twist = Twist(0.3, 0.0, 0.0)
    speeds = OmniKinematics.from_robot(robot).inverse(twist)
    plant = Plant(robot, load_world())
    plant.set_duties([duty_for_speed(robot, w) for w in speeds])
    run(plant, 1.5)
    vx, vy, omega = plant.body_twist()
    assert vx == pytest.approx(0.3, abs=0.02 * 0.3 + 0.002)
    assert abs(vy) < 0.002 and abs(omega) < 0.005
    assert vx < 0.3  # the drag slows it, never speeds it up


def test_pure_rotation_spins_in_place(robot: Robot) -> None:
    # omega only: R w_i = l_i omega for every wheel (all three the same way). The centre must stay
    # put: the three tangential forces cancel, so any drift is numerical (allow 2 mm in 3 s).
    omega = 1.0
    speeds = OmniKinematics.from_robot(robot).inverse(Twist(0.0, 0.0, omega))
    assert np.allclose(speeds, speeds[0])
    plant = Plant(robot, load_world())
    plant.set_duties([duty_for_speed(robot, w) for w in speeds])
    run(plant, 3.0)
    truth = plant.truth()
    assert math.hypot(truth.x, truth.y) < 0.002
    assert truth.omega == pytest.approx(omega, rel=0.02)
    # heading is the integral of omega (wrapped); after the 13 ms motor lag nearly 3 rad
    assert abs(truth.heading) > 2.5


def _wall_world() -> World:
    # A single wall whose face is at x = 1.0 (centre line 1.05, thickness 0.1)
    return World(
        name="wall",
        start=Start(x_m=0.0, y_m=0.0, heading_deg=0.0),
        wall=(Wall(id="w", a_m=(1.05, -3.0), b_m=(1.05, 3.0), thickness_m=0.1),),
    )


def _steady_slip(robot: Robot, duty: float, force_n: float) -> tuple[float, float]:
    """Wheel speed and current of a wheel spinning against a constant tyre force.

    i = (V - k N w) / R and eta N (k i - b N w) = F r_w: two linear equations in (w, i).
    """
    m = robot.motor
    k, r, b, n, eta = (
        m.torque_constant_nm_a,
        m.resistance_ohm,
        m.viscous_friction_nm_s,
        m.gear_ratio,
        m.gear_efficiency,
    )
    v = duty * robot.amplifier.supply_voltage_v
    a = np.array([[k * n / r, 1.0], [-eta * n * b * n, eta * n * k]])
    rhs = np.array([v / r, force_n * robot.wheels.radius_m])
    w, i = np.linalg.solve(a, rhs)
    return float(w), float(i)


def test_driving_into_a_wall_stops_there_wheels_slip_current_rises(robot: Robot) -> None:
    # Drive +x at about 0.5 m/s into a wall 0.75 m ahead of the chassis edge (body radius 0.25).
    speeds = OmniKinematics.from_robot(robot).inverse(Twist(0.5, 0.0, 0.0))
    duties = [duty_for_speed(robot, w) for w in speeds]
    plant = Plant(robot, _wall_world())
    plant.set_duties(duties)
    run(plant, 1.0)
    free_current = max(abs(i) for i in plant.drive.current_a)
    run(plant, 2.0)
    truth = plant.truth()
    # stopped at the wall: centre at face - radius, penetration at most 2 mm, not moving
    assert 1.0 - 0.25 - 0.002 <= truth.x <= 1.0 - 0.25 + 0.002
    assert abs(truth.vx) < 0.01
    # wheels 1 and 3 (at 60 and 300 deg) push along x; they saturate the tyre at mu m g / n and
    # spin: the steady (w, i) of a wheel against that force (w2 drives along y, unloaded).
    f_max = robot.wheels.friction_coefficient * robot.body.mass_kg * 9.81 / 3
    for i in (0, 2):
        sign = math.copysign(1.0, duties[i])
        w_exp, i_exp = _steady_slip(robot, abs(duties[i]), f_max)
        assert abs(plant.slip_m_s[i]) > 0.05  # the rim moves, the floor under it does not
        assert sign * plant.drive.speed_rad_s[i] == pytest.approx(w_exp, rel=0.02)
        assert sign * plant.drive.current_a[i] == pytest.approx(i_exp, rel=0.02)
        # far above free running, and above the level IPC-1's overload check looks for
        assert abs(plant.drive.current_a[i]) > 5 * free_current
        assert abs(plant.drive.current_a[i]) > robot.overload.load_current_limit_a


def test_on_a_grippy_floor_the_motor_stalls_at_the_amplifier_current_limit() -> None:
    # mu = 2: the tyre could take 131 N, more than the motor's eta N k I_lim / r_w = 108 N,
    # so the wheel stops (only the tyre's compliance, F / k_tyre / r_w = 0.2 rad/s, remains)
    # and the current sits at the amplifier's limit (duty 0.9: V / R = 10.8 A > 6 A).
    robot = load_robot(None, ["wheels.friction_coefficient=2.0"])
    plant = Plant(robot, _wall_world())
    plant.set_duties([-0.9, 0.0, 0.9])
    run(plant, 3.0)
    assert plant.truth().x == pytest.approx(0.75, abs=0.002)
    for i in (0, 2):
        assert abs(plant.drive.current_a[i]) == pytest.approx(robot.motor.current_limit_a, rel=1e-6)
        assert abs(plant.drive.speed_rad_s[i]) < robot.overload.stall_speed_rad_s


def test_motor_steady_state_speed_and_current_match_the_motor_equations(robot: Robot) -> None:
    # A wheel in the air (no tyre force): w_m = k V / (k^2 + b R), i = b w_m / k.
    m = robot.motor
    k, r, b = m.torque_constant_nm_a, m.resistance_ohm, m.viscous_friction_nm_s
    params = MotorParams.from_robot(robot)
    tau_s = params.inertia_kg_m2 / (m.gear_efficiency * m.gear_ratio**2 * (k * k / r + b))
    for duty in (0.2, 0.5, -0.7, 1.0):
        drive = DriveTrain(params, 1)
        drive.set_duties([duty])
        for _ in range(round(20 * tau_s / 1e-4)):  # 20 time constants
            drive.step([0.0], 1e-4)
        v = max(-robot.amplifier.max_duty, min(robot.amplifier.max_duty, duty))
        v *= robot.amplifier.supply_voltage_v
        w_motor = k * v / (k * k + b * r)
        assert drive.speed_rad_s[0] * m.gear_ratio == pytest.approx(w_motor, rel=1e-3)
        assert drive.current_a[0] == pytest.approx(b * w_motor / k, rel=1e-2)


def test_encoder_counts_are_quantised_at_the_motor(robot: Robot) -> None:
    # count = floor(wheel angle * N * counts_per_rev / 2 pi); one wheel turn = N * cpr counts.
    params = MotorParams.from_robot(robot)
    drive = DriveTrain(params, 3)
    drive.angle_rad[:] = [2 * math.pi, -2 * math.pi, 1e-6]
    cpw = robot.wheels.encoder_counts_per_rev * robot.motor.gear_ratio
    assert drive.encoder_counts() == (round(cpw), -round(cpw), 0)


def test_zero_duty_brakes_the_robot_to_rest_within_a_second(robot: Robot) -> None:
    # Duty 0 shorts the motors (V = 0): back-EMF brakes the wheels, the tyres brake the body.
    plant = Plant(robot, load_world())
    plant.body.velocity = (0.6, 0.0)
    plant.body.angular_velocity = 1.0
    plant.set_duties([0.0, 0.0, 0.0])
    run(plant, 1.0)
    t = plant.truth()
    assert math.hypot(t.vx, t.vy) < 0.01 and abs(t.omega) < 0.02


def test_watchdog_zeroes_the_amplifiers_when_commands_stop(robot: Robot) -> None:
    from link.bus import DriveCommand, decode_drive_state, encode_drive_command

    core = WorldCore(robot, load_world())
    assert decode_drive_state(core.tick()).watchdog  # nothing received yet
    core.latest_cmd = encode_drive_command(DriveCommand(seq=7, t=0.0, duties=(0.5, 0.5, 0.5)))
    ticks = round(robot.amplifier.watchdog_s / DT)
    for _ in range(ticks):  # within watchdog_s of the command: still applied
        state = decode_drive_state(core.tick())
        assert not state.watchdog and state.cmd_seq == 7
    assert core.plant.drive.duty == [0.5, 0.5, 0.5]
    for _ in range(2):
        state = decode_drive_state(core.tick())
    assert state.watchdog
    assert core.plant.drive.duty == [0.0, 0.0, 0.0]
    assert core.counters.watchdog_trips == 1
