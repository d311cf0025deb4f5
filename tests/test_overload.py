"""Overload check (paper module g): a motor pushing against something, not a high current.

The unit tests feed the monitor what IPC-1 sees every 1 ms tick (quantised encoder increments,
motor currents, the duties it sent) for motions computed here from the drive-train equations of
docs/SIM.md and the default robot (docs/ROBOT.md), written out independently of the monitor's
matrices:

* wheel i at mount angle t_i drives along d_i = (-sin t_i, cos t_i): d1 = (-sqrt3/2, 1/2),
  d2 = (0, -1), d3 = (sqrt3/2, 1/2), all at l = 0.2 m; rim speed r_w w_i = d_i . v + l omega.
* Three unit vectors 120 deg apart have sum d_i d_i^T = 3/2 1 and sum d_i = 0, so the tyre
  forces giving the body m a and I alpha are F_i = (2/3) m d_i . a + I alpha / (3 l).
* The motor: i = (J w' + r_w F) / (eta N k) + b N w / k, J = J_wheel + J_rotor N^2 = 0.006
  kg m^2; the amplifier: i = (u Vs - k N w) / R, so the duty that drives i is (R i + k N w) / Vs.
* Encoders: floor(N angle / 2 pi * 2000) counts at the motor, 40000 per wheel turn.

Default limits: load 1.5 A (averaged over time_s), motor current 5 A and following error 2 rad
(each held for time_s = 0.2 s);
the load estimate spans 2 window_s = 40 ms and is evaluated every 10 ms.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import pytest
from ipc1_harness import Rig

from ipc1_control.bases import Mode
from ipc1_control.jog import JogCommand
from ipc1_control.overload import OverloadMonitor, OverloadTrip
from omnilab.robot import Robot
from sim.worldfile import Wall, World

DT = 0.001
SQRT3_2 = math.sqrt(3.0) / 2.0
DIRECTIONS = ((-SQRT3_2, 0.5), (0.0, -1.0), (SQRT3_2, 0.5))  # d1, d2, d3


@dataclass
class Drive:
    """The default robot's numbers, as the equations in the module docstring use them."""

    robot: Robot

    def __post_init__(self) -> None:
        r = self.robot
        m = r.motor
        self.k, self.n_gear, self.eta = m.torque_constant_nm_a, m.gear_ratio, m.gear_efficiency
        self.b, self.ohm = m.viscous_friction_nm_s, m.resistance_ohm
        self.j = r.wheels.inertia_kg_m2 + m.rotor_inertia_kg_m2 * m.gear_ratio**2
        self.r_w = r.wheels.radius_m
        self.mass, self.yaw_inertia = r.body.mass_kg, r.body.inertia_kg_m2
        self.l = r.wheels.wheel[0].distance_m
        self.vs = r.amplifier.supply_voltage_v
        self.counts_per_rad = r.encoder_counts_per_wheel_rev / (2.0 * math.pi)

    def current_a(self, w_dot: float, w: float, force_n: float) -> float:
        """i = (J w' + r_w F) / (eta N k) + b N w / k."""
        return (self.j * w_dot + self.r_w * force_n) / (self.eta * self.n_gear * self.k) + (
            self.b * self.n_gear * w / self.k
        )

    def duty(self, current_a: float, w: float) -> float:
        """The duty whose voltage drives `current_a` at wheel speed w: (R i + k N w) / Vs."""
        return (self.ohm * current_a + self.k * self.n_gear * w) / self.vs


