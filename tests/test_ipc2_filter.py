"""The per-sensor sonar filter: convergence, spike rejection, tracking, lost echoes."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ipc2_sonar.filter import CvKalman, FilterpyCv, SonarTrack, median_of
from omnilab.robot import SonarFilter

DT_S = 0.120  # one full cycle of the default schedule on a 1 ms tick (4 groups x 30 ms)
PARAMS = SonarFilter()  # measurement 0.02 m, accel 2 m/s^2, gate 0.5 m, median 3, 3 misses


def test_static_wall_converges_with_the_kalman_noise_reduction() -> None:
    """Steady state of a constant-velocity Kalman filter with piecewise-constant white
    acceleration (the Q of Q_discrete_white_noise) is the alpha-beta filter of Kalata's tracking
    index lambda = sigma_a dt^2 / sigma_r. Here dt = 0.03 s (one group window):
    lambda = 2 * 0.0009 / 0.02 = 0.09, alpha = -(l^2 + 8 l - (l + 4) sqrt(l^2 + 8 l)) / 8 = 0.345,
    beta = (l^2 + 4 l - l sqrt(l^2 + 8 l)) / 4 = 0.073.
    - The filter's own posterior variance is P = K1 R = alpha R: std ratio sqrt(0.345) = 0.587.
    - On a wall that really is static (no acceleration at all) the output noise is that of a
      fixed-gain alpha-beta filter on white noise, variance ratio
      (2 a^2 + 2 b - 3 a b) / (a (4 - 2 a - b)) = 0.276: std ratio sqrt(0.276) = 0.525.
    """
    dt = 0.03
    rng = np.random.default_rng(1)
    track = SonarTrack(0, PARAMS)
    true_m = 2.0
    out = []
    for k in range(600):
        r = track.update(k * dt, true_m + rng.normal(0.0, PARAMS.measurement_std_m))
        out.append(r.filtered_m)
    assert r.valid and r.misses == 0
    assert r.std_m / PARAMS.measurement_std_m == pytest.approx(math.sqrt(0.345), rel=0.02)
    late = np.array(out[100:])
    assert abs(late.mean() - true_m) < 0.005  # 500 samples of 0.01 m std: mean within 5 mm
    # measured noise reduction agrees with the derivation (sampling error ~ 1/sqrt(500) ~ 5 %)
    assert late.std() / PARAMS.measurement_std_m == pytest.approx(0.525, rel=0.2)


def test_an_injected_spike_is_rejected() -> None:
    rng = np.random.default_rng(2)
    track = SonarTrack(3, PARAMS)
    for k in range(30):
        track.update(k * DT_S, 1.5 + rng.normal(0.0, 0.005))
    spike = track.update(30 * DT_S, 4.2)  # a multipath echo far beyond the wall
    assert spike.rejected and spike.valid and spike.raw_m == 4.2
    assert spike.filtered_m == pytest.approx(1.5, abs=0.02)
    after = track.update(31 * DT_S, 1.5)
    assert not after.rejected and after.misses == 0
    assert after.filtered_m == pytest.approx(1.5, abs=0.02)
    assert track.stats.spikes == 1


def test_a_real_step_is_taken_at_its_second_echo() -> None:
    """A box appearing at 1.0 m in front of a wall at 3.0 m: the first echo looks like a spike,
    the second makes the median (of 3) agree, and the track restarts at the box."""
    track = SonarTrack(0, PARAMS)
    for k in range(20):
        track.update(k * DT_S, 3.0)
    first = track.update(20 * DT_S, 1.0)
    assert first.rejected and first.filtered_m == pytest.approx(3.0, abs=0.01)
    second = track.update(21 * DT_S, 1.0)
    assert not second.rejected and second.filtered_m == pytest.approx(1.0, abs=1e-9)
    assert track.stats.steps == 1


def test_a_box_moving_towards_the_robot_is_tracked_with_bounded_lag() -> None:
    """A box closing at 0.5 m/s from 4 m. A constant-velocity model has no steady-state error on
    a constant rate (the ramp is in its model), so once the rate is learned the error is the
    noise's: within 3 filtered std (3 * 0.525 * 5 mm noise ~ 8 mm) plus margin: 2 cm."""
    rng = np.random.default_rng(3)
    params = replace(PARAMS, measurement_std_m=0.005)
    track = SonarTrack(0, params)
    speed = -0.5  # [m/s]
    errors = []
    for k in range(50):
        t = k * DT_S
        true_m = 4.0 + speed * t
        r = track.update(t, true_m + rng.normal(0.0, 0.005))
        assert r.valid and not r.rejected
        assert r.filtered_m is not None
        errors.append(r.filtered_m - true_m)
    assert max(abs(e) for e in errors[15:]) < 0.02
    # the rate is learned too, within 3 of the filter's own standard deviations of it
    rate_std = math.sqrt(track.estimator.rate_var)
    assert rate_std < 0.2
    assert track.last.rate_m_s == pytest.approx(speed, abs=3 * rate_std)


