"""tests/helpers/gen_mujoco.py makes physically sane records from the MuJoCo engine (its physics, not the diagnosis).

The generator is a hold-out for ``teleop diagnose`` (bench/bench_diagnosis_accuracy.py --generators mujoco): these
tests check only that what it writes obeys the laws it was given — holds follow the block's force law, the
engine's contact rings and bounces, the sensor effects are the ones asked for, relaxation decays with its τ, and a
seed gives one record. Skips with one line when the ``mujoco`` extra is missing.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="mujoco not installed (pip install -e '.[mujoco]')")

from tests.helpers import gen_mujoco as G  # noqa: E402

_cache: dict = {}


def rec(effects=(), seed=5, **kw):
    key = (tuple(effects), seed, repr(sorted(kw.items())))
    if key not in _cache:
        _cache[key] = G.generate(effects, seed=seed, **kw)
    return _cache[key]


def hold_windows(r, settle_s=0.5, min_s=0.2, f_min=0.5):
    """Sample ranges inside the reference's holds in contact, after the block has settled."""
    out = []
    for t0, t1 in r.holds:
        i0, i1 = int(round((t0 + settle_s) / G.DT)), int(round(t1 / G.DT))
        if (i1 - i0) * G.DT >= min_s and r.f_true[i0:i1].min() > f_min:
            out.append((i0, i1))
    return out


def detrended(seg):
    tt = np.arange(len(seg))
    return seg - np.polyval(np.polyfit(tt, seg, 2), tt)


# ---------------------------------------------------------------------------
# force law in holds


@pytest.mark.parametrize("effects", [(), ("cubic_stiffness", "preload"), ("quadratic_damping", "layered")])
def test_force_in_holds_follows_the_blocks_law_within_the_noise(effects):
    r = rec(effects, seed=7, duration_s=40.0)
    P, E = r.params, r.params["effects"]
    win = hold_windows(r)
    assert len(win) >= 3
    for i0, i1 in win:
        q = r.x_block[i0:i1]
        law = P["k"] * q + E.get("k3", 0.0) * q ** 3 + E.get("F0", 0.0)
        if "x_L" in E:
            law = law + E["k2"] * np.maximum(q - E["x_L"], 0.0)
        # the block is at rest: the engine's contact force is the block's law (damping terms vanish) to 1 mN
        assert np.max(np.abs(r.f_true[i0:i1] - law)) < 1e-3 + 1e-3 * np.max(np.abs(law))
        # what the diagnosis sees: the measured force, minus its bias, averages to the law within 4 standard errors
        resid = r.f[i0:i1] - P["bias_N"] - law
        assert abs(resid.mean()) < 4 * P["noise_N"] / math.sqrt(i1 - i0) + 2e-3 * np.max(np.abs(law))
        # and the tool's encoder, through the engine's stiff soft contact in series, sees the same law to 2 %
        qt = r.x_tool[i0:i1] - r.truth_rest_m
        law_t = P["k"] * qt + E.get("k3", 0.0) * qt ** 3 + E.get("F0", 0.0)
        if "x_L" in E:
            law_t = law_t + E["k2"] * np.maximum(qt - E["x_L"], 0.0)
        assert np.all(np.abs(r.f_true[i0:i1] - law_t) < 0.02 * np.abs(law_t) + 0.02)


def test_hunt_crossley_holds_follow_k_delta_to_the_n_on_a_stop():
    r = rec(("hunt_crossley",), seed=8, duration_s=40.0)
    E = r.params["effects"]
    win = hold_windows(r)
    assert len(win) >= 3
    assert r.x_block.min() > -2e-4                         # the block rests on its stop at the spring's rest
    for i0, i1 in win:
        q = r.x_block[i0:i1]
        law = E["k_h"] * q ** E["n"]
        assert np.max(np.abs(r.f_true[i0:i1] - law)) < 1e-3 + 1e-3 * law.max()


def test_coulomb_is_the_engines_frictionloss_the_block_sticks_off_its_rest():
    r = rec(("coulomb",), seed=9, duration_s=40.0, ratio=40.0)
    P, F_c = r.params, r.params["effects"]["F_c"]
    v = np.gradient(r.x_block, G.DT)
    free = ~r.in_contact & (np.abs(v) < 1e-4)              # out of contact, the block at rest (0.1 mm/s)
    free[:1500] = False                                    # before the first press it is at its rest
    q = r.x_block[free]
    # between presses the spring cannot beat the dry friction: the block waits off its rest, |k·δ| ≤ F_c
    assert np.max(np.abs(q)) > 0.3 * F_c / P["k"]
    assert np.all(np.abs(P["k"] * q) <= 1.05 * F_c + 0.01)
    for i0, i1 in hold_windows(r):                          # in holds the force is k·δ ± at most F_c
        assert np.all(np.abs(r.f_true[i0:i1] - P["k"] * r.x_block[i0:i1]) <= 1.05 * F_c + 0.01)


# ---------------------------------------------------------------------------
# impacts: the engine's contact rings and bounces