class Feed:
    """Turns exact wheel angles into what the monitor sees: quantised increments per tick."""

    def __init__(self, mon: OverloadMonitor, drive: Drive, *, with_duty: bool = True):
        self.mon, self.drive = mon, drive
        self.with_duty = with_duty  # False: the monitor gets no duties (the sensor alone)
        self.speed = [0.0, 0.0, 0.0]  # wheel speeds now [rad/s]
        self.angle = [0.0, 0.0, 0.0]
        self.counts = [0, 0, 0]
        self.t = 0.0
        self.trip: OverloadTrip | None = None
        self.trip_t: float | None = None
        self.peak_load_a = 0.0

    def tick(
        self,
        speed_after: Sequence[float],
        current_a: Sequence[float],
        duty: Sequence[float] | None,
        *,
        stale: bool = False,
    ) -> None:
        """One servo tick: the wheels moved from their speeds to `speed_after` (linearly)."""
        vel = [0.0, 0.0, 0.0]
        if not stale:
            for i in range(3):
                self.angle[i] += 0.5 * (self.speed[i] + speed_after[i]) * DT
                c = math.floor(self.angle[i] * self.drive.counts_per_rad)
                vel[i] = (c - self.counts[i]) / self.drive.counts_per_rad / DT
                self.counts[i] = c
            self.speed = list(speed_after)
        self.t += DT
        sent = duty if self.with_duty else None
        trip = self.mon.update(DT, [0.01, -0.01, 0.01], current_a, vel, sent)
        self.peak_load_a = max(self.peak_load_a, *self.mon.load_a)
        if trip is not None and self.trip is None:
            self.trip, self.trip_t = trip, self.t

    def move(self, seconds: float, accel: Callable[[float], tuple[float, float, float]]) -> None:
        """Drive the body with (ax, ay, alpha)(t), starting from the current wheel speeds.

        Wheel accelerations r_w w_i' = d_i . a + l alpha; currents from the forces above; the
        duty is the one that drives that current at the tick's mean speed.
        """
        d = self.drive
        for _ in range(round(seconds / DT)):
            ax, ay, alpha = accel(self.t)
            after, cur, duty = [], [], []
            for i, (dx, dy) in enumerate(DIRECTIONS):
                w_dot = (dx * ax + dy * ay + d.l * alpha) / d.r_w
                w1 = self.speed[i] + w_dot * DT
                force = 2.0 / 3.0 * d.mass * (dx * ax + dy * ay) + d.yaw_inertia * alpha / (3 * d.l)
                i_a = d.current_a(w_dot, w1, force)
                after.append(w1)
                cur.append(i_a)
                duty.append(d.duty(i_a, 0.5 * (self.speed[i] + w1)))
            self.tick(after, cur, duty)


@pytest.fixture
def drive(robot: Robot) -> Drive:
    return Drive(robot)


@pytest.fixture
def feed(robot: Robot, drive: Drive) -> Feed:
    return Feed(OverloadMonitor.from_robot(robot), drive)


def trapezoid(a: float, t_ramp: float, t_cruise: float) -> Callable[[float], float]:
    """Acceleration a for t_ramp, 0 for t_cruise, -a for t_ramp, then 0."""

    def f(t: float) -> float:
        if t < t_ramp:
            return a
        if t < t_ramp + t_cruise:
            return 0.0
        return -a if t < 2 * t_ramp + t_cruise else 0.0

    return f


# -- hard acceleration ---------------------------------------------------------------------------
@pytest.mark.parametrize("axis", ["x", "y", "yaw"])
def test_hard_acceleration_at_the_limits_is_explained_by_the_motion(
    robot: Robot, feed: Feed, axis: str
) -> None:
    # The hardest the limits allow: 1 m/s^2 to 0.8 m/s in 0.8 s, cruise, back to rest (or
    # 360 deg/s^2 to 120 deg/s). Peak currents: along x (2/3) m a (sqrt3/2) r_w / (eta N k)
    # + J w' / (eta N k) = 0.76 A on w1 and w3; along y 0.87 A on w2; in yaw
    # (I alpha / (3 l) r_w + J l alpha / r_w) / (eta N k) = 0.53 A on each. All of it is
    # explained: what is left is the encoders' quantisation, under 2 counts / window^2 =
    # 0.8 rad/s^2, ~0.04 A, plus half a tick of misalignment at the steps of the current,
    # 0.87 A * 0.5 / 20 = 0.02 A. So the load stays under 0.1 A, far below 1.5 A.
    lim = robot.limits
    if axis == "yaw":
        a, top = math.radians(lim.max_turn_accel_deg_s2), math.radians(lim.max_turn_rate_deg_s)
    else:
        a, top = lim.max_accel_m_s2, lim.max_speed_m_s
    profile = trapezoid(a, top / a, 0.3)
    pick = {"x": lambda v: (v, 0.0, 0.0), "y": lambda v: (0.0, v, 0.0), "yaw": lambda v: (0, 0, v)}
    feed.move(2 * top / a + 0.6, lambda t: pick[axis](profile(t)))
    assert feed.trip is None
    assert feed.peak_load_a < 0.1