def test_lost_echoes_lead_to_invalid_not_stale() -> None:
    track = SonarTrack(0, PARAMS)
    for k in range(20):
        track.update(k * DT_S, 2.0 - 0.3 * k * DT_S)  # closing at 0.3 m/s
    last_good_t = 19 * DT_S
    stds = []
    for m in range(1, PARAMS.max_misses + 1):
        r = track.update(last_good_t + m * DT_S, None)
        # still valid for max_misses pings: the prediction (moving on), with a wider std
        assert r.valid and r.misses == m
        assert r.age_s == pytest.approx(m * DT_S)
        assert r.filtered_m == pytest.approx(2.0 - 0.3 * (19 + m) * DT_S, abs=0.01)
        stds.append(r.std_m)
    assert stds == sorted(stds) and stds[-1] > stds[0]
    gone = track.update(last_good_t + (PARAMS.max_misses + 1) * DT_S, None)
    assert not gone.valid and gone.filtered_m is None
    assert gone.misses == PARAMS.max_misses + 1
    # the next echo starts a new track at once, wherever it is
    back = track.update(last_good_t + 10 * DT_S, 0.8)
    assert back.valid and back.filtered_m == pytest.approx(0.8)


def test_zero_misses_allowed_means_invalid_at_the_first_miss() -> None:
    track = SonarTrack(0, replace(PARAMS, max_misses=0))
    track.update(0.0, 1.0)
    assert not track.update(DT_S, None).valid


def test_never_heard_anything_is_invalid() -> None:
    track = SonarTrack(0, PARAMS)
    r = track.update(0.0, None)
    assert not r.valid and r.filtered_m is None and math.isinf(r.age_s)


@pytest.mark.parametrize("dt", [0.12, 0.120000000000001, 0.03, 1.5])
def test_the_kept_process_noise_is_filterpys_and_cannot_change(dt: float) -> None:
    # Each step's Q is kept per (dt, var) instead of rebuilt by filterpy at every ping; it must
    # be the very matrix filterpy's Q_discrete_white_noise builds (the constant-velocity
    # model's var * [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]), and shared, so never writable.
    from filterpy.common import Q_discrete_white_noise

    from ipc2_sonar.filter import _process_noise

    q = _process_noise(dt, 0.25)
    assert np.array_equal(q, Q_discrete_white_noise(dim=2, dt=dt, var=0.25))
    assert np.array_equal(q, 0.25 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]))
    assert _process_noise(dt, 0.25) is q
    with pytest.raises(ValueError):
        q[0, 0] = 1.0


# The floats against filterpy: the same model, the same formulas (F P F^T + Q, the Joseph
# update); numpy's 2x2 products sum in another order and filterpy multiplies by 1/S where the
# floats divide. Such errors are relative to the magnitudes the arithmetic carried, not to the
# result: a rate that ends small after large innovations is their difference (hypothesis found
# -1.16e-5 after a 3 m innovation through a gain whose variance fell from 1e-2 to 1e-8, the two
# 1.7e-15 apart). So each quantity is compared against the running magnitude of its terms:
# `_Magnitudes` evaluates every formula of `CvKalman` on absolute values, sums in place of
# differences (the textbook running error bound, Higham ch. 3), so each quantity's M is the sum
# of the absolute values of everything that was added to form it. A step's formula has at most
# 8 roundings, each at most eps/2 of a term M bounds: at most 4 eps M in either implementation,
# 8 eps M between them; errors carried from earlier steps enter through the same terms, so after
# k steps the two differ by at most about 8 eps M k. (Seen over 6000 random sequences of up to
# 100 steps: at most 2.3 eps M, so the bound is loose but not empty: 1e-12 of the result, the
# old tolerance, is below it exactly where terms cancelled.)
EPS = 2.0**-52
REL = 1e-12  # the track-level test below, on quantities that never cancel


