"""Impacts as their own phase, a drifting sensor tared piecewise, and the set of effects chosen at once (issue 12).

Data: ``tests/helpers/csvgen.py`` presses (1 kHz, 1 µm encoder, σ = 0.05 N), with, added here, what that generator
does not make: ringing after each contact's force step (a damped 150 Hz oscillation, as a stiff contact with a
mass behind it rings) and a slowly drifting force-sensor bias.
"""
import math

import numpy as np
import pytest

from tests.helpers import csvgen  # noqa: E402

from common import diagnosis as D  # noqa: E402

NOISE = 0.05


def _ringing(r, amp=1.5, hz=150.0, tau=0.015):
    """f with a damped oscillation starting at each true contact (where the tool reaches the block)."""
    f = r.f.copy()
    p0 = D.prepare(r.t, r.x, r.f)
    for ep in p0.episodes:
        k = np.arange(ep.i0, min(ep.i1, ep.i0 + int(0.12 / p0.dt_s)))
        tt = r.t[k] - r.t[ep.i0]
        f[k] += amp * np.exp(-tt / tau) * np.sin(2 * math.pi * hz * tt)
    return f, p0


def test_ringing_after_each_contact_is_an_impact_transient_left_out_and_nothing_is_recommended():
    r = csvgen.generate([], seed=5, duration_s=40.0)
    f, p0 = _ringing(r)
    p = D.prepare(r.t, r.x, f)
    assert len(p.episodes) == len(p0.episodes)
    hit = [d for d in p.impact_ms if d > 0]
    assert len(hit) >= 0.8 * len(p.episodes)
    assert 20 <= np.median(hit) <= 150                         # ~5 time constants of ringing, in ms
    assert any(n.startswith("impact transient") for n in p.notes)
    assert not np.isin(np.flatnonzero(p.impact_mask), p.contact_idx).any()
    dg = D.diagnose(p)
    assert dg.fit.rms_error_N <= 1.3 * dg.noise_floor_N       # the noise verdict is on what the model explains
    assert dg.recommendation is None


def test_the_ringing_left_out_is_many_times_the_noise_where_it_is():
    # the claim above is not vacuous: over the first 100 ms of each contact the ringing is ≥ 5x the noise
    r = csvgen.generate([], seed=5, duration_s=40.0)
    f, p0 = _ringing(r)
    k = np.concatenate([np.arange(ep.i0, ep.i0 + 100) for ep in p0.episodes])
    assert float(np.sqrt(np.mean((f - r.f)[k] ** 2))) >= 5 * NOISE


def test_a_drifting_sensor_bias_is_tared_piecewise_and_not_called_an_effect():
    r = csvgen.generate(["coulomb"], seed=6, duration_s=40.0)
    drift = 0.6 * np.sin(2 * math.pi * r.t / 35.0) + 0.01 * r.t         # N: 12x the noise, slow
    p = D.prepare(r.t, r.x, r.f + drift)
    assert any(n.startswith("sensor drift") for n in p.notes)
    # all presses but at most one found (known: the bias is extrapolated flat after the last free stretch it
    # sees, so two presses close together at the record's end can merge)
    assert len(p.episodes) >= len(r.contact_positions_m) - 1
    dg = D.diagnose(p)
    assert dg.recommended_set == ["coulomb"], dg.recommendation_text
    top = next(c for c in dg.candidates if c.effect == "coulomb")
    assert top.parameters["coulomb"] == pytest.approx(1.5, rel=0.05)
    assert "force_delay" not in dg.recommended_set


def test_no_drift_is_reported_on_a_steady_sensor():
    r = csvgen.generate(["coulomb"], seed=6, duration_s=40.0)
    assert not any(n.startswith("sensor drift") for n in D.prepare(r.t, r.x, r.f).notes)


def test_two_hidden_effects_are_chosen_together_as_the_recommended_set():
    r = csvgen.generate(["coulomb", "cubic_stiffness"], seed=7, duration_s=40.0)
    dg = D.diagnose(D.prepare(r.t, r.x, r.f))
    assert set(dg.recommended_set) == {"coulomb", "cubic_stiffness"}, dg.recommendation_text
    assert dg.recommendation in dg.recommended_set
    assert dg.selected_fit.rms_error_N <= 1.3 * dg.noise_floor_N


def test_coulombs_smoothing_speed_is_fitted():
    r = csvgen.generate(["coulomb"], seed=8, duration_s=40.0, params={"coulomb": {"F_c": 1.5, "v_s": 0.0008}})
    dg = D.diagnose(D.prepare(r.t, r.x, r.f))
    top = dg.candidates[0]
    assert top.effect == "coulomb"
    assert top.parameters["v_s"] == pytest.approx(0.0008, rel=0.3)
    assert top.parameters["coulomb"] == pytest.approx(1.5, rel=0.05)