# -- late tick, catch-up -------------------------------------------------------------------------
def _catch_up(feed: Feed, drive: Drive, current_a: float) -> float:
    """A reversal from -0.4 to +0.4 m/s along x after 20 ms of missed ticks; returns the time the
    catch-up current flowed.

    Cruising at -0.4 m/s the world keeps the last duties while IPC-1 misses 20 ticks; at the
    catch-up IPC-1 runs them back to back: the first sees the whole 20 ms increment, the other 19
    the same state again (no increment, the same current). Then the PID's catch-up current
    +-current_a on w3/w1 accelerates the body along x at
    a = i eta N k / ((sqrt3/2) (J / r_w + (2/3) m r_w))   (from the current formula with
    w' = (sqrt3/2) a / r_w and F = (2/3) m (sqrt3/2) a), until +0.4 m/s.
    """
    accel = current_a * drive.eta * drive.n_gear * drive.k
    accel /= SQRT3_2 * (drive.j / drive.r_w + 2.0 / 3.0 * drive.mass * drive.r_w)
    v0 = -0.4
    feed.speed = [d[0] * v0 / drive.r_w for d in DIRECTIONS]
    feed.angle = [0.0, 0.0, 0.0]
    feed.move(0.3, lambda t: (0.0, 0.0, 0.0))  # cruise (viscous friction only)
    cruise_current = [drive.current_a(0.0, w, 0.0) for w in feed.speed]
    # 20 ms missed: the wheels turn on at their speed; then 20 catch-up ticks at once.
    saved_t = feed.t
    feed.angle = [a + w * 0.019 for a, w in zip(feed.angle, feed.speed, strict=True)]
    duty = [drive.duty(i, w) for i, w in zip(cruise_current, feed.speed, strict=True)]
    feed.tick(feed.speed, cruise_current, duty)
    for _ in range(19):
        feed.tick(feed.speed, cruise_current, duty, stale=True)
    feed.t = saved_t + 0.020
    t_catch = 0.8 / accel
    start = feed.t
    feed.move(t_catch, lambda t: (accel, 0.0, 0.0) if t - start < t_catch else (0, 0, 0))
    feed.move(0.5, lambda t: (0.0, 0.0, 0.0))
    return t_catch


@pytest.mark.parametrize("with_duty", [True, False])
def test_a_late_tick_catch_up_at_2_7_a_does_not_trip(
    robot: Robot, feed: Feed, drive: Drive, with_duty: bool
) -> None:
    feed.with_duty = with_duty
    # The jog: 2.7 A, above the old criterion's 2.2 A, for longer than its 0.2 s: a
    # = 2.7 * 0.9 * 20 * 0.05 / (0.866 * (0.12 + 0.667)) = 3.56 m/s^2, so the reversal takes
    # 0.8 / 3.56 = 0.225 s. The robot accelerates with that current, so all of it is explained
    # (the tyres need (2/3) 20 * 0.866 * 3.56 = 41 N < their 52 N grip: no slip). Only the 20
    # stale catch-up ticks and the one 20 ms jump mislead the estimate, for at most the gap plus
    # its 40 ms span (< 0.1 s), far less than time_s: no trip, with or without the duties.
    t_catch = _catch_up(feed, drive, 2.7)
    assert t_catch > robot.overload.time_s  # longer than the old check's 0.2 s above 2.2 A
    assert feed.trip is None


def test_a_catch_up_with_slipping_tyres_is_explained_by_the_wheels_acceleration(
    robot: Robot, feed: Feed, drive: Drive
) -> None:
    # The amplifier's 6 A on w1 and w3 for 0.15 s: eta N k i / r_w = 108 N, more than the tyre's
    # grip mu m g / 3 = 52 N, so the tyre slips at 52 N and the wheel alone takes the rest:
    # J w' = eta N k i - b N^2 eta w - 52 N r_w = 5.4 - 2.6 = 2.8 N m -> w' = 467 rad/s^2, far
    # more than the body's (sqrt3/2) a / r_w. The estimate, which takes the body's motion from
    # the wheels, explains more current than flows: the load is zero, no trip (the 6 A is above
    # the motor-protection 5 A, but for 0.15 s < time_s).
    f_grip = robot.wheels.friction_coefficient * drive.mass * 9.81 / 3
    i_a = robot.motor.current_limit_a
    for _ in range(150):
        after, cur = [], []
        for i, (dx, _) in enumerate(DIRECTIONS):
            sign = math.copysign(1.0, dx) if dx else 0.0
            w = feed.speed[i]
            torque = drive.eta * drive.n_gear * (drive.k * i_a * sign - drive.b * drive.n_gear * w)
            w_dot = (torque - sign * f_grip * drive.r_w) / drive.j if sign else 0.0
            after.append(w + w_dot * DT)
            cur.append(i_a * sign)
        feed.tick(after, cur, [c / abs(c) * 0.95 if c else 0.0 for c in cur])
    feed.move(0.3, lambda t: (0.0, 0.0, 0.0))
    assert feed.trip is None
    assert feed.peak_load_a < 0.1


