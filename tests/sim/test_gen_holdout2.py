"""tests/helpers/gen_holdout2.py makes the records it says it makes (its physics, not the diagnosis).

The generator is the second hold-out of ``teleop diagnose`` (bench/bench_diagnosis_accuracy.py --generators
holdout2): these tests check only the generator — a seed gives one record, the sample clock jitters but runs
forward, each library effect is exactly the library's own term (``common.terms``) of the record's own motion at
about its drawn size, the outside effects are there, and a record is quick to make. The diagnosis is never run on
these records (the hold-out rule in the module's docstring).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from common import terms as T
from tests.helpers import gen_holdout2 as G

# the benchmark's generators, not the core or the lock-step system: ~10-15 s of records; make test runs them, make
# test-fast (≤ 90 s, issue 15) leaves them out
pytestmark = pytest.mark.slow

_cache: dict = {}


def rec(effects=(), seed=6, duration_s=20.0, **kw):
    key = (tuple(effects), seed, duration_s, repr(sorted(kw.items())))
    if key not in _cache:
        _cache[key] = G.generate(effects, seed=seed, duration_s=duration_s, **kw)
    return _cache[key]


def motion(r):
    """Deflection, speed and acceleration of the true tool path (m, m/s, m/s²), settled contact samples."""
    y = r.x_true - r.params["x_r"]
    v = np.gradient(y, r.t)
    a = np.gradient(v, r.t)
    c = G._settled(r.in_contact, 30) & (y > 0)
    return y, v, a, c


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_a_seed_gives_one_record_and_another_seed_another():
    a = G.generate(("coulomb", "relaxation"), seed=5, duration_s=10)
    b = G.generate(("coulomb", "relaxation"), seed=5, duration_s=10)
    c = G.generate(("coulomb", "relaxation"), seed=8, duration_s=10)
    for k in ("t", "x", "f"):
        assert np.array_equal(getattr(a, k), getattr(b, k))
    assert a.main == b.main
    assert not np.array_equal(a.f[:1000], c.f[:1000])


def test_shapes_finite_and_the_drawn_ranges():
    rng = np.random.default_rng(3)
    for seed in (1, 2):
        eff = G.random_case(rng)
        r = G.generate(eff, seed=seed)
        p = r.params
        assert 8.0 <= p["duration_s"] <= 60.0
        assert len(r.t) == len(r.x) == len(r.f) == int(round(p["duration_s"] * 1000)) + 1
        assert np.isfinite(r.t).all() and np.isfinite(r.x).all() and np.isfinite(r.f).all()
        assert 0.02 <= p["noise_N"] <= 0.2 and 250 <= p["k"] <= 3000 and 0.1 <= p["m"] <= 1.0
        steps = np.round(r.x / p["encoder_m"])
        assert np.allclose(r.x, steps * p["encoder_m"])                 # the encoder's quantisation
        assert r.in_contact.any() and (~r.in_contact).any()
        assert set(eff) <= set(G.LIBRARY + G.OUTSIDE)
    with pytest.raises(ValueError, match="unknown effect"):
        G.generate(("friction",), seed=1)


def test_sample_times_jitter_but_increase():
    t = rec().t
    dt = np.diff(t)
    assert (dt > 0).all()
    assert dt.min() >= 1e-3 - 2 * G.JITTER_S - 1e-12 and dt.max() <= 1e-3 + 2 * G.JITTER_S + 1e-12
    assert np.std(dt) > 20e-6            # uniform ±50 µs per sample: std of a difference is 41 µs


def test_the_effect_free_record_is_the_base_law_in_contact():
    r = rec()
    y, v, a, c = motion(r)
    p = r.params
    res = r.f_true - (p["m"] * a + p["b"] * v + p["k"] * y)
    assert rms(res[c]) < 0.1 * p["noise_N"]


def _library_force(name, q, k, b, y, v, a):
    if name == "coulomb":
        return q["F_c"] * T.parse_spec(f"coulomb(v_s={q['v_s']})").columns(y, v, a)[:, 0]
    if name == "stribeck":
        return q["F_st"] * T.parse_spec(f"stribeck(v_s={q['v_s']}, v_c={q['v_c']})").columns(y, v, a)[:, 0]
    if name == "cubic_stiffness":
        return q["k3"] * T.parse_spec("cubic_stiffness").columns(y, v, a)[:, 0]
    if name == "quadratic_damping":
        return q["c2"] * T.parse_spec("quadratic_damping").columns(y, v, a)[:, 0]
    if name == "preload":
        return q["F0"] * T.parse_spec("preload").columns(y, v, a)[:, 0]
    if name == "hunt_crossley":       # replaces the linear spring and damper
        cols = T.parse_spec(f"hunt_crossley(n={q['n']})").columns(y, v, a)
        return cols @ np.array([q["k_h"], q["lam"]]) - k * y - b * v
    raise AssertionError(name)


@pytest.mark.parametrize("name", ["coulomb", "stribeck", "cubic_stiffness", "quadratic_damping", "preload",
                                  "hunt_crossley"])
def test_each_library_effect_is_the_library_term_at_its_drawn_size(name):
    """The contact force minus the base law is the library's term with the record's main parameter.

    Its RMS over the contact samples is the size drawn (3–50× noise), within what the operator can drive; against
    the same seed without it the force changes too — by less than the size where the effect stiffens or slows the
    object, since the operator drives a force and the object yields (the depth changes instead).
    """
    r, r0 = rec((name,)), rec(())
    y, v, a, c = motion(r)
    p, q = r.params, r.params["effects"][name]
    res = r.f_true - (p["m"] * a + p["b"] * v + p["k"] * y)
    lib = _library_force(name, q, p["k"], p["b"], y, v, a)
    assert rms((res - lib)[c]) < 0.03 * rms(lib[c]) + 0.01
    if name != "hunt_crossley":
        assert r.main[name] == q[G._AMPLITUDE.get(name, "F0")]
        assert 3 * p["noise_N"] <= q["size_N"] <= 50 * p["noise_N"]
        capped = q.get("cap") is not None and math.isclose(r.main[name], q["cap"])
        assert 0.3 * q["size_N"] <= rms(lib[c]) <= 1.3 * q["size_N"] or capped
    else:
        assert r.main[name] == q["n"] and 1.3 <= q["n"] <= 2.5
    c0 = c & G._settled(r0.in_contact, 30)
    assert rms((r.f_true - r0.f_true)[c0]) > 0.15 * rms(lib[c])


def test_preload_holds_the_tool_on_the_surface_until_the_hand_beats_it():
    r = rec(("preload",))
    y, v, a, c = motion(r)
    F0 = r.main["preload"]
    on_stop = G._settled(r.in_contact, 3) & (np.abs(y) < 1e-9)          # after the touch's impulse
    assert on_stop.sum() > 20
    assert (r.f_true[on_stop] <= F0 * 1.02 + 1e-9).all()            # the stop carries up to the preload
    assert (r.f_true[c & (y > 1e-4)] > F0).mean() > 0.95             # pressed in: more than the preload


def _lag_s(r):
    """The delay (0.05 ms grid) that best maps the true contact force onto the reading, on settled contact."""
    c = G._settled(r.in_contact, 30)
    a = r.f - np.median(r.f[~r.in_contact])
    errs = [np.mean((a[c] - np.interp(r.t[c] - L, r.t, r.f_true)) ** 2) for L in np.arange(0, 25e-3, 5e-5)]
    return float(np.argmin(errs)) * 5e-5


def test_force_delay_lags_the_reading_by_main():
    r = rec(("force_delay",))
    h = G.SAMPLE_S / G.SUBSTEPS
    assert 3e-3 <= r.params["effects"]["force_delay"]["d"] <= 20e-3
    # f_true is the step-averaged force (half a step late already); main counts that half step. Half a sample of
    # tolerance: the gauge's first-order lag is a delay only for slow signals, and the fit sees faster ones too
    assert abs(_lag_s(r) - (r.main["force_delay"] - h / 2)) <= 0.5e-3
    assert _lag_s(rec(())) <= 1.2e-3                                   # the gauge alone: its time constant


def test_contact_position_finds_the_surface_still_in_at_the_touches():
    r = rec(("contact_position",))
    q, p = r.params["effects"]["contact_position"], r.params
    assert r.main["contact_position"] == p["x_r"]
    u = np.array(q["u_touch"])
    assert len(u) >= 3 and (u > 0.2 * q["u"]).all()
    assert r.scale["contact_position"] == pytest.approx(u.mean())
    starts = np.flatnonzero(r.in_contact[1:] & ~r.in_contact[:-1]) + 1
    steps = [np.median(r.f_true[s + 5: s + 20]) for s in starts[: len(u)]]
    assert np.median(np.array(steps) / (p["k"] * u[: len(steps)])) > 0.5   # the spring is loaded when touched
    free = rec(())
    s0 = np.flatnonzero(free.in_contact[1:] & ~free.in_contact[:-1]) + 1
    assert np.median([free.f_true[s + 5] for s in s0]) < 0.5 * np.median(steps)


def _hold_decay(r):
    out = []
    for t0, t1 in r.params["holds_s"]:
        i0, i1 = np.searchsorted(r.t, t0 + 0.05), np.searchsorted(r.t, t1) - 1
        if i1 - i0 > 500 and r.in_contact[i0:i1].all():
            out.append(np.mean(r.f_true[i0:i0 + 50]) - np.mean(r.f_true[i1 - 50:i1]))
    return np.array(out)


def test_relaxation_the_force_decays_in_holds():
    r, r0 = rec(("relaxation",)), rec(())
    with_, without = _hold_decay(r), _hold_decay(r0)
    assert len(with_) >= 1 and len(with_) == len(without)
    assert (with_ - without > 0.1 * r.params["effects"]["relaxation"]["size_N"]).all()
    assert (np.abs(without) < 0.05).all()


def test_drift_moves_the_free_motion_force_level():
    def levels(r, w=500):
        return np.array([np.median(r.f[s:s + w]) for s in range(0, len(r.f) - w, w)
                         if not r.in_contact[s:s + w].any()])

    r, r0 = rec(("drift",)), rec(())
    lv, lv0 = levels(r), levels(r0)
    assert len(lv) >= 4
    assert np.ptp(lv) > 0.5 * r.params["effects"]["drift"]["size_N"]
    assert np.ptp(lv0) < 0.5 * r.params["noise_N"]


def test_layered_stiffens_below_its_depth():
    r = rec(("layered",))
    y, v, a, c = motion(r)
    p, q = r.params, r.params["effects"]["layered"]
    res = r.f_true - (p["m"] * a + p["b"] * v + p["k"] * y)
    lay = q["k2"] * q["w"] * np.logaddexp(0.0, (y - q["y_L"]) / q["w"])
    assert rms((res - lay)[c]) < 0.03 * rms(lay[c]) + 0.01
    shallow, deep = c & (y < q["y_L"] - 2 * q["w"]), c & (y > q["y_L"] + q["w"])
    assert shallow.sum() > 100 and deep.sum() > 100
    assert rms(res[shallow]) < 0.2 * rms(res[deep])


def test_backlash_the_encoder_lags_the_tool_by_the_play():
    r, r0 = rec(("backlash",)), rec(())
    g, enc = r.params["effects"]["backlash"]["g"], r.params["encoder_m"]
    err = r.x - r.x_true
    assert np.abs(err).max() == pytest.approx(g / 2, abs=enc)
    assert (np.abs(err) > 0.4 * g).mean() > 0.3                    # most of the time the play is taken up
    assert np.abs(r0.x - r0.x_true).max() <= enc / 2 + 1e-12


def test_the_operator_drives_a_force_a_stiffer_object_is_pressed_less_deep():
    r, r0 = rec(("cubic_stiffness",)), rec(())
    assert r.x_true.max() < r0.x_true.max()


def test_a_record_is_quick_to_make():
    # friction and quadratic drag together take the implicit path in every step, and the sizing reruns twice: the
    # slowest kind of record. Measured here for 60 s records: 1.6–2.4 s CPU (seeds 3, 4, 5, 27; one friction effect
    # alone ≤ 1.6 s over 24 seeds, effect-free 0.3 s) on a 2-core shared VM; process_time is this process's CPU, so
    # the neighbours' load does not count, but a hog on a sibling hyperthread of a 2-vCPU VM slows each of our cycles
    # (~1.5-2x), so 8 s: 3x the slowest measured, a slower CPU and such a neighbour together.
    t0 = time.process_time()
    r = G.generate(("coulomb", "quadratic_damping"), seed=27, duration_s=60)
    assert time.process_time() - t0 < 8.0
    assert r.params["duration_s"] == 60