class _Magnitudes:
    """`CvKalman`'s formulas on magnitudes: each field bounds the absolute sum of the terms
    that formed it. The gains use the reference's own positive prior variance, so S = P00 + R
    is exact up to rounding and k0 = P00 / S <= 1."""

    def __init__(self, z0_m: float, range_var_m2: float, rate_var: float) -> None:
        self.range_m, self.rate_m_s = abs(z0_m), 0.0
        self.p00, self.p01, self.p11 = range_var_m2, 0.0, rate_var

    def predict(self, dt_s: float, accel_var: float) -> None:
        p00, p01, p11 = self.p00, self.p01, self.p11
        dt2 = dt_s * dt_s
        self.range_m += dt_s * self.rate_m_s
        self.p00 = p00 + dt_s * p01 + dt_s * (p01 + dt_s * p11) + accel_var * dt2 * dt2 / 4
        self.p01 = p01 + dt_s * p11 + accel_var * dt2 * dt_s / 2
        self.p11 = p11 + accel_var * dt2

    def update(self, z_m: float, meas_var_m2: float, prior_range_var_m2: float) -> None:
        p00, p01, p11 = self.p00, self.p01, self.p11
        y = abs(z_m) + self.range_m
        s = prior_range_var_m2 + meas_var_m2
        k0, k1 = prior_range_var_m2 / s, p01 / s
        self.range_m += k0 * y
        self.rate_m_s += k1 * y
        a = 1.0 + k0
        r = meas_var_m2
        self.p00 = a * p00 * a + k0 * r * k0
        self.p01 = a * (p01 + k1 * p00) + k0 * r * k1
        self.p11 = (k1 * p00 + p01) * k1 + (p11 + k1 * p01) + k1 * r * k1

    def of(self, name: str) -> float:
        return {
            "range_m": self.range_m,
            "rate_m_s": self.rate_m_s,
            "range_var_m2": self.p00,
            "rate_var": self.p11,
        }[name]


operations = st.lists(
    st.one_of(
        st.tuples(st.just("predict"), st.floats(1e-3, 2.0), st.floats(0.01, 25.0)),
        st.tuples(st.just("update"), st.floats(0.05, 6.0), st.floats(1e-4, 0.1)),
    ),
    min_size=1,
    max_size=100,
)


@settings(max_examples=200, deadline=None)
@given(z0=st.floats(0.05, 6.0), std=st.floats(1e-3, 0.1), ops=operations)
@example(  # the case that failed a tolerance of 1e-12 of the largest value had (see above)
    z0=4.0,
    std=0.099609375,
    ops=[("update", 1.0, 1e-4), ("predict", 0.25, 1.0), ("update", 1.0, 0.0625)],
)
def test_the_float_kalman_is_filterpys_within_rounding(
    z0: float, std: float, ops: list[tuple[str, float, float]]
) -> None:
    floats, reference = CvKalman(), FilterpyCv()
    for est in (floats, reference):
        est.start(z0, std**2, 1.0)
    magnitudes = _Magnitudes(z0, std**2, 1.0)
    names = ("range_m", "rate_m_s", "range_var_m2", "rate_var")
    for k, (op, a, b) in enumerate(ops, start=1):
        if op == "predict":  # a = dt [s], b = acceleration variance [m^2/s^4]
            floats.predict(a, b)
            reference.predict(a, b)
            magnitudes.predict(a, b)
        else:  # a = the range measured [m], b = its standard deviation [m]
            magnitudes.update(a, b**2, reference.range_var_m2)
            floats.update(a, b**2)
            reference.update(a, b**2)
        for name in names:
            assert getattr(floats, name) == pytest.approx(
                getattr(reference, name), rel=0.0, abs=8 * EPS * k * magnitudes.of(name)
            ), (name, op, k)


def test_a_track_on_floats_reads_what_the_filterpy_track_reads() -> None:
    # One echo stream with everything a track meets: a slow approach with noise, spikes the gate
    # rejects, lost echoes, a step to a new range (the median restarts the track), and enough
    # misses to drop it.
    rng = np.random.default_rng(7)
    floats, reference = SonarTrack(0, PARAMS), SonarTrack(0, PARAMS, FilterpyCv)
    seen = set()
    for k in range(400):
        t = k * DT_S
        z: float | None = 3.0 - 0.2 * t + float(rng.normal(0.0, 0.01))
        if k % 37 == 5:
            z = 0.6  # a spike
        elif 200 <= k < 260:
            z = 1.2 + float(rng.normal(0.0, 0.01))  # something stepped in front
        elif k % 11 == 3 or 300 <= k < 330:
            z = None  # lost echoes, then a long gap
        a, b = floats.update(t, z), reference.update(t, z)
        assert (a.valid, a.rejected, a.misses, a.raw_m) == (b.valid, b.rejected, b.misses, b.raw_m)
        seen.add((a.valid, a.rejected))
        if a.valid:
            assert b.filtered_m is not None
            assert a.filtered_m == pytest.approx(b.filtered_m, rel=REL)
            assert a.rate_m_s == pytest.approx(b.rate_m_s, rel=REL, abs=1e-15)
            assert a.std_m == pytest.approx(b.std_m, rel=REL)
    assert floats.stats == reference.stats
    assert floats.stats.spikes > 0 and floats.stats.steps > 0 and floats.stats.invalidations > 0
    assert {(True, False), (False, False)} <= seen


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False),
        min_size=1,
        max_size=9,
    )
)
def test_the_step_vote_median_is_numpys_bit_for_bit(values: list[float]) -> None:
    """The median that decides a real step (`median_of`, plain floats: np.median's first call
    costs ~11 ms inside the tick) equals np.median exactly, windows odd and even."""
    assert median_of(deque(values)) == float(np.median(values))