# -- stall and wall --------------------------------------------------------------------------------
def test_a_held_wheel_with_the_pids_current_trips_as_a_stall_within_time_s_and_the_window(
    robot: Robot, feed: Feed, drive: Drive
) -> None:
    # w2 held still while its PID pushes 2.0 A (duty R i / Vs = 0.167; below the 5 A motor
    # protection, so only the load sees it); w1, w3 at rest. Nothing moves, so nothing is
    # explained: the load is the whole 2.0 A > 1.5 A as soon as the 40 ms window has filled
    # (evaluated every 10 ms), and it trips time_s later, as a stall (the wheel is not turning).
    ov = robot.overload
    held = [0.0, 2.0, 0.0]
    duty = [drive.duty(i, 0.0) for i in held]
    for _ in range(500):
        feed.tick([0.0, 0.0, 0.0], held, duty)
    trip = feed.trip
    assert trip is not None and feed.trip_t is not None
    assert (trip.wheel, trip.wheel_index, trip.reason) == ("w2", 1, "stall")
    assert trip.value == pytest.approx(2.0, abs=1e-9)
    assert trip.limit == ov.load_current_limit_a
    assert ov.time_s <= feed.trip_t <= ov.time_s + 2 * ov.window_s + 0.010 + 1e-9
    assert "w2" in trip.message and "stalled" in trip.message and "2 A" in trip.message
    # The event says what the trip was decided on: the sensor's 2.0 A, the model's
    # (V - k N w) / R = R i / R = 2.0 A at w = 0, nothing explained (nothing moves), and a
    # history as long as the run (one sample per tick, never restarted).
    ev = trip.evidence
    assert ev is not None
    assert ev.sensor_a == pytest.approx(2.0, abs=1e-9)
    assert ev.model_a == pytest.approx(2.0, abs=1e-9)
    assert ev.explained_a == pytest.approx(0.0, abs=1e-9) and ev.speed_rad_s == 0.0
    assert ev.history_s == pytest.approx(feed.trip_t, abs=1e-9)
    assert ev.as_dict()["sensor_a"] == pytest.approx(2.0, abs=1e-9)


@pytest.mark.parametrize("bunch", [1, 10])
def test_a_held_wheel_trips_after_time_s_of_world_time_however_the_states_come(
    robot: Robot, drive: Drive, bunch: int
) -> None:
    # The executive updates the monitor on each new drive state, with the world time since the
    # last (its seq says how many world steps): one step a call when on time, `bunch` of them
    # when the states come bunched (a starved receiver, a world catching up). The same held
    # wheel as above (2.0 A, nothing turning) trips as a stall within the same world time:
    # time_s after the 40 ms window has filled, give or take one estimate (10 steps) and one
    # bunch. (Estimating every 10 calls instead of every 10 world steps, bunched states gave
    # one estimate every 100 ms, averaged over 2 s.)
    ov = robot.overload
    mon = OverloadMonitor.from_robot(robot)
    held = [0.0, 2.0, 0.0]
    duty = [drive.duty(i, 0.0) for i in held]
    dt = bunch * DT
    seq, trip = 0, None
    while trip is None and seq < 2000:
        seq += bunch
        trip = mon.update(dt, [0.0, 0.0, 0.0], held, [0.0, 0.0, 0.0], duty, seq)
    assert trip is not None and trip.reason == "stall" and trip.wheel == "w2"
    world_s = seq * DT
    assert ov.time_s <= world_s <= ov.time_s + 2 * ov.window_s + 0.010 + dt + 1e-9, world_s


def test_a_held_wheel_at_full_duty_trips_the_motor_protection_at_time_s(
    robot: Robot, feed: Feed
) -> None:
    # Full duty on a held wheel: V / R = 0.95 * 24 / 2 = 11.4 A, the amplifier limits it to
    # 6 A > 5 A: the motor protection needs no estimate and trips after exactly time_s
    # (200 ticks), before the load check (window 40 ms + time_s).
    ov = robot.overload
    held = [0.0, robot.motor.current_limit_a, 0.0]
    for _ in range(300):
        feed.tick([0.0, 0.0, 0.0], held, [0.0, 0.95, 0.0])
    trip = feed.trip
    assert trip is not None and (trip.wheel, trip.reason) == ("w2", "current")
    assert feed.trip_t == pytest.approx(ov.time_s)
    assert trip.value == pytest.approx(6.0) and trip.limit == ov.current_limit_a


