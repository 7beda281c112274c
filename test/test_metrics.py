"""Tests of panda_bench_analysis.metrics against analytic answers."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from panda_bench_analysis import metrics as m

DT = 1e-4


def grid(t_end, dt=DT, t0=0.0):
    """Uniform grid t0, t0+dt, ..., t0+t_end (inclusive)."""
    n = int(round(t_end / dt)) + 1
    return t0 + np.arange(n) * dt


# ---------------------------------------------------------------------------
# Step responses
# ---------------------------------------------------------------------------

T1ST = 0.1


def first_order(y0=0.0, y_final=1.0, t_end=1.0):
    t = grid(t_end)
    return t, y0 + (y_final - y0) * (1.0 - np.exp(-t / T1ST))


@pytest.mark.parametrize("y0,y_final", [(0.0, 1.0), (0.0, -1.0), (0.5, -1.5), (-2.0, 1.0)])
def test_first_order_step(y0, y_final):
    t, y = first_order(y0, y_final)
    step = abs(y_final - y0)
    assert m.rise_time(t, y, y0, y_final) == pytest.approx(T1ST * math.log(9), abs=DT)
    assert m.rise_time(t, y, y0, y_final, 0.05, 0.95) == pytest.approx(
        T1ST * math.log(19), abs=DT)

    exact = T1ST * math.log(50)
    st = m.settling_time_relative(t, y, y0, y_final, 0.02)
    # first sample inside the band after the exact crossing
    assert -1e-12 <= st - exact <= DT + 1e-12
    st_abs = m.settling_time(t, y, y_final, 0.02 * step)
    assert st_abs == pytest.approx(st, abs=1e-12)
    assert m.overshoot_percent(y, y0, y_final) == 0.0


def test_settling_time_relative_to_t_start():
    # step applied at ts = 0.3 s: settling time is measured from ts
    ts = 0.3
    t = grid(1.5)
    y = np.where(t < ts, 0.0, 1.0 - np.exp(-(t - ts) / T1ST))
    exact = T1ST * math.log(50)
    st = m.settling_time(t, y, 1.0, 0.02, t_start=ts)
    assert -1e-9 <= st - exact <= DT + 1e-9
    # from t[0] it is simply ts later
    assert m.settling_time(t, y, 1.0, 0.02) == pytest.approx(st + ts, abs=1e-9)


ZETA, WN = 0.3, 10.0
SIGMA = ZETA * WN
WD = WN * math.sqrt(1 - ZETA**2)
PHI = math.acos(ZETA)


def second_order_shape(t):
    return 1.0 - np.exp(-SIGMA * t) / math.sqrt(1 - ZETA**2) * np.sin(WD * t + PHI)


def exact_last_crossing(frac):
    """Exact last time |y - 1| = frac, from the envelope peaks.

    The deviation peaks at t_k = k*pi/wd with |dev| = exp(-sigma t_k); the
    last band exit is after the last peak above the band, before the next
    zero of the deviation.
    """
    k = 0
    while math.exp(-SIGMA * (k + 1) * math.pi / WD) > frac:
        k += 1
    t_k = k * math.pi / WD
    m_zero = math.ceil((WD * t_k + PHI) / math.pi + 1e-12)
    t_zero = (m_zero * math.pi - PHI) / WD

    def dev_minus_band(s):
        return math.exp(-SIGMA * s) / math.sqrt(1 - ZETA**2) * abs(math.sin(WD * s + PHI)) - frac

    return brentq(dev_minus_band, t_k, t_zero, xtol=1e-13)


@pytest.mark.parametrize("y0,y_final", [(0.0, 1.0), (0.0, -1.0), (1.0, -2.0)])
def test_second_order_underdamped(y0, y_final):
    t = grid(3.0)
    y = y0 + (y_final - y0) * second_order_shape(t)
    os_exact = 100 * math.exp(-ZETA * math.pi / math.sqrt(1 - ZETA**2))
    assert m.overshoot_percent(y, y0, y_final) == pytest.approx(os_exact, rel=1e-3)

    exact = exact_last_crossing(0.02)
    assert 0.9 < exact < 1.3  # sanity: after the 3rd peak at 3*pi/wd ~ 0.99 s
    st = m.settling_time_relative(t, y, y0, y_final, 0.02)
    assert -1e-12 <= st - exact <= DT + 1e-12

    # 10 % band as well (last exit after an earlier peak, the 2nd)
    exact10 = exact_last_crossing(0.10)
    assert 2 * math.pi / WD < exact10 < 3 * math.pi / WD
    st10 = m.settling_time_relative(t, y, y0, y_final, 0.10)
    assert -1e-12 <= st10 - exact10 <= DT + 1e-12

    # rise time: first crossings on the monotone part before the first peak
    def g(s, lvl):
        return float(second_order_shape(np.array(s))) - lvl

    tr = brentq(g, 0, math.pi / WD, args=(0.9,)) - brentq(g, 0, math.pi / WD, args=(0.1,))
    assert m.rise_time(t, y, y0, y_final) == pytest.approx(tr, abs=DT / 10)


def test_settling_never_and_always():
    t = grid(2.0, dt=1e-3)
    y = 1.0 + 0.1 * np.cos(2 * np.pi * 3 * t)  # oscillates, ends outside 0.01
    assert math.isnan(m.settling_time(t, y, 1.0, 0.01))
    assert math.isnan(m.settling_time_relative(t, y, 0.0, 1.0, 0.02))
    assert m.settling_time(t, y, 1.0, 0.2) == 0.0  # never outside
    # ends outside the band -> NaN even though it was inside before
    y2 = np.ones_like(t)
    y2[-1] = 1.5
    assert math.isnan(m.settling_time(t, y2, 1.0, 0.01))
    # only the last-but-one sample outside -> settles at the last sample
    y3 = np.ones_like(t)
    y3[-2] = 1.5
    assert m.settling_time(t, y3, 1.0, 0.01) == pytest.approx(t[-1] - t[0])
    # rise time undefined if the high level is never reached
    assert math.isnan(m.rise_time(t, 0.5 * np.ones_like(t), 0.0, 1.0))
    # zero step: undefined
    assert math.isnan(m.overshoot_percent(y, 1.0, 1.0))


def test_time_to_reach():
    t = grid(1.0)
    e = 0.5 * np.exp(-t / 0.1)
    exact = 0.1 * math.log(0.5 / 0.01)
    r = m.time_to_reach(t, e, 0.01)
    assert -1e-12 <= r - exact <= DT + 1e-12
    # measured from t_start
    r2 = m.time_to_reach(t, e, 0.01, t_start=0.2)
    assert r2 == pytest.approx(r - 0.2, abs=1e-9)
    # 2-D: per joint, and all-joints condition is the slowest joint
    E = np.column_stack([e, 2 * e, -e])
    rj = m.time_to_reach(t, E, 0.01)
    assert rj.shape == (3,)
    exact2 = 0.1 * math.log(1.0 / 0.01)
    assert -1e-12 <= rj[1] - exact2 <= DT + 1e-12
    assert rj[0] == pytest.approx(r) and rj[2] == pytest.approx(r)
    assert m.time_to_reach_all(t, E, 0.01) == pytest.approx(rj[1])
    # never reached
    assert math.isnan(m.time_to_reach_all(t, E + 1.0, 0.01))


# ---------------------------------------------------------------------------
# Error integrals
# ---------------------------------------------------------------------------


def test_error_integrals_exponential():
    t = grid(10.0)
    e = np.exp(-t)
    assert m.iae(t, e) == pytest.approx(1 - math.exp(-10), rel=1e-7)
    assert m.iae(t, -e) == pytest.approx(1 - math.exp(-10), rel=1e-7)
    assert m.ise(t, e) == pytest.approx((1 - math.exp(-20)) / 2, rel=1e-7)
    assert m.itae(t, e) == pytest.approx(1 - 11 * math.exp(-10), rel=1e-7)
    # segment not starting at 0: t0 defaults to the segment start
    ts = t + 2.0
    assert m.itae(ts, e) == pytest.approx(1 - 11 * math.exp(-10), rel=1e-7)
    # explicit t0 = 0: ∫_2^12 t e^{-(t-2)} dt = 3 - 13 e^{-10}
    assert m.itae(ts, e, t0=0.0) == pytest.approx(3 - 13 * math.exp(-10), rel=1e-7)


def test_rmse_and_steady_state():
    t = np.arange(10000) * DT  # exactly one period, endpoint excluded
    e = 0.3 * np.sin(2 * np.pi * t)
    assert m.rmse(e) == pytest.approx(0.3 / math.sqrt(2), rel=1e-9)
    assert m.rmse([3.0, -4.0]) == pytest.approx(math.sqrt(12.5))

    t = grid(10.0)
    e = np.where(t < 9.0, 1.0, -0.05)
    assert m.steady_state_error(t, e, 0.5) == pytest.approx(0.05)
    assert m.steady_state_error(t, e, 20.0) == pytest.approx(np.mean(np.abs(e)))
    E = np.column_stack([e, 2 * e])
    np.testing.assert_allclose(m.steady_state_error(t, E, 0.5), [0.05, 0.1])


# ---------------------------------------------------------------------------
# Torque jitter
# ---------------------------------------------------------------------------

FS = 1000.0


def sine(f, a=2.0, c=3.0, t_end=2.0):
    t = np.arange(int(round(t_end * FS)) + 1) / FS
    return t, c + a * np.sin(2 * np.pi * f * t)


@pytest.mark.parametrize("f", [5.0, 7.0, 23.0])
def test_total_variation_and_rms_rate(f):
    a = 2.0
    t, tau = sine(f, a)
    assert m.total_variation_rate(t, tau) == pytest.approx(4 * a * f, rel=1e-3)
    assert m.rms_rate(t, tau) == pytest.approx(2 * np.pi * f * a / math.sqrt(2), rel=1e-2)


@pytest.mark.parametrize("f", [0.8, 2.3, 5.0, 7.3, 23.1, 123.4])
def test_dominant_frequency_sinusoid(f):
    t, tau = sine(f, t_end=10.0)
    assert m.dominant_frequency(t, tau) == pytest.approx(f, rel=1e-2)


def test_dominant_frequency_picks_largest_and_respects_fmin():
    t = np.arange(10001) / FS
    tau = 1.0 * np.sin(2 * np.pi * 8.0 * t) + 0.3 * np.sin(2 * np.pi * 40.0 * t)
    assert m.dominant_frequency(t, tau) == pytest.approx(8.0, rel=1e-2)
    assert m.dominant_frequency(t, tau, fmin=20.0) == pytest.approx(40.0, rel=1e-2)
    T = np.column_stack([np.sin(2 * np.pi * 6.0 * t), np.sin(2 * np.pi * 31.0 * t),
                         np.full_like(t, 2.0)])
    d = m.dominant_frequency(t, T)
    assert d.shape == (3,)
    np.testing.assert_allclose(d[:2], [6.0, 31.0], rtol=1e-2)
    assert math.isnan(d[2])


def test_high_frequency_ratio():
    t, hi = sine(50.0, t_end=10.0)
    _, lo = sine(2.0, t_end=10.0)
    assert m.high_frequency_ratio(t, hi, 10.0) > 0.99
    assert m.high_frequency_ratio(t, lo, 10.0) < 0.01
    mix = np.sin(2 * np.pi * 2.0 * t) + 0.5 * np.sin(2 * np.pi * 50.0 * t)
    # power ratio 0.25 / (1 + 0.25)
    assert m.high_frequency_ratio(t, mix, 10.0) == pytest.approx(0.2, abs=0.01)
    assert m.high_frequency_ratio(t, np.full_like(t, 3.7)) == 0.0
    assert math.isnan(m.dominant_frequency(t, np.full_like(t, 3.7)))
    r = m.high_frequency_ratio(t, np.column_stack([hi, lo]), 10.0, nperseg=512)
    assert r.shape == (2,) and r[0] > 0.99 and r[1] < 0.01


# ---------------------------------------------------------------------------
# Disturbance robustness
# ---------------------------------------------------------------------------

D, TAU1, TAU2 = 0.1, 0.1, 0.2


def push():
    t = grid(5.0)
    t_on, t_off = t[10000], t[15000]  # 1.0 s, 1.5 s, exactly on samples
    during = D * (1 - np.exp(-(t - t_on) / TAU1))
    e_off = D * (1 - math.exp(-(t_off - t_on) / TAU1))
    after = e_off * np.exp(-(t - t_off) / TAU2)
    e = np.where(t < t_on, 0.0, np.where(t <= t_off, during, after))
    return t, e, t_on, t_off, e_off


def test_push_recovery():
    t, e, t_on, t_off, e_off = push()
    b = 0.01
    assert m.peak_deviation(t, e, t_on) == pytest.approx(e_off, rel=1e-12)
    assert m.peak_deviation(t, -e, t_on, t_off) == pytest.approx(e_off, rel=1e-12)
    exact = TAU2 * math.log(e_off / b)
    r = m.recovery_time(t, e, t_off, b)
    assert -1e-12 <= r - exact <= DT + 1e-12
    assert m.recovery_time(t, e, t_off, b, timeout=3.0) == pytest.approx(r)
    assert math.isnan(m.recovery_time(t, e, t_off, b, timeout=0.3))
    assert m.recovered(t, e, t_off, b, timeout=3.0) is True
    assert m.recovered(t, e, t_off, b, timeout=0.3) is False

    t_end = t[-1]
    iae_exact = (D * ((t_off - t_on) - TAU1 * (1 - math.exp(-(t_off - t_on) / TAU1)))
                 + e_off * TAU2 * (1 - math.exp(-(t_end - t_off) / TAU2)))
    assert m.disturbance_iae(t, e, t_on, t_end) == pytest.approx(iae_exact, rel=1e-6)
    assert m.disturbance_iae(t, -e, 0.0, t_end) == pytest.approx(iae_exact, rel=1e-6)


def test_push_recovery_2d():
    t, e, t_on, t_off, e_off = push()
    E = np.column_stack([e, -2 * e, 0.5 * e])
    b = 0.01
    np.testing.assert_allclose(m.peak_deviation(t, E, t_on), [e_off, 2 * e_off, 0.5 * e_off])
    r = m.recovery_time(t, E, t_off, b)
    assert r.shape == (3,)
    exact = TAU2 * np.log(np.array([1.0, 2.0, 0.5]) * e_off / b)
    assert np.all(r - exact >= -1e-12) and np.all(r - exact <= DT + 1e-12)
    assert m.recovery_time_all(t, E, t_off, b) == pytest.approx(r[1])
    # per-joint timeout verdicts: joint 1 needs ~0.6 s
    rec = m.recovered(t, E, t_off, b, timeout=0.55)
    assert rec.dtype == bool and rec.tolist() == [True, False, True]
    assert m.recovered(t, E, t_off, b, timeout=0.55, all_joints=True) is False
    # per-joint band
    rb = m.recovery_time(t, E, t_off, [b, 2 * b, b])
    assert rb[1] == pytest.approx(r[0], abs=DT)


def test_disturbance_iae_interpolated_endpoints():
    t = grid(1.0, dt=1e-3)
    e = np.ones((t.size, 2)) * [1.0, -3.0]
    np.testing.assert_allclose(m.disturbance_iae(t, e, 0.12345, 0.6789),
                               [0.55545, 3 * 0.55545], rtol=1e-12)
    # linear ramp: exact for the piecewise-linear interpolant
    assert m.disturbance_iae(t, t, 0.2005, 0.7003) == pytest.approx(
        (0.7003**2 - 0.2005**2) / 2, rel=1e-12)
    # window clipped to the data
    assert m.disturbance_iae(t, np.ones_like(t), -1.0, 5.0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="t_end"):
        m.disturbance_iae(t, t, 0.5, 0.4)


def test_saturation_ratio_clipped_sine():
    t = np.arange(10000) * DT  # one period, endpoint excluded
    a, lim = 2.0, 1.5
    tau = np.clip(a * np.sin(2 * np.pi * t), -lim, lim)
    exact = 1 - 2 / math.pi * math.asin(lim / a)
    assert m.saturation_ratio(tau, lim) == pytest.approx(exact, abs=1e-3)
    r = m.saturation_ratio(np.column_stack([tau, tau]), [lim, 3.0])
    assert r.shape == (2,) and r[0] == pytest.approx(exact, abs=1e-3) and r[1] == 0.0
    # tolerance
    assert m.saturation_ratio([1.0 - 1e-12, 0.0], 1.0) == 0.5
    assert m.saturation_ratio([1.0 - 1e-12, 0.0], 1.0, tol=0.0) == 0.0
    with pytest.raises(ValueError, match="tau_max"):
        m.saturation_ratio(np.zeros((5, 3)), [1.0, 2.0])


# ---------------------------------------------------------------------------
# Energy
# ---------------------------------------------------------------------------


def test_energy_and_work():
    t = grid(2.0)
    w = 2 * np.pi * 3.0
    a, b = 4.0, 0.5
    tau = a * np.sin(w * t)
    qd = b * np.cos(w * t)
    assert m.effort_energy(t, tau) == pytest.approx(a**2 / 2 * 2.0, rel=1e-7)
    assert m.mechanical_work(t, tau, qd) == pytest.approx(a * b * 2.0 / math.pi, rel=1e-6)
    # constant torque against constant velocity (negative power counts as well)
    assert m.mechanical_work(t, np.full_like(t, 2.0), np.full_like(t, -0.25)) == \
        pytest.approx(0.5 * 2.0)
    W = m.mechanical_work(t, np.column_stack([tau, 2 * tau]), np.column_stack([qd, qd]))
    np.testing.assert_allclose(W, [a * b * 2 / math.pi, 2 * a * b * 2 / math.pi], rtol=1e-6)
    with pytest.raises(ValueError, match="qd"):
        m.mechanical_work(t, np.column_stack([tau, tau]), qd)


# ---------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------


def test_period_jitter_and_latency():
    n = 1001
    tw = np.arange(n) * 1e-3
    tw[500] += 2e-4  # one late tick: periods 1.2 ms then 0.8 ms
    pj = m.period_jitter(tw)
    assert pj["period_median_s"] == pytest.approx(1e-3)
    assert pj["period_mean_s"] == pytest.approx(1e-3)
    assert pj["period_max_abs_dev_s"] == pytest.approx(2e-4)
    assert pj["period_std_s"] == pytest.approx(2e-4 * math.sqrt(2 / (n - 1)), rel=1e-6)
    ls = m.latency_stats(np.arange(1, 101, dtype=float))
    assert ls == pytest.approx({"mean": 50.5, "p50": 50.5, "p99": 99.01, "max": 100.0})
    with pytest.raises(ValueError):
        m.period_jitter([1.0])
    with pytest.raises(ValueError):
        m.latency_stats([])


# ---------------------------------------------------------------------------
# Shapes, validation, parameters, speed
# ---------------------------------------------------------------------------

T_SHAPE = np.arange(3001) / FS


def _sig(j):
    k = np.arange(1, j + 1)
    return np.exp(-T_SHAPE[:, None] * k) * np.cos(2 * np.pi * 3 * k * T_SHAPE[:, None])


CASES = {
    "iae": lambda t, x: m.iae(t, x),
    "ise": lambda t, x: m.ise(t, x),
    "itae": lambda t, x: m.itae(t, x),
    "rmse": lambda t, x: m.rmse(x),
    "sse": lambda t, x: m.steady_state_error(t, x, 0.5),
    "rise": lambda t, x: m.rise_time(t, 1 - x, 0.0, 1.0),
    "settle": lambda t, x: m.settling_time(t, 1 - x, 1.0, 0.02),
    "settle_rel": lambda t, x: m.settling_time_relative(t, 1 - x, 0.0, 1.0),
    "overshoot": lambda t, x: m.overshoot_percent(1 - x, 0.0, 1.0),
    "reach": lambda t, x: m.time_to_reach(t, x, 0.02),
    "tv": lambda t, x: m.total_variation_rate(t, x),
    "rms_rate": lambda t, x: m.rms_rate(t, x),
    "hf": lambda t, x: m.high_frequency_ratio(t, x),
    "dom": lambda t, x: m.dominant_frequency(t, x),
    "peak": lambda t, x: m.peak_deviation(t, x, 0.5),
    "recovery": lambda t, x: m.recovery_time(t, x, 0.5, 0.02),
    "dist_iae": lambda t, x: m.disturbance_iae(t, x, 0.5, 2.0),
    "sat": lambda t, x: m.saturation_ratio(x, 0.5),
    "energy": lambda t, x: m.effort_energy(t, x),
    "work": lambda t, x: m.mechanical_work(t, x, x),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_2d_shape_matches_columns(name):
    fn = CASES[name]
    X = _sig(3)
    out = fn(T_SHAPE, X)
    assert isinstance(out, np.ndarray) and out.shape == (3,)
    for j in range(3):
        col = fn(T_SHAPE, X[:, j])
        assert isinstance(col, float)
        np.testing.assert_allclose(out[j], col, rtol=1e-12, equal_nan=True)


def test_validation_errors():
    t = np.arange(10) * 0.1
    e = np.ones(10)
    with pytest.raises(ValueError, match="9 samples but t has 10"):
        m.iae(t, e[:-1])
    with pytest.raises(ValueError, match=r"\(N,\) or \(N, J\)"):
        m.ise(t, np.ones((10, 2, 2)))
    with pytest.raises(ValueError, match="empty"):
        m.iae([], [])
    with pytest.raises(ValueError, match="empty"):
        m.rmse([])
    with pytest.raises(ValueError, match="strictly increasing"):
        m.iae(t[::-1], e)
    with pytest.raises(ValueError, match="1-D"):
        m.iae(np.ones((10, 1)), e)
    with pytest.raises(ValueError, match="band"):
        m.settling_time(t, e, 1.0, -0.1)
    with pytest.raises(ValueError, match="band"):
        m.recovery_time(t, np.ones((10, 3)), 0.2, [0.1, 0.1])
    with pytest.raises(ValueError, match="y_final"):
        m.settling_time(t, np.ones((10, 3)), [1.0, 2.0], 0.1)
    with pytest.raises(ValueError, match="window"):
        m.steady_state_error(t, e, -1.0)
    with pytest.raises(ValueError, match="low < high"):
        m.rise_time(t, e, 0.0, 1.0, 0.9, 0.1)


def test_metric_parameters():
    p = m.MetricParameters()
    d = p.as_dict()
    assert d == {
        "abs_band_rad": 0.01, "rel_band": 0.02, "ee_band_m": 0.001,
        "steady_window_s": 0.5, "hf_cutoff_hz": 10.0, "highpass_order": 4, "welch_nperseg": 1024,
        "recovery_band_rad": 0.01, "recovery_timeout_s": 3.0, "saturation_tol": 1e-9, "startup_s": 0.5,
        "transient_s": 0.5,
    }
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.rel_band = 0.05


# ---------------------------------------------------------------------------
# Metrics that measure the controller (issue 11)
# ---------------------------------------------------------------------------


def test_time_to_reach_measured_from_the_reference_arrival():
    # A quintic move ends at T_END; the error then decays as A exp(-(t - T_END)/TAU): the lag behind the
    # reference is TAU ln(A / band), whatever the move time before it.
    t_end, a, tau, band = 2.0, 0.2, 0.15, 0.01
    t = grid(5.0, dt=1e-3)
    e = np.where(t < t_end, a, a * np.exp(-(t - t_end) / tau))
    lag = m.time_to_reach_all(t, e[:, None], band, t_end)
    assert lag == pytest.approx(tau * math.log(a / band), abs=1e-3)
    assert m.time_to_reach_all(t, e[:, None], band, 0.0) == pytest.approx(t_end + lag, abs=1e-3)
    # within the band before the reference arrives: no lag (0), not a negative time
    assert m.time_to_reach_all(t, np.full((t.size, 1), 0.001), band, t_end) == 0.0


def test_highpass_jitter_ignores_the_slow_torque_of_the_motion():
    t = grid(4.0, dt=1e-3)
    slow = 30.0 * np.sin(2 * np.pi * 0.25 * t) + 10.0  # gravity and inertia along the motion
    chatter = 0.5 * np.sin(2 * np.pi * 80.0 * t)
    tau = np.column_stack([slow, slow + chatter])
    rms = m.highpass_rms(t, tau, 10.0)
    assert rms[0] == pytest.approx(0.0, abs=1e-3)              # the motion alone: no jitter
    assert rms[1] == pytest.approx(0.5 / math.sqrt(2), rel=0.01)  # A/sqrt(2) of the chatter
    tv = m.highpass_tv_rate(t, tau, 10.0)
    assert tv[1] == pytest.approx(4 * 0.5 * 80.0, rel=0.02)     # four amplitudes per period
    assert tv[0] < 0.01 * tv[1]
    # the plain total variation grows with the motion: 4 * 30 * 0.25 = 30 N·m/s of pure motion
    assert m.total_variation_rate(t, slow) == pytest.approx(30.0, rel=0.01)
    assert math.isnan(m.highpass_rms(t[:10], tau[:10, 0], 10.0))  # too short for the filter
    with pytest.raises(ValueError, match="cutoff_hz"):
        m.highpass(t, tau, 0.0)


def test_energy_above_gravity():
    t = grid(2.0, dt=1e-3)
    g = 20.0 * np.cos(t)[:, None] * np.ones((1, 2))
    tau = g + np.array([0.0, 3.0])
    np.testing.assert_allclose(m.effort_energy_about(t, tau, g), [0.0, 9.0 * 2.0], atol=1e-9)
    with pytest.raises(ValueError, match="tau_ref"):
        m.effort_energy_about(t, tau, g[:, :1])


def test_recovery_of_a_fraction_of_the_peak():
    # Deviation rises linearly during the push [1, 1.1], then decays as P exp(-(t - 1.1)/T): 50 % is
    # recovered after T ln 2, 90 % after T ln 10, wherever a fixed band would sit.
    t = grid(4.0, dt=1e-3)
    p, T, t_on, t_off = 0.05, 0.2, 1.0, 1.1
    d = np.where(t < t_on, 0.0, np.where(t < t_off, p * (t - t_on) / (t_off - t_on),
                                         p * np.exp(-(t - t_off) / T)))
    dev = np.column_stack([d, -0.5 * d])  # the all-joints deviation is the largest |d_j|
    assert m.peak_recovery_time(t, dev, t_on, t_off, 4.0, 0.5) == pytest.approx(T * math.log(2), abs=2e-3)
    assert m.peak_recovery_time(t, dev, t_on, t_off, 4.0, 0.9) == pytest.approx(T * math.log(10), abs=2e-3)
    # scale-free: ten times the push, the same times
    assert m.peak_recovery_time(t, 10 * dev, t_on, t_off, 4.0, 0.9) == pytest.approx(T * math.log(10), abs=2e-3)
    assert math.isnan(m.peak_recovery_time(t, dev, t_on, t_off, 1.3, 0.9))  # window ends first
    assert math.isnan(m.peak_recovery_time(t, 0 * dev, t_on, t_off, 4.0, 0.5))  # no deviation, no peak
    with pytest.raises(ValueError, match="fraction"):
        m.peak_recovery_time(t, dev, t_on, t_off, 4.0, 1.0)
    # peak deviation and deviation IAE of the same push: P, and P (t_off - t_on)/2 + P T (1 - e^-(2.9/T))
    assert m.peak_deviation(t, dev, t_on, 4.0)[0] == pytest.approx(p, rel=1e-3)
    iae = p * (t_off - t_on) / 2 + p * T * (1 - math.exp(-(4.0 - t_off) / T))
    assert m.disturbance_iae(t, dev, t_on, 4.0)[0] == pytest.approx(iae, rel=1e-3)
