"""tests/helpers/gen_impact.py makes physically sane records, and `teleop diagnose` keeps the README's claims on them.

The generator: a PD-driven arm presses an object of its own mass through a
stiff contact (see its docstring). First the physics is checked against the
parameters it was given (impacts ring, steady holds obey the force law); then
the README's hidden-effect claims (tests/sim/test_diagnosis_sim.py makes them on
the simulator) are made on its records through the CLI. Claims today's
diagnosis does not keep are strict xfails with the reason: a fix flips them.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from common import diagnosis as D
from common.app import diagnose_cmd as CLI
from tests.helpers import gen_impact as G

_cache: dict = {}


def rec(effects=(), seed=11, **kw):
    key = (tuple(effects), seed, repr(sorted(kw.items())))
    if key not in _cache:
        _cache[key] = G.generate(effects, seed=seed, **kw)
    return _cache[key]


def hold_windows(r, settle_s=0.4, min_s=0.3):
    """Sample ranges inside reference holds in contact, after the object has settled."""
    out = []
    for t0, t1 in r.holds:
        i0, i1 = int(round((t0 + settle_s) / 1e-3)), int(round(t1 / 1e-3))
        if (i1 - i0) * 1e-3 >= min_s and r.f_true[i0:i1].min() > 0.5:
            out.append((i0, i1))
    return out


# ---------------------------------------------------------------------------
# physics


def test_every_press_starts_with_an_impact_that_rings_for_tens_of_ms():
    r = rec((), seed=11, duration_s=30.0)
    assert len(r.onsets) >= 5
    rung = 0
    for t_on in r.onsets:
        i = int(round(t_on / 1e-3))
        seg = r.f_true[i:i + 60]
        tt = np.arange(len(seg))
        detr = seg - np.polyval(np.polyfit(tt, seg, 2), tt)
        crossings = int(np.sum(np.diff(np.sign(detr)) != 0))
        later = r.f_true[i + 200:i + 260]
        later = later - np.polyval(np.polyfit(np.arange(len(later)), later, 2), np.arange(len(later)))
        if np.std(detr) > 10 * max(np.std(later), 1e-6) and crossings >= 4:
            rung += 1
    assert rung >= 0.6 * len(r.onsets), (rung, len(r.onsets))


def test_a_fast_press_on_a_light_object_bounces_and_contacts_again():
    r = rec((), seed=11, duration_s=30.0, params={"m_o": 0.1})
    c = r.in_contact
    on = np.flatnonzero(c[1:] & ~c[:-1]) + 1
    recontacts = sum(1 for t in r.onsets for o in on if 0 < o * 1e-3 - t < 0.15)
    assert recontacts >= 1


@pytest.mark.parametrize("effects", [(), ("cubic_stiffness",), ("preload",), ("hunt_crossley",)])
def test_in_steady_holds_the_force_is_the_injected_force_law_of_the_object(effects):
    r = rec(effects, seed=12, duration_s=30.0, ratio=20.0)
    P, E = r.params, r.params["effects"]
    wins = hold_windows(r)
    assert len(wins) >= 2
    for i0, i1 in wins:
        f = float(np.mean(r.f_true[i0:i1]))
        dlt = float(np.mean(r.x_obj[i0:i1])) - r.truth_rest_m
        if "hunt_crossley" in effects:
            law = E["k_h"] * dlt ** E["n"]
        else:
            law = P["k"] * dlt + E.get("F0", 0.0) + E.get("k3", 0.0) * dlt ** 3
        assert f == pytest.approx(law, rel=0.01, abs=0.01)
        # the tool sees the object through the stiff contact: x_tip − x_obj = f / k_c
        gap = float(np.mean(r.x_tip[i0:i1] - r.x_obj[i0:i1]))
        assert gap == pytest.approx(f / P["k_c"], rel=0.02, abs=1e-7)


def test_relaxation_makes_the_force_decay_during_a_hold_with_the_maxwell_time_constant():
    r = rec(("relaxation",), seed=13, duration_s=40.0, ratio=30.0)
    P, E = r.params, r.params["effects"]
    checked = 0
    for t0, t1 in r.holds:
        i0, i1 = int(round((t0 + 0.1) / 1e-3)), int(round(t1 / 1e-3))
        if (i1 - i0) * 1e-3 < 1.0 or r.f_true[i0:i1].min() <= 0.5:
            continue
        # what the spring does not explain is the Maxwell arm's force: F_r0·exp(−t/τ)
        g = r.f_true - P["k"] * (r.x_obj - r.truth_rest_m)
        g0, g1 = float(np.mean(g[i0:i0 + 20])), float(np.mean(g[i1 - 20:i1]))
        dlt = float(np.mean(r.x_obj[i0:i0 + 20])) - r.truth_rest_m
        assert 0.05 < g0 <= 1.05 * E["k_r"] * dlt          # at most the arm's whole load
        assert g1 / g0 == pytest.approx(math.exp(-(i1 - i0 - 20) * 1e-3 / E["tau"]), abs=0.05)
        checked += 1
    assert checked >= 2


def test_the_noise_floor_the_diagnosis_measures_is_the_injected_sensor_noise():
    for seed in (11, 14):
        r = rec((), seed=seed, duration_s=30.0)
        p = D.prepare(r.t, r.x, r.f)
        assert p.noise_floor_N == pytest.approx(r.params["noise_N"], rel=0.1)


# ---------------------------------------------------------------------------
# the README's claims on gen_impact records, through `teleop diagnose`


def run_json(tmp_path, r, capsys, *args):
    path = tmp_path / "press.csv"
    if not path.exists():
        G.write_csv(path, r)
    capsys.readouterr()
    rc = CLI.main([str(path), "--json", "--no-report", "--quiet", *args])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out)


IMPACT_XFAIL = ("impact transients: after the right effect the error stays in the first ~50 ms of each contact, "
                "several times the noise (issue 12, 'impacts as their own phase')")
SINGLE = {
    # effect: (xfail reason of "recommended first, cuts the error in half", of "error with it near the noise")
    "coulomb": ("hunt_crossley is ranked and recommended above coulomb (contact points from the force step come "
                "out late after the impact, a soft contact absorbs it; issue 12, rest position fitted jointly)",
                IMPACT_XFAIL),
    "hunt_crossley": (None, IMPACT_XFAIL),
    "cubic_stiffness": ("contact_position is ranked and recommended above cubic_stiffness (issue 12: "
                        "contact_position competes as an effect)", IMPACT_XFAIL),
    "quadratic_damping": ("recommended, but it removes only ~37 % of the error: the impact transients dominate "
                          "what is left (issue 12, impacts as their own phase)", IMPACT_XFAIL),
}


def _maybe_xfail(reason):
    return [pytest.mark.xfail(reason=reason, strict=True)] if reason else []


@pytest.mark.slow
@pytest.mark.parametrize("effect", [pytest.param(e, marks=_maybe_xfail(SINGLE[e][0])) for e in SINGLE])
def test_readme_claim_on_gen_impact_the_hidden_effect_is_recommended_and_cuts_the_error_in_half(
        tmp_path, capsys, effect):
    d = run_json(tmp_path, rec((effect,), seed=15, duration_s=30.0, ratio=20.0), capsys)
    top = d["candidates"][0]
    assert top["effect"] == effect, [(c["effect"], round(c["reduction"], 3)) for c in d["candidates"][:4]]
    assert d["recommendation"] == effect
    assert top["reduction"] >= 0.5


@pytest.mark.slow
@pytest.mark.parametrize("effect", [pytest.param(e, marks=_maybe_xfail(SINGLE[e][1])) for e in SINGLE])
def test_readme_claim_on_gen_impact_with_the_effect_added_the_error_is_near_the_noise(tmp_path, capsys, effect):
    added = run_json(tmp_path, rec((effect,), seed=15, duration_s=30.0, ratio=20.0), capsys, "--add", effect)
    assert added["rms_error_N"] <= 1.3 * added["noise_floor_N"]


@pytest.mark.slow
def test_readme_claim_on_gen_impact_no_hidden_effect_means_no_effect_recommended(tmp_path, capsys):
    d = run_json(tmp_path, rec((), seed=16, duration_s=30.0), capsys)
    assert not d["recommendation"]


@pytest.mark.slow
@pytest.mark.xfail(reason=IMPACT_XFAIL + "; the effect-free model is not within 1.2x the noise", strict=True)
def test_readme_claim_on_gen_impact_no_hidden_effect_leaves_an_error_within_the_noise(tmp_path, capsys):
    d = run_json(tmp_path, rec((), seed=16, duration_s=30.0), capsys)
    assert d["rms_error_N"] <= 1.2 * d["noise_floor_N"]


@pytest.mark.slow
@pytest.mark.xfail(reason="combinations: coulomb + cubic_stiffness on impact data starts with hunt_crossley "
                          "(issue 12, joint selection)", strict=True)
def test_readme_claim_on_gen_impact_two_hidden_effects_are_found_one_after_the_other(tmp_path, capsys):
    r = rec(("coulomb", "cubic_stiffness"), seed=17, duration_s=30.0, ratio=20.0)
    first = run_json(tmp_path, r, capsys)
    a = first["recommendation"]
    assert a in ("coulomb", "cubic_stiffness")
    second = run_json(tmp_path, r, capsys, "--add", a)
    b = second["recommendation"]
    assert {a, b} == {"coulomb", "cubic_stiffness"}
