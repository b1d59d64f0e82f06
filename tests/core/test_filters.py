"""The derivative filter for SALS: lag, noise gain, and what it does to the estimates."""
import math

import numpy as np
import pytest

from common.filters import MatchedDerivativeFilter, StateVariableFilter, VelocityFilter, filter_series, noise_gain

DT = 1e-3
TRUE = np.array([0.4, 5.0, 500.0])


def _excitation(n=20000, quant=1e-6, noise=0.0, seed=0):
    t = np.arange(n) * DT
    w1, w2 = 2 * np.pi * 1.0, 2 * np.pi * 3.1
    x = 0.01 * (1 + np.sin(w1 * t)) + 0.003 * np.sin(w2 * t)
    xd = 0.01 * w1 * np.cos(w1 * t) + 0.003 * w2 * np.cos(w2 * t)
    xdd = -0.01 * w1 ** 2 * np.sin(w1 * t) - 0.003 * w2 ** 2 * np.sin(w2 * t)
    f = TRUE @ np.vstack([xdd, xd, x])
    rng = np.random.default_rng(seed)
    xq = np.round(x / quant) * quant if quant else x
    return t, xq, f + noise * rng.standard_normal(n)


def _fit(xdd, xd, x, f, skip=2000):
    A = np.column_stack([xdd, xd, x])[skip:]
    return np.linalg.lstsq(A, f[skip:], rcond=None)[0]


@pytest.mark.parametrize("cutoff", [5.0, 20.0, 50.0])
def test_matched_filtering_recovers_the_parameters_whatever_the_corner(cutoff):
    _, x, f = _excitation(quant=0.0)
    xf, xd, xdd, ff = filter_series(x, f, DT, cutoff)
    np.testing.assert_allclose(_fit(xdd, xd, xf, ff), TRUE, rtol=1e-3)


def test_lagged_derivatives_with_an_unfiltered_force_bias_the_estimates():
    """What the filter's lag does when the force is *not* passed through the same filter."""
    _, x, f = _excitation(quant=1e-6, noise=0.05)
    xf, xd, xdd, ff = filter_series(x, f, DT, 20.0)
    matched = _fit(xdd, xd, xf, ff)
    naive = _fit(xdd, xd, xf, f)  # same derivatives, raw force
    assert abs(matched[2] / TRUE[2] - 1) < 0.01 and abs(matched[1] / TRUE[1] - 1) < 0.1
    # the 17 ms lag turns into a large damping error (stiffness force shows up as "velocity")
    assert abs(naive[1] / TRUE[1] - 1) > 0.5


def test_quantised_encoder_and_force_noise_leave_stiffness_within_one_percent():
    _, x, f = _excitation(quant=1e-6, noise=0.05)
    est = _fit(*reversed(filter_series(x, f, DT, 20.0)[:3]), filter_series(x, f, DT, 20.0)[3])
    assert abs(est[2] / TRUE[2] - 1) < 0.01


def test_lag_is_two_over_omega_plus_half_a_sample():
    flt = MatchedDerivativeFilter(20.0, DT)
    assert flt.lag_s == pytest.approx(2 / (2 * math.pi * 20) + DT / 2)
    # measured: a slow ramp comes out delayed by the lag
    n = 3000
    x = np.arange(n) * DT * 0.01  # 10 mm/s
    xf = filter_series(x, np.zeros(n), DT, 20.0)[0]
    delay = (x[-1] - xf[-1]) / 0.01
    assert delay == pytest.approx(flt.lag_s, rel=0.01)


def test_noise_gain_matches_a_monte_carlo_run():
    g = noise_gain(20.0, DT)
    rng = np.random.default_rng(1)
    noise = rng.standard_normal(200_000)
    xf, xd, xdd, _ = filter_series(noise, np.zeros_like(noise), DT, 20.0)
    measured = (np.std(xf[1000:]), np.std(xd[1000:]), np.std(xdd[1000:]))
    np.testing.assert_allclose(measured, g, rtol=0.03)


def test_servo_velocity_filter_is_exact_on_a_ramp_after_settling():
    flt = VelocityFilter(100.0, DT)
    v = None
    for i in range(500):
        v = flt.step(i * DT * 0.05)
    assert v == pytest.approx(0.05, rel=1e-6)


def test_filter_corner_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        StateVariableFilter(600.0, DT)