def _wall(robot: Robot, feed: Feed, drive: Drive, speed_m_s: float) -> tuple[float, float]:
    """Cruise +x at speed_m_s, then hit a wall at full duty; returns (contact time, i steady).

    Before contact: w1, w3 at -+(sqrt3/2) v / r_w. At contact the body stops; the PID drives w1
    and w3 at full duty (-+0.95) and their rims slip on the floor at the grip limit
    F = mu m g / 3 = 52.3 N, so each wheel obeys J w' = eta N (k i - b N w) - F r_w with
    i = (V - k N w) / R: it spins up to the steady slip (w, i) of those two linear equations
    (16.85 rad/s, 2.97 A at V = 22.8 V), time constant J R / (eta N^2 k^2) = 13 ms.
    """
    feed.speed = [d[0] * speed_m_s / drive.r_w for d in DIRECTIONS]
    feed.move(0.5, lambda t: (0.0, 0.0, 0.0))
    contact = feed.t
    f_grip = robot.wheels.friction_coefficient * drive.mass * 9.81 / 3
    v_full = robot.amplifier.max_duty * drive.vs
    emf = drive.k * drive.n_gear
    i_a = 0.0
    for _ in range(700):
        after, cur, duty = [], [], []
        for i, (dx, _) in enumerate(DIRECTIONS):
            s = math.copysign(1.0, dx) if dx else 0.0
            w = feed.speed[i]
            for _sub in range(10):  # the wheel's own 13 ms dynamics, in 0.1 ms steps
                i_a = (s * v_full - emf * w) / drive.ohm
                torque = drive.eta * drive.n_gear * (drive.k * i_a - drive.b * drive.n_gear * w)
                w += (torque - s * f_grip * drive.r_w) / drive.j * DT / 10 if s else 0.0
            after.append(w)
            cur.append((s * v_full - emf * w) / drive.ohm if s else 0.0)
            duty.append(0.95 * s)
        feed.tick(after, cur, duty)
    return contact, abs(cur[0])


@pytest.mark.parametrize("speed_m_s", [0.1, 0.3, 0.8])
def test_a_push_against_a_wall_at_full_duty_trips_within_half_a_second(
    robot: Robot, feed: Feed, drive: Drive, speed_m_s: float
) -> None:
    # At the steady slip the wheel does not accelerate and the body is still (the estimate takes
    # the body's motion from the spinning wheels: constant speed, no acceleration), so only the
    # viscous friction b N w / k = 0.004 * 16.85 = 0.07 A is explained: load = F r_w / (eta N k)
    # = 52.3 * 0.05 / 0.9 = 2.91 A on w1 and w3. While the wheel spins up (~3 time constants,
    # 40 ms) its acceleration explains part of the current; the load then needs the 40 ms window
    # and time_s: a trip ~0.2-0.3 s after contact, within 0.5 s. w1 comes first in a tie.
    # The check averages the load over time_s: with 2.91 A that mean passes 1.5 A after at least
    # time_s * 1.5 / 2.91 = 0.1 s of full load, so the trip comes 0.1 s + the spin-up and the
    # window after contact at the earliest, and its value (the mean) lies between the two.
    ov = robot.overload
    contact, i_steady = _wall(robot, feed, drive, speed_m_s)
    assert i_steady == pytest.approx(2.97, abs=0.01)
    trip = feed.trip
    assert trip is not None and feed.trip_t is not None
    assert (trip.wheel, trip.reason) == ("w1", "load")
    assert ov.time_s * ov.load_current_limit_a / 2.91 < feed.trip_t - contact <= 0.5
    assert ov.load_current_limit_a < trip.value <= 2.91 + 0.05
    assert "load current" in trip.message and "not explained" in trip.message


def test_states_placed_at_their_own_world_step_keep_the_estimate_through_jitter(
    robot: Robot, drive: Drive
) -> None:
    # The hard acceleration along x again (1 m/s^2 to 0.8 m/s and back), computed per world step,
    # but IPC-1's ticks see the states with a jittering lag of 0..2 steps (a state seen twice,
    # then one skipped). Given each state's seq the monitor places it at its own step: the only
    # errors left are quantisation and the interpolation over a skipped state, so the load stays
    # as small as on time (< 0.1 A, see the first test). Placed at IPC-1's ticks instead, a
    # 1..2 ms misplaced angle of a wheel at up to 14 rad/s is 14..28 mrad in a 20 ms second
    # difference, 35..70 rad/s^2 at one of its four points, 1.3..2.5 A through G's 0.036 A per
    # rad/s^2; where the lags at the points partly cancel, still well over 0.5 A.
    a, top = robot.limits.max_accel_m_s2, robot.limits.max_speed_m_s
    profile = trapezoid(a, top / a, 0.3)
    steps = round((2 * top / a + 0.6) / DT)
    angle, counts, currents, duties = [0.0] * 3, [], [], []
    speed = [0.0] * 3
    for k in range(steps):
        ax = profile(k * DT)
        step_counts, step_currents, step_duties = [], [], []
        for i, (dx, _) in enumerate(DIRECTIONS):
            w_dot = dx * ax / drive.r_w
            w1 = speed[i] + w_dot * DT
            angle[i] += 0.5 * (speed[i] + w1) * DT
            i_a = drive.current_a(w_dot, w1, 2.0 / 3.0 * drive.mass * dx * ax)
            step_duties.append(drive.duty(i_a, 0.5 * (speed[i] + w1)))
            speed[i] = w1
            step_counts.append(math.floor(angle[i] * drive.counts_per_rad))
            step_currents.append(i_a)
        counts.append(step_counts)
        currents.append(step_currents)
        duties.append(step_duties)
    # Seeded lags of 0..2 steps, never growing by more than one a tick (no state goes back).
    rng, lags = random.Random(11), [0]
    for _ in range(steps):
        lags.append(min(lags[-1] + 1, rng.choice((0, 0, 1, 2))))
    peaks = {}
    for with_seq in (True, False):
        mon = OverloadMonitor.from_robot(robot)
        peak, seen = 0.0, 0
        for j in range(1, steps):
            s_j = j - lags[j]
            vel = [
                (c1 - c0) / drive.counts_per_rad / DT
                for c0, c1 in zip(counts[seen], counts[s_j], strict=True)
            ]
            seen = s_j
            seq = s_j if with_seq else None
            assert mon.update(DT, [0.0] * 3, currents[s_j], vel, duties[s_j], seq) is None
            peak = max(peak, *mon.sensor_load_a)
        peaks[with_seq] = peak
    assert peaks[True] < 0.1
    assert peaks[False] > 0.5  # what the seq is for


