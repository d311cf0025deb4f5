"""Overload check of the joint axes (paper module g): which wheel, why, and a latched trip.

The question is not "is the current high?" but "is the motor pushing against something?": hard
acceleration or a servo catching up draws a large current too, but the robot's own motion
explains it. So the load is the part of a motor's current that a drive-train model on filtered
encoder counts does not explain; it must exceed the limit on both the sensed and the modelled
current, on average over time_s. A motor-current and a following-error limit back it up. The trip
is latched until `reset()`.
The model, the estimator and the reasons for each default: docs/IPC1.md, "Overload check".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from operator import mul

import numpy as np

from ipc1_control.kinematics import OmniKinematics
from omnilab.robot import Overload, Robot

CONDITIONS = ("following_error", "current", "load")  # each has a timer; a tie trips the first
REASONS = ("following_error", "current", "load", "stall")  # stall: a load trip, wheel not turning
_EPS_S = 1e-9  # float sums of dt reach time_s a hair early or late; treat as reached


@dataclass(frozen=True)
class LoadEvidence:
    """What a load or stall trip was decided on, for the e-stop's event: the means over time_s
    of the tripped wheel's filtered currents, and how much history the estimate had."""

    sensor_a: float  # the motor-current sensor [A]
    model_a: float  # the amplifier model's current, (V - k N w) / R [A]; NaN without duties
    explained_a: float  # what the measured motion needs [A]
    speed_rad_s: float  # the wheel's filtered speed at the trip
    history_s: float  # world time since the estimate's history began (or began again)

    def as_dict(self) -> dict[str, float | None]:
        """JSON-ready (NaN as None)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: (v if v == v else None) for k, v in values.items()}


@dataclass(frozen=True)
class OverloadTrip:
    """Why the e-stop fired."""

    wheel: str
    wheel_index: int
    reason: str  # one of REASONS
    value: float  # what was above its limit: following error [rad], current or load current [A]
    limit: float
    held_s: float  # how long it was above
    evidence: LoadEvidence | None = None  # for a load or stall trip

    @property
    def message(self) -> str:
        what = {
            "following_error": f"following error {self.value:.3g} rad above {self.limit:.3g} rad",
            "current": f"motor current {self.value:.3g} A above {self.limit:.3g} A",
            "load": (
                f"load current {self.value:.3g} A not explained by the robot's motion"
                f" (limit {self.limit:.3g} A)"
            ),
            "stall": (
                f"stalled: load current {self.value:.3g} A with the wheel not turning"
                f" (limit {self.limit:.3g} A)"
            ),
        }[self.reason]
        return f"overload on wheel {self.wheel}: {what} for {self.held_s:.3f} s"


def _rows(matrix: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.asarray(matrix).tolist())


@dataclass(frozen=True)
class DriveModel:
    """The drive train and body as the load estimate needs them (see the module docstring)."""

    inertia_a_per_rad_s2: tuple[tuple[float, ...], ...]  # G (n, n): wheel accelerations -> A
    friction_a_per_rad_s: float  # b N / k: viscous friction at a wheel speed -> A
    twist_per_rad_s: tuple[tuple[float, ...], ...]  # A^+ (3, n): wheel speeds -> body twist
    wrench_a_per_n: tuple[tuple[float, ...], ...]  # B (n, 3): body wrench [N, N, N m] -> A
    mass_kg: float
    supply_voltage_v: float  # the amplifier: V = clamp(u, +-max_duty) Vs
    max_duty: float
    back_emf_v_s_rad: float  # k N: volts per rad/s of wheel
    resistance_ohm: float

    @classmethod
    def from_robot(cls, robot: Robot) -> DriveModel:
        m = robot.motor
        kin = OmniKinematics.from_robot(robot)
        a_plus = kin.pseudo_inverse  # (3, n)
        a_plus_t = np.linalg.pinv(kin.matrix.T)  # (n, 3): body wrench -> r_w * wheel forces
        j_wheel = robot.wheels.inertia_kg_m2 + m.rotor_inertia_kg_m2 * m.gear_ratio**2
        mass = np.diag([robot.body.mass_kg, robot.body.mass_kg, robot.body.inertia_kg_m2])
        per_nm = 1.0 / (m.gear_efficiency * m.gear_ratio * m.torque_constant_nm_a)  # A per N m
        g = (j_wheel * np.eye(kin.wheel_count) + a_plus_t @ mass @ a_plus) * per_nm
        return cls(
            inertia_a_per_rad_s2=_rows(g),
            friction_a_per_rad_s=m.viscous_friction_nm_s * m.gear_ratio / m.torque_constant_nm_a,
            twist_per_rad_s=_rows(a_plus),
            wrench_a_per_n=_rows(a_plus_t * per_nm),
            mass_kg=robot.body.mass_kg,
            supply_voltage_v=robot.amplifier.supply_voltage_v,
            max_duty=robot.amplifier.max_duty,
            back_emf_v_s_rad=m.torque_constant_nm_a * m.gear_ratio,
            resistance_ohm=m.resistance_ohm,
        )

    def explained_current_a(
        self, accel_rad_s2: Sequence[float], speed_rad_s: Sequence[float]
    ) -> list[float]:
        """Current each motor needs for these wheel accelerations and speeds (no slip) [A]."""
        rx, ry, rw = self.twist_per_rad_s
        vx, vy = sum(map(mul, rx, speed_rad_s)), sum(map(mul, ry, speed_rad_s))
        omega = sum(map(mul, rw, speed_rad_s))
        m_omega = self.mass_kg * omega
        fx, fy = -m_omega * vy, m_omega * vx  # m omega x v, the wrench that turns v with the body
        c = self.friction_a_per_rad_s
        out = []
        for g_row, (bx, by, _), w in zip(
            self.inertia_a_per_rad_s2, self.wrench_a_per_n, speed_rad_s, strict=True
        ):
            out.append(sum(map(mul, g_row, accel_rad_s2)) + c * w + bx * fx + by * fy)
        return out

    def voltage_v(self, duty: float) -> float:
        """Amplifier output for a duty (NaN gives the saturated value: it cannot hide a load)."""
        m = self.max_duty
        d = m if not duty <= m else -m if duty < -m else duty
        return d * self.supply_voltage_v


def _floats(values: Sequence[float] | np.ndarray) -> Sequence[float]:
    """Plain floats of a tick's per-wheel values (one call for an array; tuples as they are)."""
    if isinstance(values, (tuple, list)):
        return values
    if isinstance(values, np.ndarray):
        return values.tolist()
    return [float(v) for v in values]


