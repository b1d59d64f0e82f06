"""The diagnosis's speed-ups compute the same numbers as the plain code they replace."""

from __future__ import annotations

import numpy as np
import pytest

from common import diagnosis as D
from common import terms as T
from common.diagnosis import engine as E
from common.diagnosis.effects import Shaped
from common.diagnosis.engine import BatchSSE, Engine, coarse_argmin, interp_many
from common.diagnosis.search import Search
from tests.helpers import csvgen


def test_interp_many_is_numpys_interp_bit_for_bit():
    rng = np.random.default_rng(7)
    xp = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 5000))      # uneven steps, as a recording's clock
    fps = [rng.normal(size=len(xp)), np.cumsum(rng.normal(size=len(xp))), np.zeros(len(xp))]
    x = np.concatenate([[xp[0] - 1.0, xp[0], xp[-1], xp[-1] + 1.0], xp[::7], rng.uniform(xp[0] - 0.1, xp[-1] + 0.1,
                                                                                          3000)])
    for shift in (0.0, 0.0137, -0.02):
        got = interp_many(x - shift, xp, fps)
        for g, fp in zip(got, fps):
            assert np.array_equal(g, np.interp(x - shift, xp, fp))


def test_interp_many_from_a_guess_is_the_search():
    """A guessed index (the sample index shifted by the delay) gives the same bracket as the search, even where the
    guess is far off (a gap in the clock) or outside."""
    rng = np.random.default_rng(3)
    xp = np.cumsum(np.full(4000, 1e-3))
    xp[2000:] += 0.05                                         # a 50 ms gap: guesses past it are 50 samples off
    xp[100:110] += np.linspace(0, 2e-4, 10)                  # an uneven stretch
    fps = [rng.normal(size=len(xp))]
    idx = np.sort(rng.choice(len(xp), 1500, replace=False))
    for d in (0.0, 0.002, 0.0137, -0.02, 3.0, -3.0):
        x = xp[idx] - d
        want = np.interp(x, xp, fps[0])
        got = interp_many(x, xp, fps, guess=idx - int(round(d / 1e-3)))[0]
        assert np.array_equal(got, want)
        assert np.array_equal(interp_many(x, xp, fps, guess=np.zeros(len(x), dtype=np.int64))[0], want)


def test_interp_many_lets_numpy_handle_infinite_values():
    xp = np.array([0.0, 1.0, 2.0, 3.0])
    fp = np.array([1.0, np.inf, np.inf, 2.0])
    x = np.array([-1.0, 0.5, 1.0, 1.5, 2.5, 3.0, 4.0])
    assert np.array_equal(interp_many(x, xp, [fp])[0], np.interp(x, xp, fp))


def test_batched_grid_sse_is_the_per_point_sse():
    """BatchSSE (one product per fold for all grid points, one LAPACK call) against grams + train_sse per point."""
    rec = csvgen.generate(["hunt_crossley"], seed=2, duration_s=12.0)
    e = Engine(D.prepare(rec.t, rec.x, rec.f))
    xe, xd, xdd = e.state_arrays(D.ModelState(["mass"]), where=e.sub)
    y = e.y[e.sub]

    def columns_at(pt):
        return e.columns([T.parse_spec("mass"), T.parse_spec(f"hunt_crossley(n={pt[0]:g})")], xe, xd, xdd)

    pts = [(n,) for n in np.arange(1.0, 3.01, 0.25)]
    batch = BatchSSE(e, columns_at, y, e.sub_slices)
    batch.CHUNK_BYTES = 3 * columns_at(pts[0]).nbytes       # several chunks, the last one short
    got = batch.many(pts)
    for pt, row in zip(pts, got):
        A = columns_at(pt)
        want = e.train_sse(*e.grams(A, y, e.sub_slices), list(range(A.shape[1])))
        np.testing.assert_allclose(row, want, rtol=1e-9)
    assert got.shape == (len(pts), e.K + 1)
    mass = e.columns([T.parse_spec("mass")], xe, xd, xdd)        # the same columns, the fixed one given apart
    split = BatchSSE(e, lambda pt: columns_at(pt)[:, 1:], y, e.sub_slices, fixed=mass)
    split.CHUNK_BYTES = batch.CHUNK_BYTES
    # its Gram blocks summed apart (once for the fixed columns): the same sums in another order
    np.testing.assert_allclose(split.many(pts), got, rtol=1e-9)


def test_columns_at_depth_is_the_full_build():
    """The searches over contact points rebuild only the terms that depend on x_e: the same columns as a full build."""
    rec = csvgen.generate(["coulomb"], seed=2, duration_s=12.0)
    e = Engine(D.prepare(rec.t, rec.x, rec.f))
    xe, xd, xdd = e.state_arrays(D.ModelState(["mass"]), where=e.sub)
    terms = [T.parse_spec(s) for s in ("mass", "damping", "stiffness", "coulomb", "hunt_crossley(n=1.7)",
                                       "cubic_stiffness", "quadratic_damping", "preload")]
    A = e.columns(terms, xe, xd, xdd)
    for g in (-3e-4, 1e-3):
        assert np.array_equal(e.columns_at_depth(terms, A.copy(), xe + g, xd, xdd), e.columns(terms, xe + g, xd, xdd))