# -- timers, latch, broken sensors ------------------------------------------------------------
def test_following_error_trips_after_time_s_not_before(robot: Robot) -> None:
    mon = OverloadMonitor.from_robot(robot)
    limit, hold = robot.overload.following_error_limit_rad, robot.overload.time_s
    ticks = round(hold / DT)  # 200 ticks of 1 ms = 0.2 s
    err = [0.0, -(limit + 0.5), 0.0]  # the sign of the error does not matter
    still = [0.0, 0.0, 0.0]
    for _ in range(ticks - 1):
        assert mon.update(DT, err, still, still) is None
    trip = mon.update(DT, err, still, still)
    assert trip is not None
    assert (trip.wheel, trip.wheel_index, trip.reason) == ("w2", 1, "following_error")
    assert trip.value == pytest.approx(limit + 0.5)
    assert trip.limit == limit
    assert trip.held_s == pytest.approx(hold)
    assert "w2" in trip.message and "following error" in trip.message


def test_an_interruption_restarts_the_timer(robot: Robot) -> None:
    # The per-tick conditions count time_s without interruption (the load, by contrast, is
    # averaged over time_s: the servo's ripple at a wall must not restart it).
    mon = OverloadMonitor.from_robot(robot)
    ok, still = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    far = [0.0, 0.0, robot.overload.following_error_limit_rad + 1.0]  # w3 behind its target

    def feed_n(n: int, err: list[float]) -> OverloadTrip | None:
        trip = None
        for _ in range(n):
            trip = mon.update(DT, err, still, still)
        return trip

    assert feed_n(150, far) is None
    assert feed_n(1, ok) is None  # one tick back within the limit
    assert feed_n(150, far) is None  # 150 + 150 > 200 but not in a row
    trip = feed_n(50, far)  # 200 in a row now
    assert trip is not None and (trip.wheel, trip.reason) == ("w3", "following_error")


def test_trip_is_latched_until_reset(robot: Robot) -> None:
    mon = OverloadMonitor.from_robot(robot)
    still = [0.0, 0.0, 0.0]
    trip = None
    for _ in range(200):
        trip = mon.update(DT, [3.0, 0.0, 0.0], still, still)
    assert trip is not None and trip.wheel == "w1"
    for _ in range(1000):  # back to normal: still tripped
        assert mon.update(DT, still, still, still) is trip
    assert mon.tripped is trip
    mon.reset()
    assert mon.tripped is None
    for _ in range(1000):
        assert mon.update(DT, still, still, still) is None
    for _ in range(199):  # the full time again
        assert mon.update(DT, [3.0, 0.0, 0.0], still, still) is None


def test_a_broken_current_sensor_counts_as_above_the_limit(robot: Robot) -> None:
    # NaN from w2's sensor: the motor protection counts it as above 5 A and trips after time_s;
    # the load estimate too (NaN is above any limit), but only after its window.
    mon = OverloadMonitor.from_robot(robot)
    still = [0.0, 0.0, 0.0]
    trip = None
    for _ in range(200):
        trip = mon.update(DT, still, [0.5, math.nan, 0.5], still, still)
    assert trip is not None and trip.wheel == "w2" and trip.reason == "current"
    assert math.isnan(mon.load_a[1]) and mon.load_a[0] <= 0.5