def _span_sum(ring: list[float], start: int, count: int) -> float:
    """Sum of `count` ring entries from index `start` on (indices taken modulo the length)."""
    n = len(ring)  # (sums start at 0.0: compiled, an empty slice's int 0 is a type error)
    start %= n
    end = start + count
    if end <= n:
        return sum(ring[start:end], 0.0)
    return sum(ring[start:], 0.0) + sum(ring[: end - n], 0.0)


def _good_sums(
    history: Sequence[tuple[float, float, float]],
) -> tuple[float, int, float, int, float, int]:
    """(sum, count) of the estimates that are not NaN, for sensor, model and explained in turn:
    (sensor_sum, sensor_n, model_sum, model_n, explained_sum, explained_n).

    One pass, summed in history order as sum() adds floats (so the means are the ones a
    sum() of the good values gives); every 10 ms for each wheel, it was four lists a wheel."""
    s_sum = m_sum = e_sum = 0.0
    s_n = m_n = e_n = 0
    for sensor, model, explained in history:
        if sensor == sensor:
            s_sum += sensor
            s_n += 1
        if model == model:
            m_sum += model
            m_n += 1
        if explained == explained:
            e_sum += explained
            e_n += 1
    return s_sum, s_n, m_sum, m_n, e_sum, e_n


