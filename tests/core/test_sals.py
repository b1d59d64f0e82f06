"""Sliding average least squares, paper eqs. (6)-(10): what SALS claims and keeps."""

from __future__ import annotations

import math
import re
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import sals
from common.sals import (
    PAPER_TERMS,
    RawWindow,
    SlidingLeastSquares,
    paper_row,
    paper_rows,
    plausibility,
)

EPS = np.finfo(float).eps
THETA_TRUE = np.array([0.4, 5.0, 500.0])  # m_e [kg], b_e [N s/m], k_e [N/m]


def realistic(n: int, seed: int = 0, dt_s: float = 1e-3, theta=THETA_TRUE, noise_N: float = 0.05):
    """Contact motion at 1 kHz: a three-tone excitation, x ~ 0.01 m, xd ~ 0.05 m/s,
    xdd ~ 1 m/s^2, derivative-filter noise on the regressors, 0.05 N force noise.
    Returns rows (n, 3) = (xdd, xd, x) and f (n,)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt_s
    x = np.zeros(n)
    xd = np.zeros(n)
    xdd = np.zeros(n)
    for amp_m, w in ((0.008, 3.0), (0.004, 12.0), (0.001, 30.0)):
        ph = rng.uniform(0.0, 2.0 * np.pi)
        x += amp_m * np.sin(w * t + ph)
        xd += amp_m * w * np.cos(w * t + ph)
        xdd -= amp_m * w * w * np.sin(w * t + ph)
    f = paper_rows(x, xd, xdd) @ np.asarray(theta) + rng.normal(0.0, noise_N, n)
    rows = paper_rows(x + rng.normal(0, 1e-6, n), xd + rng.normal(0, 1e-4, n), xdd + rng.normal(0, 1e-2, n))
    return rows, f


def feed(est: SlidingLeastSquares, rows, f) -> None:
    update = est.update
    for r, y in zip(np.asarray(rows).tolist(), np.asarray(f).tolist()):
        update(r, y)


def exact_sums(rows, f):
    """Correctly rounded window sums of the rounded products, as eqs. (7) define them."""
    z = np.column_stack((np.asarray(rows, float), np.asarray(f, float)))
    q = z.shape[1]
    g = np.array([[math.fsum((z[:, i] * z[:, j]).tolist()) for j in range(q)] for i in range(q)])
    p = q - 1
    return g[:p, :p], g[:p, p], g[p, p]


def lstsq(rows, f):
    return np.linalg.lstsq(np.asarray(rows, float), np.asarray(f, float), rcond=None)[0]


@contextmanager
def numpy_path():
    """Force the numpy update path for any n_terms."""
    saved = sals.PYTHON_PATH_MAX_TERMS
    sals.PYTHON_PATH_MAX_TERMS = 0
    try:
        yield
    finally:
        sals.PYTHON_PATH_MAX_TERMS = saved


# --------------------------------------------------------------------------- accuracy


@pytest.mark.slow
def test_running_sums_stay_equal_to_batch_lstsq_after_a_million_updates():
    n, window = 1_000_000, 1500
    rows, f = realistic(n, seed=1)
    est = SlidingLeastSquares(3, window)
    rows_l, f_l = rows.tolist(), f.tolist()
    update = est.update
    checkpoints = [window, 250_000, 500_000, 750_000, n]
    done = 0
    for stop in checkpoints:
        for i in range(done, stop):
            update(rows_l[i], f_l[i])
        done = stop
        lo = stop - window
        theta = est.estimate()
        assert theta is not None, est.reason
        np.testing.assert_allclose(theta, lstsq(rows[lo:stop], f[lo:stop]), rtol=1e-9, atol=0)
        a, c, ff = est.normal_equations()
        a_x, c_x, ff_x = exact_sums(rows[lo:stop], f[lo:stop])
        np.testing.assert_allclose(a, a_x, rtol=4 * EPS, atol=0)
        np.testing.assert_allclose(c, c_x, rtol=1e-14, atol=1e-14 * np.abs(c_x).max())
        assert abs(ff - ff_x) <= 4 * EPS * ff_x
    assert est.n_updates == n and est.n_samples == window
    # the fit is also physically right (m_e, b_e, k_e within a few percent)
    np.testing.assert_allclose(est.estimate(), THETA_TRUE, rtol=0.05)


def test_a_large_transient_leaving_the_window_leaves_no_residue_even_without_resummation():
    """Compensated summation alone: a 1e4-scale burst (impact) followed by
    1e-3-scale samples; once the burst has left, the sums are those of the
    small samples to ~1 ulp, where plain running sums are off by percents."""
    rng = np.random.default_rng(7)
    window = 100
    big = rng.normal(0.0, 1e4, (1000, 3))
    small = rng.normal(0.0, 1e-3, (1000, 3))
    rows = np.vstack((big, small))
    f = rows @ np.array([1.0, -2.0, 3.0]) + rng.normal(0.0, 1e-3, 2000)
    est = SlidingLeastSquares(3, window, resum_every=0)
    feed(est, rows, f)
    a, c, ff = est.normal_equations()
    a_x, c_x, ff_x = exact_sums(rows[-window:], f[-window:])
    np.testing.assert_allclose(a, a_x, rtol=0, atol=2 * EPS * np.abs(a_x).max())
    np.testing.assert_allclose(c, c_x, rtol=0, atol=2 * EPS * np.abs(c_x).max())
    # the test is hostile: plain (uncompensated) running sums fail it badly
    plain = np.zeros((3, 3))
    for i, r in enumerate(rows):
        plain += np.outer(r, r)
        if i >= window:
            plain -= np.outer(rows[i - window], rows[i - window])
    assert np.abs(plain - a_x).max() > 1e-2 * np.abs(a_x).max()
    np.testing.assert_allclose(est.estimate(), lstsq(rows[-window:], f[-window:]), rtol=1e-9)


finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)


@st.composite
def sample_streams(draw, max_terms=4):
    p = draw(st.integers(1, max_terms))
    window = draw(st.integers(1, 40))
    n = draw(st.integers(0, 3 * window + 5))
    rows = draw(st.lists(st.lists(finite, min_size=p, max_size=p), min_size=n, max_size=n))
    f = draw(st.lists(finite, min_size=n, max_size=n))
    return p, window, np.array(rows, dtype=float).reshape(n, p), np.array(f, dtype=float)


@settings(max_examples=150, deadline=None)
@given(sample_streams(), st.booleans())
def test_running_sums_equal_the_exact_window_sums_for_any_bounded_data(stream, use_numpy):
    p, window, rows, f = stream
    if use_numpy:
        with numpy_path():
            est = SlidingLeastSquares(p, window, resum_every=0)
    else:
        est = SlidingLeastSquares(p, window, resum_every=0)
    feed(est, rows, f)
    lo = max(0, len(f) - window)
    a, c, ff = est.normal_equations()
    a_x, c_x, ff_x = exact_sums(rows[lo:], f[lo:])
    # compensated sums: ~1 ulp of the result plus a second-order eps^2 term
    z = np.column_stack((rows, f))
    history = np.abs(z).max(initial=0.0) ** 2 * max(len(f), 1)
    slack = 1e-28 * history * max(len(f), 1)
    assert np.all(np.abs(a - a_x) <= 2 * EPS * np.abs(a_x) + slack)
    assert np.all(np.abs(c - c_x) <= 2 * EPS * np.abs(c_x) + slack)
    assert abs(ff - ff_x) <= 2 * EPS * ff_x + slack
    assert est.n_samples == len(f) - lo


@settings(max_examples=100, deadline=None)
@given(sample_streams(max_terms=5))
def test_python_and_numpy_update_paths_give_bit_identical_sums(stream):
    p, window, rows, f = stream
    fast = SlidingLeastSquares(p, window, resum_every=7)
    with numpy_path():
        vec = SlidingLeastSquares(p, window, resum_every=7)
    feed(fast, rows, f)
    feed(vec, rows, f)
    for u, v in zip(fast.normal_equations(), vec.normal_equations()):
        assert np.array_equal(u, v)


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    p=st.integers(1, 4),
    extra=st.integers(2, 60),
    laps=st.floats(1.0, 3.0),
    log_scales=st.lists(st.floats(-3.0, 1.0), min_size=4, max_size=4),
    log_noise=st.floats(-6.0, 0.0),
)
def test_estimate_equals_lstsq_on_the_window_for_short_runs(seed, p, extra, laps, log_scales, log_noise):
    rng = np.random.default_rng(seed)
    window = 2 * p + extra
    n = int(window * laps)
    scales = 10.0 ** np.array(log_scales[:p])
    rows = rng.normal(size=(n, p)) * scales
    theta_true = rng.uniform(-10.0, 10.0, p) / scales
    f = rows @ theta_true + rng.normal(0.0, 10.0**log_noise, n)
    est = SlidingLeastSquares(p, window, cond_limit=1e8, resum_every=max(1, window // 3))
    feed(est, rows, f)
    theta = est.estimate()
    assert theta is not None, est.reason
    w_rows, w_f = rows[-window:], f[-window:]
    ref = lstsq(w_rows, w_f)
    d = np.linalg.norm(w_rows, axis=0)  # compare in equilibrated coordinates
    assert np.linalg.norm(d * (theta - ref)) <= 1e-9 * (np.linalg.norm(d * ref) + np.linalg.norm(w_f))


@pytest.mark.parametrize("window", [1, 2, 3, 4, 5, 8, 13, 64])
@pytest.mark.parametrize("p", [1, 2, 3])
def test_every_window_size_tracks_the_batch_solution_sample_by_sample(window, p):
    rng = np.random.default_rng(window * 10 + p)
    n = 3 * window + 4
    rows = rng.normal(size=(n, p)) * np.array([1.0, 0.05, 0.01])[:p]
    f = rows @ THETA_TRUE[:p] + rng.normal(0.0, 0.05, n)
    est = SlidingLeastSquares(p, window)
    for i, (r, y) in enumerate(zip(rows.tolist(), f.tolist())):
        est.update(r, y)
        theta = est.estimate()
        lo = max(0, i + 1 - window)
        if i + 1 < window:
            assert theta is None and est.reason == f"too few samples ({i + 1} < {window})"
        elif window < p:
            assert theta is None and est.reason.startswith(("singular", "ill-conditioned")), est.reason
        else:
            assert theta is not None, est.reason
            np.testing.assert_allclose(theta, lstsq(rows[lo : i + 1], f[lo : i + 1]), rtol=1e-9)


def test_a_window_of_one_sample_gives_f_over_x_for_a_single_term_and_refuses_more_terms():
    est = SlidingLeastSquares(1, 1)
    for x, f in [(0.01, 5.0), (-0.02, 3.0), (1e-5, 1e-3), (7.0, -2.0)]:
        est.update([x], f)
        assert est.n_samples == 1
        theta = est.estimate()
        assert theta is not None
        assert theta[0] == pytest.approx(f / x, rel=4 * EPS)
    three = SlidingLeastSquares(3, 1)
    three.update(paper_row(0.01, 0.05, 1.0), 5.0)
    assert three.estimate() is None
    assert three.reason.startswith(("singular", "ill-conditioned"))


# --------------------------------------------------------------------------- refusals


def test_too_few_samples_are_refused_with_the_count_in_the_reason():
    rows, f = realistic(1500)
    est = SlidingLeastSquares(3, 1500)
    assert est.estimate() is None and est.last_valid is None
    feed(est, rows[:12], f[:12])
    assert est.estimate() is None
    assert est.reason == "too few samples (12 < 1500)"
    assert est.standard_errors() is None
    feed(est, rows[12:], f[12:])
    assert est.estimate() is not None and est.reason == "ok"


def test_min_samples_allows_an_estimate_before_the_window_is_full():
    rows, f = realistic(300)
    est = SlidingLeastSquares(3, 1000, min_samples=200)
    feed(est, rows[:199], f[:199])
    assert est.estimate() is None and est.reason == "too few samples (199 < 200)"
    feed(est, rows[199:], f[199:])
    np.testing.assert_allclose(est.estimate(), lstsq(rows, f), rtol=1e-9)


def test_holding_still_out_of_contact_is_refused_and_the_last_valid_estimate_is_kept():
    window = 500
    rows, f = realistic(window, seed=3)
    est = SlidingLeastSquares(3, window)
    feed(est, rows, f)
    good = est.estimate()
    assert good is not None
    for _ in range(window):  # holding still: xdd = xd = 0, x constant, no force
        est.update(paper_row(0.01, 0.0, 0.0), 0.0)
    assert est.estimate() is None
    assert est.reason == "singular (no excitation in column 0)"
    assert est.last_valid is good
    assert est.standard_errors() is None
    assert est.condition_number() == math.inf


def test_constant_input_is_refused_as_singular_or_ill_conditioned():
    est = SlidingLeastSquares(3, 200)
    for _ in range(200):
        est.update([1.0, 0.05, 0.01], 5.0)
    assert est.estimate() is None
    assert re.fullmatch(r"singular \(cond inf\)|ill-conditioned \(cond \S+ > 1e10\)", est.reason), est.reason


def test_zero_excitation_is_refused_naming_the_dead_column():
    est = SlidingLeastSquares(3, 50)
    rows, f = realistic(50)
    rows[:, 1] = 0.0  # velocity channel dead
    feed(est, rows, f)
    assert est.estimate() is None
    assert est.reason == "singular (no excitation in column 1)"


def test_a_single_sinusoid_cannot_separate_mass_from_stiffness():
    """x = X sin(wt) makes xdd = -w^2 x: the columns are collinear up to noise."""
    t = np.arange(2000) * 1e-3
    x = 0.01 * np.sin(10.0 * t)
    xdd = -100.0 * x + np.random.default_rng(0).normal(0.0, 1e-7, t.size)
    rows = paper_rows(x, 1.0 * 0.01 * 10.0 * np.cos(10.0 * t), xdd)
    est = SlidingLeastSquares(3, 2000)
    feed(est, rows, rows @ THETA_TRUE)
    assert est.estimate() is None
    m = re.fullmatch(r"ill-conditioned \(cond (\S+) > 1e10\)", est.reason)
    assert m, est.reason
    assert float(m.group(1)) == pytest.approx(est.condition_number(), rel=0.05)
    # a looser limit accepts the same window
    loose = SlidingLeastSquares(3, 2000, cond_limit=1e15)
    feed(loose, rows, rows @ THETA_TRUE)
    assert loose.estimate() is not None


def test_condition_number_is_blind_to_column_units_thanks_to_equilibration():
    rows, f = realistic(800, seed=4)
    a = SlidingLeastSquares(3, 800)
    b = SlidingLeastSquares(3, 800)
    feed(a, rows, f)
    feed(b, rows * np.array([1.0, 1e3, 1e6]), f)  # x in um, xd in mm/s
    assert b.condition_number() == pytest.approx(a.condition_number(), rel=1e-9)
    assert a.condition_number() < 100.0
    np.testing.assert_allclose(b.estimate() * np.array([1.0, 1e3, 1e6]), a.estimate(), rtol=1e-9)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "row, f",
    [
        ([math.nan, 0.05, 0.01], 5.0),
        ([1.0, math.inf, 0.01], 5.0),
        ([1.0, 0.05, -math.inf], 5.0),
        ([1.0, 0.05, 0.01], math.nan),
        ([1.0, 0.05, 0.01], -math.inf),
    ],
)
@pytest.mark.parametrize("use_numpy", [False, True])
def test_non_finite_input_is_rejected_with_a_one_line_message_and_the_sums_untouched(row, f, use_numpy):
    rows, ff = realistic(400, seed=5)
    if use_numpy:
        with numpy_path():
            est, twin = SlidingLeastSquares(3, 300), SlidingLeastSquares(3, 300)
    else:
        est, twin = SlidingLeastSquares(3, 300), SlidingLeastSquares(3, 300)
    feed(est, rows[:350], ff[:350])
    feed(twin, rows[:350], ff[:350])
    theta = est.estimate()
    before = est.normal_equations()
    with pytest.raises(ValueError, match=r"^non-finite sample rejected, sums unchanged: row=.*, f=") as err:
        est.update(row, f)
    assert "\n" not in str(err.value)
    for u, v in zip(est.normal_equations(), before):
        assert np.array_equal(u, v)
    assert est.n_samples == 300 and est.n_updates == 350
    assert est.estimate() is theta  # nothing changed, the cached estimate stands
    feed(est, rows[350:], ff[350:])
    feed(twin, rows[350:], ff[350:])
    for u, v in zip(est.normal_equations(), twin.normal_equations()):
        assert np.array_equal(u, v)


def test_overflowing_and_misshapen_rows_are_rejected():
    est = SlidingLeastSquares(3, 10)
    with pytest.raises(ValueError, match=r"^too large \(\|\(row, f\)\| > 3\.16e\+149, the sums would overflow\)"):
        est.update([1e200, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="sample 1 too large"):
        SlidingLeastSquares.from_samples([[1.0], [1e200]], [1.0, 1.0], 10)
    with pytest.raises(ValueError, match="row has 2 values, expected n_terms = 3"):
        est.update([1.0, 2.0], 1.0)
    assert est.n_updates == 0
    with pytest.raises(ValueError, match="non-finite sample 1 rejected"):
        SlidingLeastSquares.from_samples([[1.0, 2.0], [math.nan, 1.0]], [1.0, 2.0], 5)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_terms=0, window=10),
        dict(n_terms=3, window=0),
        dict(n_terms=3, window=10, min_samples=11),
        dict(n_terms=3, window=10, min_samples=0),
        dict(n_terms=3, window=10, cond_limit=0.5),
        dict(n_terms=3, window=10, resum_every=-1),
    ],
)
def test_nonsense_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        SlidingLeastSquares(**kwargs)


# --------------------------------------------------------------------------- plausibility


def test_plausibility_flags_negative_mass_damping_and_stiffness_only():
    assert plausibility(PAPER_TERMS, [0.4, 5.0, 500.0]) == []
    assert plausibility(PAPER_TERMS, [0.4, -5.0, 500.0]) == ["b_e = -5 is negative (must be >= 0)"]
    flags = plausibility(PAPER_TERMS, [-0.1, 5.0, -2.0])
    assert len(flags) == 2 and flags[0].startswith("m_e") and flags[1].startswith("k_e")
    # a free term may be negative; a NaN is never plausible
    assert plausibility(("k_e", "offset_N"), [500.0, -3.0]) == []
    assert plausibility(("k_e", "offset_N"), [math.nan, 1.0]) == ["k_e = nan is not finite"]
    assert plausibility(("k", "b"), [-1.0, 1.0], nonneg_names={"k"}) == ["k = -1 is negative (must be >= 0)"]
    with pytest.raises(ValueError):
        plausibility(PAPER_TERMS, [1.0, 2.0])


def test_an_environment_fitted_with_negative_stiffness_is_flagged_implausible():
    rows, f = realistic(1000, seed=6, theta=[0.4, 5.0, -500.0])
    est = SlidingLeastSquares(3, 1000)
    assert est.implausible(PAPER_TERMS) == []  # nothing to judge yet
    feed(est, rows, f)
    assert est.estimate() is not None  # estimate() itself does not judge physics
    flags = est.implausible(PAPER_TERMS)
    assert len(flags) == 1 and flags[0].startswith("k_e = -")


# --------------------------------------------------------------------------- statistics


def test_standard_errors_equal_the_textbook_covariance_of_the_window_fit():
    window = 1000
    rows, f = realistic(1700, seed=8)
    est = SlidingLeastSquares(3, window)
    feed(est, rows, f)
    se = est.standard_errors()
    w_rows, w_f = rows[-window:], f[-window:]
    theta = lstsq(w_rows, w_f)
    r = w_f - w_rows @ theta
    cov = (r @ r) / (window - 3) * np.linalg.inv(w_rows.T @ w_rows)
    np.testing.assert_allclose(se, np.sqrt(np.diag(cov)), rtol=1e-6)


def test_true_parameters_lie_within_a_few_standard_errors():
    rows, f = realistic(3000, seed=9, noise_N=0.5)
    est = SlidingLeastSquares(3, 3000)
    feed(est, rows, f)
    z = (est.estimate() - THETA_TRUE) / est.standard_errors()
    assert np.all(np.abs(z) < 5.0), z


# --------------------------------------------------------------------------- construction


@pytest.mark.parametrize("n", [0, 5, 64, 64 * 3 + 7])
def test_from_samples_equals_incremental_updates_and_keeps_sliding_correctly(n):
    window = 64
    rows, f = realistic(n + 100, seed=10)
    inc = SlidingLeastSquares(3, window)
    feed(inc, rows[:n], f[:n])
    bulk = SlidingLeastSquares.from_samples(rows[:n].reshape(n, 3), f[:n], window)
    assert (bulk.n_samples, bulk.n_updates, bulk.window) == (inc.n_samples, inc.n_updates, window)
    for u, v in zip(bulk.normal_equations(), inc.normal_equations()):
        np.testing.assert_allclose(u, v, rtol=4 * EPS, atol=1e-300)
    # continuing both with the same samples: the oldest sample leaves first in both
    feed(inc, rows[n:], f[n:])
    feed(bulk, rows[n:], f[n:])
    a_x, c_x, _ = exact_sums(rows[n + 100 - window : n + 100], f[n + 100 - window : n + 100])
    for est in (inc, bulk):
        a, c, _ = est.normal_equations()
        np.testing.assert_allclose(a, a_x, rtol=4 * EPS)
        np.testing.assert_allclose(est.estimate(), lstsq(rows[-window:], f[-window:]), rtol=1e-9)


def test_sums_formed_a_few_at_a_time_equal_those_formed_at_once_and_are_installed_together():
    window = 64
    rows, f = realistic(200, seed=11)
    at_once = SlidingLeastSquares.from_samples(rows, f, window)
    build = SlidingLeastSquares.build_from_samples(rows, f, window)
    with pytest.raises(RuntimeError, match="not formed yet"):
        build.result
    steps = 1
    while not build.step(2):  # 10 sums for 3 terms: 2, 2, 2, 2, then the last 2
        steps += 1
        assert build._obj.normal_equations()[0].sum() == 0.0  # nothing installed before the last sum
    assert steps == 5 and build.done and build.step(2)
    for u, v in zip(build.result.normal_equations(), at_once.normal_equations()):
        assert np.array_equal(u, v)
    np.testing.assert_array_equal(build.result.estimate(), at_once.estimate())


def test_raw_window_keeps_the_last_samples_oldest_first_and_rejects_nan():
    raw = RawWindow(3)
    for i in range(5):
        raw.append(float(i), 10.0 + i, 20.0 + i, 30.0 + i)
    x, xd, xdd, f = raw.samples()
    assert len(raw) == 3 and raw.window == 3
    assert x.tolist() == [2.0, 3.0, 4.0] and f.tolist() == [32.0, 33.0, 34.0]
    with pytest.raises(ValueError, match="non-finite raw sample"):
        raw.append(0.0, math.nan, 0.0, 0.0)
    assert raw.samples()[0].tolist() == [2.0, 3.0, 4.0]


def test_rebuild_forms_the_sums_for_new_regressor_columns_at_once():
    window = 600
    n = 900
    rng = np.random.default_rng(11)
    rows, _ = realistic(n, seed=11)
    xdd, xd, x = rows.T
    f = rows @ THETA_TRUE + 2.0 + rng.normal(0.0, 0.05, n)  # a 2 N preload the paper model lacks
    raw = RawWindow(window)
    est = SlidingLeastSquares(3, window, cond_limit=1e9)
    for i in range(n):
        raw.append(x[i], xd[i], xdd[i], f[i])
        est.update(paper_row(x[i], xd[i], xdd[i]), f[i])

    def with_offset(x, xd, xdd):
        return np.column_stack((xdd, xd, x, np.ones_like(x)))

    wider = est.rebuild(raw, with_offset)
    assert (wider.n_terms, wider.window, wider.cond_limit, wider.n_samples) == (4, window, 1e9, window)
    np.testing.assert_allclose(wider.estimate(), lstsq(with_offset(x, xd, xdd)[-window:], f[-window:]), rtol=1e-9)
    assert wider.estimate()[3] == pytest.approx(2.0, abs=0.05)
    same = SlidingLeastSquares.from_raw(raw, paper_rows)
    np.testing.assert_allclose(same.estimate(), est.estimate(), rtol=1e-12)
    # the rebuilt estimator keeps sliding on new samples
    wider.update([1.0, 0.05, 0.01, 1.0], 5.0)
    assert wider.n_samples == window


# --------------------------------------------------------------------------- housekeeping


def test_estimates_are_read_only_cached_and_reset_forgets_everything():
    rows, f = realistic(200, seed=12)
    est = SlidingLeastSquares(3, 200)
    feed(est, rows, f)
    theta = est.estimate()
    assert est.estimate() is theta
    with pytest.raises(ValueError):
        theta[0] = 1.0
    est.reset()
    assert (est.n_samples, est.n_updates, est.last_valid) == (0, 0, None)
    assert est.estimate() is None and est.reason == "too few samples (0 < 200)"
    a, c, ff = est.normal_equations()
    assert not a.any() and not c.any() and ff == 0.0
    feed(est, rows, f)
    np.testing.assert_allclose(est.estimate(), theta, rtol=1e-12)