def test_a_sample_of_nan_leaves_the_estimate_once_the_window_has_passed(robot: Robot) -> None:
    # One NaN current on w1 at rest: its estimate is NaN until 2 window_s + 1 ticks later (4
    # estimates), then the history restarts and the load is 0 again. The mean over time_s (20
    # estimates) leaves the 4 broken ones out (fewer than half): 0 A, no trip.
    mon = OverloadMonitor.from_robot(robot)
    still = [0.0, 0.0, 0.0]
    for _ in range(100):
        mon.update(DT, still, still, still, still)
    mon.update(DT, still, [math.nan, 0.0, 0.0], still, still)
    nan_seen = False
    for _ in range(200):
        assert mon.update(DT, still, still, still, still) is None
        nan_seen = nan_seen or math.isnan(mon.load_a[0])
    assert nan_seen and mon.load_a == [0.0, 0.0, 0.0]


def test_only_both_measurements_together_make_a_load(robot: Robot, drive: Drive) -> None:
    # At rest, w1's sensor reads 2 A but the duty it was sent (0) drives none (V = 0, w = 0:
    # i = 0): the sensor's load is 2 A, the model's 0 A: no load trip (a sensor offset, or the
    # aliased ripple of docs/IPC1.md). With the duty that drives 2 A both agree: it trips.
    still = [0.0, 0.0, 0.0]
    mon = OverloadMonitor.from_robot(robot)
    for _ in range(500):
        assert mon.update(DT, still, [2.0, 0.0, 0.0], still, still) is None
    assert mon.sensor_load_a[0] == pytest.approx(2.0) and mon.model_load_a[0] == pytest.approx(0.0)
    mon = OverloadMonitor.from_robot(robot)
    trip = None
    for _ in range(500):
        trip = mon.update(DT, still, [2.0, 0.0, 0.0], still, [drive.duty(2.0, 0.0), 0.0, 0.0])
    assert trip is not None and (trip.wheel, trip.reason) == ("w1", "stall")


# -- the real plant ------------------------------------------------------------------------------
def _settled(robot: Robot, world: World | None = None) -> Rig:
    rig = Rig(robot, world, sonar_period_s=0.05)
    rig.run(0.2)
    return rig


@pytest.mark.parametrize(
    ("speed", "mu", "reasons"),
    [(0.3, 0.8, {"load"}), (0.8, 0.8, {"load"}), (0.3, 2.0, {"current", "stall"})],
)
def test_driving_blind_into_a_wall_estops_within_half_a_second_of_contact(
    robot: Robot, speed: float, mu: float, reasons: set[str]
) -> None:
    # The world's plant (sim/plant.py) in-process, IPC-1's executive on the same virtual clock.
    # A wall at x = 1 m: the chassis (r 0.25 m) touches it when its centre reaches 0.75 m. On the
    # default floor the tyres of w1 and w3 slip at their grip (2.9 A unexplained: "load"); on a
    # grippy one (mu = 2, 131 N > the motor's 108 N) the wheels stall at the amplifier's 6 A,
    # above the 5 A motor protection, which trips first (at time_s), or the stall.
    from omnilab.robot import load_robot

    if mu != robot.wheels.friction_coefficient:
        robot = load_robot(None, [f"wheels.friction_coefficient={mu}"])
    world = World(name="wall", wall=(Wall(id="w", a_m=(1.0, -2.0), b_m=(1.0, 2.0)),))
    rig = _settled(robot, world)
    contact: list[float] = []

    def watch(r: Rig) -> None:
        if not contact and r.plant.truth().x >= 1.0 - 0.05 - 0.25 - 0.002:  # face - radius
            contact.append(r.plant.t)

    rig.watch.append(watch)
    rig.start(f"sonar off all\nspeed {speed}\nline by 2 0\n")
    assert rig.run(10.0, lambda: rig.c.system.mode is Mode.ESTOP)
    assert contact, "the robot never reached the wall"
    estop = next(e for e in rig.c.events if e["event"] == "estop")
    assert rig.plant.t - contact[0] <= 0.5
    assert estop["wheel"] in ("w1", "w3") and estop["reason"] in reasons, estop
    assert estop["wheel"] in estop["message"]


def _jog_back_and_forth(rig: Rig, seconds: float, step: Callable[[Rig], None]) -> float:
    """Full-speed jog forward, back, left, right, each for 1.2 s (abrupt reversals: the jog
    ramps at the max acceleration); returns the peak body speed by ground truth."""
    rig.c.jog.set_speed(rig.robot.limits.max_speed_m_s)
    order = (JogCommand.FORWARD, JogCommand.BACK, JogCommand.LEFT, JogCommand.RIGHT)
    peak, k = 0.0, 0
    while k * rig.dt < seconds and rig.c.system.mode is not Mode.ESTOP:
        if k % 50 == 0:  # the key repeat, well inside the deadman
            rig.c.jog.command(order[int(k * rig.dt / 1.2) % len(order)])
        step(rig)
        k += 1
        tr = rig.plant.truth()
        peak = max(peak, math.hypot(tr.vx, tr.vy))
    return peak