def test_fast_presses_ring_and_bounce():
    rung = bounced = fast = 0
    for seed in (1, 3, 5, 6):
        r = rec((), seed=seed, duration_s=30.0)
        v = np.gradient(r.x_tool, G.DT)
        for t_on in r.onsets:
            i = int(round(t_on / G.DT))
            if i + 400 > len(r.t) or v[max(i - 3, 0):i + 1].max() < 0.025:
                continue                                   # a fast press: the tool hits at ≥ 25 mm/s
            fast += 1
            first = detrended(r.f_true[i:i + 60])
            later = detrended(r.f_true[i + 300:i + 360])
            crossings = int(np.sum(np.diff(np.sign(first)) != 0))
            if np.std(first) > 10 * max(np.std(later), 1e-6) and crossings >= 4:
                rung += 1
            if not r.in_contact[i:i + 80].all():
                bounced += 1
    assert fast >= 5
    assert rung >= 0.8 * fast                              # the first 60 ms oscillate, 0.3 s later it has died out
    assert bounced >= 0.5 * fast                           # the light block leaves the probe and comes back


# ---------------------------------------------------------------------------
# sensor effects


def test_encoder_quantisation_and_force_noise_as_asked():
    r = rec((), seed=4, duration_s=20.0, params={"encoder_m": 5e-6, "noise_N": 0.1, "bias_N": 0.2})
    steps = r.x / 5e-6
    assert np.max(np.abs(steps - np.round(steps))) < 1e-6
    assert np.max(np.abs(r.x - r.x_tool)) <= 2.5e-6 + 1e-12
    e = r.f - r.f_true
    assert abs(e.mean() - 0.2) < 4 * 0.1 / math.sqrt(len(e))
    assert abs(e.std() - 0.1) < 0.05 * 0.1                 # 20 000 samples: the std's error is 0.5 %


def test_force_delay_lags_the_reading_by_d():
    r = rec(("force_delay",), seed=6, duration_s=20.0, params={"noise_N": 0.02})
    d = r.params["effects"]["d"]
    assert r.main["force_delay"] == d
    e = r.f - r.params["bias_N"]
    errs = [np.mean((e[s:] - r.f_true[:len(r.f_true) - s]) ** 2) for s in range(0, 30)]
    assert abs(int(np.argmin(errs)) - d / G.DT) <= 1


def test_contact_position_moves_the_touch_off_the_laws_rest():
    r = rec(("contact_position",), seed=3, duration_s=30.0)
    E, P = r.params["effects"], r.params
    assert len(E["u"]) >= 3 and all(0.3 * E["u_max"] - 1e-12 <= u <= E["u_max"] for u in E["u"])
    assert r.scale["contact_position"] == pytest.approx(np.mean(E["u"]))
    for t_on in r.onsets:
        i = int(round(t_on / G.DT))
        assert r.x_block[i - 5] > 0.25 * E["u_max"]        # the block waits inside its spring's rest ...
    for i0, i1 in hold_windows(r):                          # ... and the law keeps its rest x_r
        assert np.max(np.abs(r.f_true[i0:i1] - P["k"] * r.x_block[i0:i1])) < 2e-3


# ---------------------------------------------------------------------------
# outside the library


def test_relaxation_decays_in_holds_with_its_tau():
    r = rec(("relaxation",), seed=2, duration_s=40.0, ratio=40.0)
    P, E = r.params, r.params["effects"]
    taus = []
    for t0, t1 in r.holds:
        i0, i1 = int(round((t0 + 0.05) / G.DT)), int(round(t1 / G.DT))
        if (i1 - i0) * G.DT < 0.7 * E["tau"] or r.f_true[i0:i1].min() < 0.5:
            continue
        excess = r.f_true[i0:i1] - P["k"] * r.x_block[i0:i1]   # the Maxwell element's force
        if excess[0] < 0.05:
            continue
        ok = excess > 0.05 * excess[0]
        tt = np.arange(i1 - i0)[ok] * G.DT
        slope = np.polyfit(tt, np.log(excess[ok]), 1)[0]
        taus.append(-1.0 / slope)
    assert len(taus) >= 2
    for tau in taus:
        assert abs(tau - E["tau"]) < 0.1 * E["tau"]


def test_backlash_puts_the_play_between_encoder_and_probe():
    r = rec(("backlash",), seed=5, duration_s=30.0)
    g = r.params["effects"]["g"]
    P = r.params
    rel = (r.x_tool - r.truth_rest_m) - r.x_block         # encoder depth minus the block's: the play (+ contact)
    c = r.in_contact & (r.f_true > 0.5)
    assert rel[c].max() - rel[c].min() > 0.6 * g           # the probe takes both ends of its play
    assert rel[c].max() - rel[c].min() < g + 2e-5 + r.f_true.max() / (20 * P["k"])


# ---------------------------------------------------------------------------
# records


def test_records_are_deterministic_per_seed_and_differ_between_seeds():
    a = G.generate(("coulomb", "cubic_stiffness"), seed=12, duration_s=10.0)
    b = G.generate(("coulomb", "cubic_stiffness"), seed=12, duration_s=10.0)
    c = G.generate(("coulomb", "cubic_stiffness"), seed=13, duration_s=10.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.f, b.f) and a.main == b.main
    assert len(a.t) != len(c.t) or not np.array_equal(a.f, c.f)


def test_unknown_effect_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown effect"):
        G.generate(("gravity",), seed=0, duration_s=8.0)