def test_a_shared_search_gives_each_step_the_fresh_answer():
    """follow_recommendations' steps share one Search (its fits and candidate sweeps kept): every step's diagnosis
    is the one a fresh search gives, to the last digit."""
    rec = csvgen.generate(["coulomb", "cubic_stiffness"], seed=3, duration_s=12.0)
    prep = D.prepare(rec.t, rec.x, rec.f)
    search = Search(prep, 5, None)
    add: list[str] = []
    for _step in range(3):
        shared = D.diagnose(prep, add=add, search=search)
        fresh = D.diagnose(prep, add=add)
        assert (shared.recommendation, shared.recommended_set) == (fresh.recommendation, fresh.recommended_set)
        assert [(c.effect, c.variant, c.rms_error_N, c.with_contact) for c in shared.candidates] == \
            [(c.effect, c.variant, c.rms_error_N, c.with_contact) for c in fresh.candidates]
        assert np.array_equal(shared.fit.theta, fresh.fit.theta) and shared.fit.state.specs == fresh.fit.state.specs
        if not shared.recommendation or shared.recommendation in add:
            break
        add.append(shared.recommendation)
    assert add, "the record's chain adds something (else the steps share nothing)"
    with pytest.raises(ValueError, match="another record"):
        D.diagnose(D.prepare(rec.t, rec.x, rec.f), search=search)


def _counted(values):
    calls = []

    def at(idx):
        idx = np.asarray(idx)
        calls.extend(idx.tolist())
        return values[idx]
    return at, calls


def test_coarse_argmin_is_the_full_argmin_with_fewer_points():
    """Every 3rd point, then the points next to the coarse minimum: the full grid's argmin for a curve with one
    minimum (inside, at either end, between two coarse points); the whole grid where the coarse curve has two."""
    g = np.linspace(-1.0, 1.0, 61)
    for c in (-0.63, -0.6, 0.017, 0.55, -1.3, 1.2, 1.0, -1.0):
        v = (g - c) ** 2 + 0.1 * np.abs(g - c)
        at, calls = _counted(v)
        assert coarse_argmin(at, len(g)) == int(np.argmin(v))
        assert len(calls) < 30 and len(set(calls)) == len(calls)
    v = 1.0 - np.exp(-((g - 0.6) / 0.5) ** 2)          # a wide valley, and a narrow deeper dip between coarse points
    v2 = v.copy()
    v2[10] = -1.0                                        # index 10 is not a coarse point (0, 3, 6, 9, 12, ...)
    v2[9] += 0.05                                        # and makes the coarse curve bend twice
    for w in (v, v2):
        at, calls = _counted(w)
        assert coarse_argmin(at, len(g)) == int(np.argmin(w))
    at, calls = _counted(np.ones(len(g)))                 # flat: the whole grid, the first point
    assert coarse_argmin(at, len(g)) == 0 and sorted(calls) == list(range(len(g)))


def test_episode_grid_is_the_full_grid_where_read():
    """Per-episode argmins (and their neighbours, for the parabola) as on the full grid; an episode whose coarse
    curve bends twice gets the whole grid, on its own samples."""
    rng = np.random.default_rng(5)
    n, n_ep = 25, 7
    full = np.stack([(np.arange(n) - c) ** 2 for c in rng.uniform(-3, 27, n_ep)], 1)   # minima inside, at ends
    full[:, 3] = np.cos(np.arange(n) * 0.9)              # several minima
    care = np.ones(n_ep, bool)
    care[5] = False
    ep = np.repeat(np.arange(n_ep), 4)
    passes = []

    def sse_at(j, rows=slice(None)):
        passes.append(len(ep[rows]))
        out = np.full(n_ep, np.nan)
        e = np.unique(ep[rows])
        out[e] = full[j[e], e]
        return out

    got = Search.episode_grid(sse_at, n, care, ep)
    jb = np.argmin(got, axis=0)
    for i in np.flatnonzero(care):
        j = int(np.argmin(full[:, i]))
        assert jb[i] == j
        for k in (j - 1, j, j + 1):
            if 0 <= k < n:
                assert got[k, i] == full[k, i]
    assert np.array_equal(got[:, 3], full[:, 3])
    assert passes.count(len(ep)) < 15 and passes.count(4) == n - 9   # episode 3's rest of the grid on its 4 samples


def test_grid_search_finds_the_full_grids_point():
    """The delay search (61 points) with the coarse look and evaluated once per point: the per-fold and all-data
    delays of the plain full-grid search."""
    rec = csvgen.generate(["force_delay"], seed=4, duration_s=12.0)
    s = Search(D.prepare(rec.t, rec.x, rec.f), 5, None)
    terms = list(T.Model(["mass", "damping", "stiffness"]).terms)
    got = s.delay_search(terms, D.ModelState(["mass", "damping", "stiffness"]))
    old = E.COARSE_MIN_POINTS
    try:
        E.COARSE_MIN_POINTS = 10 ** 9
        want = s.delay_search(terms, D.ModelState(["mass", "damping", "stiffness"]))
    finally:
        E.COARSE_MIN_POINTS = old
    assert got == want


def test_stribeck_shape_search_with_its_factors_kept_is_the_plain_search(monkeypatch):
    """The 2-D stribeck grid computes exp(-(ẋ/v_s)²) and tanh(ẋ/v_c) once per value: the same points as the term's
    own columns at every grid point."""
    rec = csvgen.generate(["coulomb"], seed=3, duration_s=12.0)
    s = Search(D.prepare(rec.t, rec.x, rec.f), 5, None)
    terms = list(T.Model(["mass", "damping", "stiffness"]).terms)
    st = D.ModelState(["mass", "damping", "stiffness"])
    got = Shaped().search(s, "stribeck", terms, st)
    monkeypatch.setattr(Shaped, "FACTORS", {})
    assert Shaped().search(s, "stribeck", terms, st) == got