def _late_ticks(every: int, gap: int) -> Callable[[Rig], None]:
    """Every `every` ticks IPC-1's loop stalls for `gap` ms: the world runs on with the last
    duties, then IPC-1's scheduler catches up on its own clock (the missed ticks back to back on
    the state it finds, or a resync when more than its catch-up limit were missed)."""
    count = [0]

    def step(rig: Rig) -> None:
        count[0] += 1
        if count[0] % every == 0:
            for _ in range(gap):
                rig.plant.step(rig.dt)
                rig.seq += 1
                rig.drive.state = rig.plant.drive_state(rig.seq, rig.seq, False)
            rig.clock.advance(gap * rig.dt)
            while rig.sched.deadline(rig.sched.tick) <= rig.clock.now() + 1e-9:
                rig.sched.step()
        rig.step()

    return step


def _bunched_states(every: int) -> Callable[[Rig], None]:
    """IPC-1 on time, but drive states reach it only every `every` ticks (a starved receiver)."""
    count = [0]

    def step(rig: Rig) -> None:
        count[0] += 1
        rig.sched.step()
        rig.plant.step(rig.dt)
        rig.seq += 1
        if count[0] % every == 0:
            rig.drive.state = rig.plant.drive_state(rig.seq, rig.seq, False)

    return step


def _starved_world(every: int, spell: int, one_in: int) -> Callable[[Rig], None]:
    """IPC-1 on time; every `every` ticks the world starts a spell of `spell` ticks in which it
    makes one step in `one_in` ticks (a starved world process, slower than real time)."""
    count = [0]

    def step(rig: Rig) -> None:
        count[0] += 1
        phase = count[0] % every
        rig.sched.step()
        if phase >= spell or phase % one_in == 0:
            rig.plant.step(rig.dt)
            rig.seq += 1
            rig.drive.state = rig.plant.drive_state(rig.seq, rig.seq, False)

    return step


@pytest.mark.parametrize(
    "how",
    [
        "on time",
        "20 ms late every 100 ms",
        "35 ms late every 200 ms",
        "states in 10 ms bunches",
        "states in 15 ms bunches",
        "a world at 1/6 speed 0.4 s in 1 s",
    ],
)
def test_full_speed_jog_with_abrupt_reversals_never_trips(robot: Robot, how: str) -> None:
    # Jogging only accelerates the robot (1 m/s^2: < 0.9 A, explained). Late ticks and bunched
    # states make the servo catch up with several amperes and mislead the estimate for a gap
    # plus 40 ms at a time; the loop that bunched states make ring leaves its sampled current
    # biased, but not the model's current from the duties (docs/IPC1.md). None is a push.
    # (The old check, current above 2.2 A for 0.2 s, tripped in both bunched cases.)
    # 35 ms is the longest stall under the 40 ms drive timeout; a longer one is a drive hold
    # (tests/test_drive_hold.py), which halts the jog. A world that runs at a sixth of real
    # time falls behind IPC-1's clock by 5 ms every 6: the servo follows the plan on the world's
    # time line, and 40 ms behind is a hold ("world behind"); the key's repeat starts the jog
    # again: each hold lands the wheels, so the jog ramps up from rest in the 0.6 s of each
    # second the world keeps time (1 m/s^2: above 0.5 m/s). (Targets on IPC-1's clock ran ahead
    # of the wheels by up to 1 rad: 17 e-stops in 20 randomised runs of this kind.)
    steps = {
        "on time": Rig.step,
        "20 ms late every 100 ms": _late_ticks(100, 20),
        "35 ms late every 200 ms": _late_ticks(200, 35),
        "states in 10 ms bunches": _bunched_states(10),
        "states in 15 ms bunches": _bunched_states(15),
        "a world at 1/6 speed 0.4 s in 1 s": _starved_world(1000, 400, 6),
    }
    rig = _settled(robot)
    peak = _jog_back_and_forth(rig, 6.0, steps[how])
    estops = [e for e in rig.c.events if e["event"] == "estop"]
    assert not estops, estops
    if how.startswith("a world at"):
        holds = [e["why"] for e in rig.c.events if e["event"] == "drive_lost"]
        assert holds and set(holds) == {"world behind"}, holds
        assert peak > 0.5
    else:
        assert peak > 0.7  # it really jogged at (nearly) full speed