def _mean_load(history: Sequence[tuple[float, float, float]]) -> float:
    """Load of the mean currents over the history: both measurements must show it.

    Broken (NaN) estimates are left out of the means; if they are half of the history or
    more, that measurement counts as above any limit (NaN). A model absent throughout (no
    duties) leaves the sensor alone."""
    s_sum, s_n, m_sum, m_n, e_sum, e_n = _good_sums(history)
    n = len(history)
    sensor = s_sum / s_n if 2 * s_n > n else math.nan
    explained = e_sum / e_n if 2 * e_n > n else math.nan
    sensor_load = load_current_a(sensor, explained)
    if m_n == 0:
        return sensor_load
    model_load = load_current_a(m_sum / m_n if 2 * m_n > n else math.nan, explained)
    return model_load if not sensor_load <= model_load else sensor_load


def load_current_a(current_a: float, explained_a: float) -> float:
    """The part of |current| that the motion does not explain, in the motor's direction [A].

    NaN in, NaN out (the caller counts NaN as above any limit)."""
    if not (math.isfinite(current_a) and math.isfinite(explained_a)):
        return math.nan
    if current_a >= 0.0:
        return current_a - max(0.0, explained_a)
    return -current_a - max(0.0, -explained_a)


class OverloadMonitor:
    """Per-wheel timers on the load current, the motor current and the following error."""

    def __init__(
        self,
        config: Overload,
        wheel_names: Sequence[str],
        model: DriveModel,
        *,
        tick_s: float,
        eval_every: int,
        sample_s: float | None = None,
    ):
        if tick_s <= 0.0 or eval_every < 1 or (sample_s is not None and sample_s <= 0.0):
            raise ValueError("tick_s must be positive and eval_every at least 1")
        self.config = config
        self.wheel_names = tuple(wheel_names)
        self.model = model
        self.updates = 0  # calls of `update`: the ticks the check ran on (none through a hold)
        self.tick_s = tick_s
        self.eval_every = eval_every
        n = len(self.wheel_names)
        self.n = n
        # One estimate sample per world step (drive state); without seqs, one per call.
        self.sample_s = tick_s if sample_s is None else sample_s
        self.box = max(1, round(config.window_s / self.sample_s))
        # H = box (*) box is a trapezoid over 2 box - 1 ticks. Applied to running sums it needs
        # only sums of box values of a ring holding the last 2 box + 1 of them (see _estimate).
        self._ring_len = 2 * self.box + 1
        self._load_n = max(1, round(config.time_s / (eval_every * self.sample_s)))
        self._cleared()
        self._trip: OverloadTrip | None = None

    def _cleared(self) -> None:
        n, length = self.n, self._ring_len
        # Running sums per wheel, one entry per tick, and rings of their last values: of the
        # speed (wheel angle / tick), the sensor's current and the amplifier's voltage. Only
        # differences within a ring are used, so their size never costs precision that matters
        # (a wheel angle of 10^6 rad still leaves 10^-7 of its 1 ms unit).
        self._sums = [[0.0] * n for _ in range(3)]
        self._rings = [[[0.0] * length for _ in range(n)] for _ in range(3)]
        self._samples = 0  # samples appended (one per world step when the state's seq is known)
        self._filled = 0  # samples since the history (re)started: the window is whole at length
        self._model_samples = 0  # consecutive samples with duties: the model's window is whole
        self._bad_until = [0] * n  # a non-finite sample is in the window until this sample
        self._eval_block = 0  # samples // eval_every at the last estimate (one per block)
        self._last_seq: int | None = None  # the drive state's seq of the newest sample
        self._last_current: Sequence[float] = [0.0] * n  # its currents (to interpolate over)
        self._pending_v = [0.0] * n  # voltages of the duties sent since the newest sample
        self._pending_n = 0
        # The last time_s of estimates per wheel (one every eval_every calls): filtered sensor
        # current, model current, explained current.
        self._load_hist: list[list[tuple[float, float, float]]] = [
            [(0.0, 0.0, 0.0)] * self._load_n for _ in range(n)
        ]
        self._last_estimate: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * n
        self._load_count = 0
        self.mean_load_a: list[float] = [0.0] * n
        # timers[condition][wheel] [s], conditions in CONDITIONS order: plain floats.
        self._timers_s = [[0.0] * n for _ in CONDITIONS]
        # The latest estimate (every eval_every ticks), for the trip message and for tests.
        self.load_a: list[float] = [0.0] * n  # the smaller of the two measurements' load
        self.sensor_load_a: list[float] = [0.0] * n
        self.model_load_a: list[float] = [math.nan] * n  # NaN: no duties given
        self.speed_rad_s: list[float] = [0.0] * n

    @classmethod
    def from_robot(cls, robot: Robot) -> OverloadMonitor:
        rates = robot.rates
        return cls(
            robot.overload,
            [w.name for w in robot.wheels.wheel],
            DriveModel.from_robot(robot),
            tick_s=rates.servo_period_s,
            eval_every=rates.ticks(rates.kinematics_period_s),
            sample_s=rates.physics_period_s,
        )

    @property
    def tripped(self) -> OverloadTrip | None:
        return self._trip

    @property
    def timers_s(self) -> np.ndarray:
        """(condition, wheel) time each condition has held [s] (copy, for the report)."""
        return np.array(self._timers_s)

    @property
    def window_span_s(self) -> float:
        """How much history one load estimate uses (2 window_s): its delay behind a load."""
        return 2 * self.box * self.sample_s

    def reset(self) -> None:
        """Clear the latch, every timer and the estimate's history (operator's explicit reset)."""
        self._trip = None
        self._cleared()

    def _estimate(self) -> None:
        """Load current per wheel from the rings (every eval_every ticks).

        With S the running sum of a signal x (S_t - S_t-1 = x_t) and b = box:
        H x at t = (sum of S_t-b+1 .. S_t - sum of S_t-2b+1 .. S_t-b) / b^2, a trapezoid over
        x_t-2b+2 .. x_t; the second difference (S_t - 2 S_t-b + S_t-2b) / (b^2 tick) is H x'.
        The sensor's current is taken one tick earlier (it is sampled at the state, the speed and
        the model's current are means over the tick before it; see the module docstring).
        The model's current is (V - k N w) / R, so its H is (H V - k N H w) / R.
        """
        b, length = self.box, self._ring_len
        k = self._samples % length  # the oldest entry (t - 2b); the newest is k - 1
        scale, accel_scale = 1.0 / (b * b), 1.0 / (b * b * self.sample_s)
        speed_rings, sensor_rings, volt_rings = self._rings
        with_model = self._model_samples >= length
        emf, ohm = self.model.back_emf_v_s_rad, self.model.resistance_ohm
        speed, accel, sensor, model = [], [], [], []
        for w in range(self.n):
            if not (math.isfinite(self._sums[0][w]) and math.isfinite(self._sums[1][w])):
                # A non-finite sample poisoned the running sums: start this wheel's history
                # again and count its estimate as above the limit until the window is refilled.
                for kind in range(3):
                    self._sums[kind][w] = 0.0
                    self._rings[kind][w] = [0.0] * length
                self._bad_until[w] = self._samples + length
            ring = speed_rings[w]
            h_speed = (_span_sum(ring, k + b + 1, b) - _span_sum(ring, k + 1, b)) * scale
            speed.append(h_speed)
            accel.append((ring[k - 1] - 2.0 * ring[(k + b) % length] + ring[k]) * accel_scale)
            ring = sensor_rings[w]
            sensor.append((_span_sum(ring, k + b, b) - _span_sum(ring, k, b)) * scale)
            if with_model:
                ring = volt_rings[w]
                h_volt = (_span_sum(ring, k + b + 1, b) - _span_sum(ring, k + 1, b)) * scale
                model.append((h_volt - emf * h_speed) / ohm)
            else:
                model.append(math.nan)
        explained = self.model.explained_current_a(accel, speed)
        self.speed_rad_s = speed
        bad = [self._samples < until for until in self._bad_until]
        # The filtered currents themselves, for the mean over time_s (NaN: broken or absent).
        self._last_estimate = [
            (
                math.nan if bad[w] else sensor[w],
                math.nan if bad[w] or not with_model else model[w],
                explained[w],
            )
            for w in range(self.n)
        ]
        self.sensor_load_a = [
            math.nan if bad[w] else load_current_a(sensor[w], explained[w]) for w in range(self.n)
        ]
        if not with_model:  # no duties for the whole window: the sensor alone
            self.model_load_a = [math.nan] * self.n
            self.load_a = self.sensor_load_a
            return
        self.model_load_a = [
            math.nan if bad[w] else load_current_a(model[w], explained[w]) for w in range(self.n)
        ]
        # Both must be above the limit: the smaller decides (NaN, a broken sample, counts as
        # above in both).
        pairs = zip(self.sensor_load_a, self.model_load_a, strict=True)
        self.load_a = [m if not s <= m else s for s, m in pairs]

    def update(
        self,
        dt_s: float,
        following_error_rad: Sequence[float] | np.ndarray,
        current_a: Sequence[float] | np.ndarray,
        velocity_rad_s: Sequence[float] | np.ndarray,
        duty: Sequence[float] | np.ndarray | None = None,
        state_seq: int | None = None,
    ) -> OverloadTrip | None:
        """One servo tick (the state held for `dt_s`); return the (latched) trip, if any.

        `velocity_rad_s` is the measured wheel increment since the previous call divided by the
        tick (the servo's output), `current_a` the motor currents of the same drive state, `duty`
        the duties sent this tick (they act until the next), for the model's current, and
        `state_seq` the drive state's sequence number (the world's step count): with it the
        estimate is built on the world's time line, not on IPC-1's ticks, so a late or jittery
        loop, a repeated state or a missed one does not distort it (see the module docstring).
        """
        self.updates += 1
        if self._trip is not None:
            return self._trip
        c = self.config
        err_timers, cur_timers = self._timers_s[0], self._timers_s[1]
        dt = max(dt_s, 0.0)
        trip_s = c.time_s - _EPS_S
        due = False  # some timer reached time_s: find which below, in the tie-breaking order
        err_limit, cur_limit = c.following_error_limit_rad, c.current_limit_a
        # Plain floats: for three wheels a Python loop is several times cheaper than numpy calls,
        # and one tolist() is cheaper than indexing an array element by element.
        errs = _floats(following_error_rad)
        currents = _floats(current_a)
        speeds = _floats(velocity_rad_s)
        # The estimate's samples: world steps since the newest sample (1 without a seq).
        steps = 1
        if state_seq is not None:
            last, self._last_seq = self._last_seq, state_seq
            if last is not None:
                steps = (state_seq - last) & 0xFFFFFFFF
                if steps > self._ring_len:  # a hold, a restarted world: start the history again
                    self._restart()
                    steps = 1
        if steps == 1 and duty is not None and self._pending_n > 0:
            # The usual tick, in one loop: a new state one world step on, duties sent (the
            # same arithmetic as _append and the general path below).
            model = self.model
            vs, top, per_step = model.supply_voltage_v, model.max_duty, self.tick_s / self.sample_s
            pending, inv_n = self._pending_v, 1.0 / self._pending_n
            speed_sums, sensor_sums, volt_sums = self._sums
            speed_rings, sensor_rings, volt_rings = self._rings
            k = self._samples % self._ring_len
            duties = _floats(duty)
            for w in range(self.n):
                cur = currents[w]
                t = err_timers[w] = err_timers[w] + dt if not abs(errs[w]) <= err_limit else 0.0
                due = due or (t >= trip_s and t > 0.0)
                t = cur_timers[w] = cur_timers[w] + dt if not abs(cur) <= cur_limit else 0.0
                due = due or (t >= trip_s and t > 0.0)
                speed_rings[w][k] = speed_sums[w] = speed_sums[w] + speeds[w] * per_step
                sensor_rings[w][k] = sensor_sums[w] = sensor_sums[w] + cur
                volt_rings[w][k] = volt_sums[w] = volt_sums[w] + pending[w] * inv_n
                u = duties[w]
                pending[w] = (top if not u <= top else -top if u < -top else u) * vs
            self._pending_n = 1
            self._last_current = currents if isinstance(currents, tuple) else list(currents)
            self._samples += 1
            self._filled += 1
            self._model_samples += 1
            return self._evaluate(due, following_error_rad, current_a)
        for w in range(self.n):
            # `not (x <= limit)` is True for NaN: a broken measurement counts as above.
            t = err_timers[w] = err_timers[w] + dt if not abs(errs[w]) <= err_limit else 0.0
            due = due or (t >= trip_s and t > 0.0)
            t = cur_timers[w] = cur_timers[w] + dt if not abs(currents[w]) <= cur_limit else 0.0
            due = due or (t >= trip_s and t > 0.0)
        if steps:
            self._append(steps, currents, speeds)
        if duty is None:
            self._model_samples = 0
            self._pending_n = 0
        else:
            vs, top = self.model.supply_voltage_v, self.model.max_duty
            pending = self._pending_v
            for w, u in enumerate(_floats(duty)):
                # clamp(u, +-max_duty) Vs; NaN gives the saturated value (it cannot hide a load)
                pending[w] += (top if not u <= top else -top if u < -top else u) * vs
            self._pending_n += 1
        return self._evaluate(due, following_error_rad, current_a)

    def _evaluate(
        self,
        due: bool,
        following_error_rad: Sequence[float] | np.ndarray,
        current_a: Sequence[float] | np.ndarray,
    ) -> OverloadTrip | None:
        """Every eval_every samples (world steps) the load estimate and its mean; then the
        trip, if one is due. On the world's time line, as the samples: a starved world's few
        states are not averaged as though they were time_s of them."""
        c = self.config
        load_timers = self._timers_s[2]
        trip_s = c.time_s - _EPS_S
        block = self._samples // self.eval_every
        due_estimate = block != self._eval_block and self._filled >= self._ring_len
        self._eval_block = block
        if due_estimate:
            self._estimate()
            # The load of the currents averaged over time_s (the last `_load_n` estimates): a
            # push is sustained; the servo's ripple at a wall is no reason to start counting
            # again, and averaging before taking the load keeps an oscillating explanation
            # (a slipping wheel's speed ringing) from biasing it low.
            step = self.eval_every * self.sample_s
            limit, n_avg = c.load_current_limit_a, self._load_n
            slot = self._load_count % n_avg
            self._load_count += 1
            for w, estimate in enumerate(self._last_estimate):
                hist = self._load_hist[w]
                hist[slot] = estimate
                if self._load_count < n_avg:
                    continue
                mean = self.mean_load_a[w] = _mean_load(hist)
                t = load_timers[w] = n_avg * step if not mean <= limit else 0.0
                due = due or (t >= trip_s and t > 0.0)
        if not due:
            return None
        return self._latch(following_error_rad, current_a)

    def _evidence(self, w: int) -> LoadEvidence:
        """The tripped wheel's mean currents over time_s (broken samples left out)."""

        s_sum, s_n, m_sum, m_n, e_sum, e_n = _good_sums(self._load_hist[w])
        return LoadEvidence(
            sensor_a=s_sum / s_n if s_n else math.nan,
            model_a=m_sum / m_n if m_n else math.nan,
            explained_a=e_sum / e_n if e_n else math.nan,
            speed_rad_s=self.speed_rad_s[w],
            history_s=self._filled * self.sample_s,
        )

    def _restart(self) -> None:
        """Start the estimate's history again (its load timers with it): nothing is known of
        what happened in a gap longer than the window."""
        self._filled = 0
        self._model_samples = 0
        self._timers_s[2] = [0.0] * self.n
        self._load_count = 0

    def _append(self, steps: int, currents: Sequence[float], speeds: Sequence[float]) -> None:
        """Extend the running sums by `steps` world steps ending at this drive state.

        Over missed states the wheel angle is spread evenly (constant speed), the sensor's current
        interpolated from the previous sample, and the duties sent meanwhile averaged: the
        voltage they applied during those steps.
        """
        speed_sums, sensor_sums, volt_sums = self._sums
        speed_rings, sensor_rings, volt_rings = self._rings
        length = self._ring_len
        per_step = self.tick_s / (self.sample_s * steps)  # increment / tick -> per world step
        with_volts = self._pending_n > 0
        inv_n = 1.0 / self._pending_n if with_volts else 0.0
        last_current = self._last_current
        for w in range(self.n):
            speed, cur = speeds[w] * per_step, currents[w]
            volt = self._pending_v[w] * inv_n
            k = self._samples % length
            if steps == 1:
                speed_rings[w][k] = speed_sums[w] = speed_sums[w] + speed
                sensor_rings[w][k] = sensor_sums[w] = sensor_sums[w] + cur
                if with_volts:  # the duties sent since the last state drove this increment
                    volt_rings[w][k] = volt_sums[w] = volt_sums[w] + volt
                continue
            c0, dc = last_current[w], (cur - last_current[w]) / steps
            s_sum, c_sum, v_sum = speed_sums[w], sensor_sums[w], volt_sums[w]
            s_ring, c_ring, v_ring = speed_rings[w], sensor_rings[w], volt_rings[w]
            for j in range(1, steps + 1):
                kj = (k + j - 1) % length
                s_sum += speed
                c_sum += c0 + dc * j
                s_ring[kj], c_ring[kj] = s_sum, c_sum
                if with_volts:
                    v_sum += volt
                    v_ring[kj] = v_sum
            speed_sums[w], sensor_sums[w], volt_sums[w] = s_sum, c_sum, v_sum
        self._last_current = list(currents)
        self._samples += steps
        self._filled += steps
        self._model_samples = self._model_samples + steps if with_volts else 0
        self._pending_v = [0.0] * self.n
        self._pending_n = 0

    def _latch(
        self,
        following_error_rad: Sequence[float] | np.ndarray,
        current_a: Sequence[float] | np.ndarray,
    ) -> OverloadTrip | None:
        c = self.config
        trip_s = c.time_s - _EPS_S
        for r, timers in enumerate(self._timers_s):  # condition order, then wheel order: a tie
            for w, held_s in enumerate(timers):
                if not (held_s >= trip_s and held_s > 0.0):
                    continue
                evidence = None
                if r == 0:
                    reason = "following_error"
                    value, limit = abs(float(following_error_rad[w])), c.following_error_limit_rad
                elif r == 1:
                    reason, value, limit = "current", abs(float(current_a[w])), c.current_limit_a
                else:
                    # Loaded with the wheel not turning: a stall (blocked wheel, grippy floor).
                    turning = abs(self.speed_rad_s[w]) >= c.stall_speed_rad_s
                    reason = "load" if turning else "stall"
                    value, limit = self.mean_load_a[w], c.load_current_limit_a
                    evidence = self._evidence(w)
                self._trip = OverloadTrip(
                    wheel=self.wheel_names[w],
                    wheel_index=w,
                    reason=reason,
                    value=value,
                    limit=float(limit),
                    held_s=held_s,
                    evidence=evidence,
                )
                return self._trip
        return None
