"""teleop diagnose: the set selection's tests of whether the depth dependence is in the library at all.

A layered object (the stiffness steps up by k2 = 2k beyond a depth, a law no
library effect has) must not be sold as hunt_crossley or cubic_stiffness: a
free depth law (a linear spline in the deflection) fits it clearly better on
held-out data, and the diagnosis says the missing effect is not in the
library. The same free law must not block a library law that is right: a
hidden cubic spring is still recommended. Records from ``tests/helpers/csvgen.py``
(seeds other than the benchmark's).
"""

from __future__ import annotations

import numpy as np
import pytest

from common import diagnosis as D
from common import terms as T
from tests.helpers import csvgen

K = csvgen.Truth().stiffness_N_m


def _layered(xe, v, a):
    return 2.0 * K * np.maximum(xe - 0.0055, 0.0)   # about half the typical depth of csvgen's presses


@pytest.mark.parametrize("seed", [3, 7])
def test_a_layered_object_is_said_to_be_outside_the_library_by_depth_not_sold_as_a_library_law(seed):
    r = csvgen.generate([], seed=seed, duration_s=40.0, extra_force=_layered)
    dg = D.diagnose(D.prepare(r.t, r.x, r.f))
    assert dg.recommendation is None, dg.recommendation_text
    assert dg.recommended_set == []
    assert "not in the library" in dg.recommendation_text
    assert "depth" in dg.recommendation_text
    # hunt_crossley (n fitted) would remove most of the error: the free law is what says it is the wrong law
    hc = next(c for c in dg.candidates if c.effect == "hunt_crossley")
    assert hc.reduction >= 0.5


def test_the_free_depth_law_does_not_block_a_hidden_cubic_spring():
    r = csvgen.generate(["cubic_stiffness"], seed=3, duration_s=40.0)
    dg = D.diagnose(D.prepare(r.t, r.x, r.f))
    assert dg.recommendation == "cubic_stiffness"
    assert dg.recommended_set == ["cubic_stiffness"]


@pytest.mark.parametrize("seed", [3, 5])
def test_a_cubic_spring_under_a_hunt_crossley_contact_is_found_with_n_searched_again(seed):
    # hunt_crossley's n, fitted first, bends towards the cubic spring it lacks; judged with that n frozen, the
    # cubic term looked useless and the chain ended on hunt_crossley alone (it must search n again with it in)
    par = {"hunt_crossley": {"n": 2.0, "k": 1.0e5, "lam": 2.0e4}, "cubic_stiffness": {"k3": 3.0e6}}
    r = csvgen.generate(["hunt_crossley", "cubic_stiffness"], seed=seed, duration_s=30.0, params=par)
    assert sorted(D.follow_recommendations(D.prepare(r.t, r.x, r.f))[0]) == ["cubic_stiffness", "hunt_crossley"]


def test_add_reports_the_refitted_candidate_the_sweep_judged_and_the_look_ahead_stays_with_it():
    # review finding: `--add cubic_stiffness` on a hunt_crossley model printed k3 fitted with n frozen while its
    # `after` model had n searched again; and a refitted candidate lost its two-step look-ahead (with_contact)
    from common.diagnosis.search import Search

    par = {"hunt_crossley": {"n": 2.0, "k": 1.0e5, "lam": 2.0e4}, "cubic_stiffness": {"k3": 3.0e6}}
    r = csvgen.generate(["hunt_crossley", "cubic_stiffness"], seed=3, duration_s=30.0, params=par)
    prep = D.prepare(r.t, r.x, r.f)
    dg = D.diagnose(prep, add=["hunt_crossley", "cubic_stiffness"])
    step = dg.steps[-1]
    assert "searched again" in " ".join(step.candidate.notes)  # the refit moved the shapes on this record
    assert step.candidate.state.specs == step.after.state.specs
    assert step.candidate.rms_error_N == pytest.approx(step.after.rms_error_N)
    s = Search(prep, 5, None)
    base = dg.steps[0].after
    c = s.candidates(base.state, base, [], only="cubic_stiffness")[0]
    c.with_contact = {"rms_error_N": 0.0, "contact_position_m": 0.0, "plausible": True}
    again = s.reshaped(base.state, base, c)
    assert again is not c and again.with_contact is c.with_contact


def test_two_velocity_effects_that_are_consistent_only_together_are_chosen_as_a_pair():
    # a lock-step simulation with two long presses at different speeds (bench_diagnosis_accuracy.py seed 2, record
    # 24, rounded): with the cubic spring in, coulomb alone (-38 %, implausible: negative) and quadratic_damping alone
    # (-32 %) each lowered the held-out error overall and raised it in the other press's folds, so neither was
    # consistent and the chain ended on the spring; with either in, the other is better in every fold
    from common.app import lockstep
    from common.app import scenario

    o = {"environment.hidden": ["coulomb", "cubic_stiffness", "quadratic_damping"], "duration_s": 21.5,
         "seed": 2000030, "environment.mass_kg": 0.515, "environment.damping_Ns_m": 17.8,
         "environment.stiffness_N_m": 344.0, "sensors.force_noise_N": 0.0315, "sensors.encoder_resolution_m": 6.1e-6,
         "environment.coulomb_N": 0.175, "environment.cubic_stiffness_k3": 59500.0,
         "environment.quadratic_damping_c2": 3280.0}
    r = lockstep.run(scenario.load("quick", o))
    prep = D.prepare(r.slave["t"], r.slave["x"], r.slave["f"])
    add, dg = D.follow_recommendations(prep)
    assert sorted(add) == ["coulomb", "cubic_stiffness", "quadratic_damping"], (add, dg.recommendation_text)
    p = dict(zip(dg.fit.param_names, dg.fit.theta))
    assert p["coulomb"] == pytest.approx(0.175, rel=0.25)
    assert p["c2"] == pytest.approx(3280.0, rel=0.25)
    assert p["damping"] == pytest.approx(17.8, rel=0.25)
    assert dg.fit.rms_error_N < 1.3 * prep.noise_floor_N
    # the step that chose the pair says so, and its set is the pair
    assert add[0] == "cubic_stiffness"
    first = D.diagnose(prep, add=["cubic_stiffness"])
    assert first.recommendation in ("coulomb", "quadratic_damping")
    assert "stands in for the other" in first.recommendation_text, first.recommendation_text
    assert sorted(first.recommended_set) == ["coulomb", "quadratic_damping"]


def test_a_missing_preload_does_not_pass_for_a_depth_law_outside_the_library():
    """A preload is a force step at contact, which the free depth law's first ramp imitates: on this record
    (gen_holdout, cubic spring + preload + quadratic damping, the benchmark's seed 3 record 19) the spline
    beat the library's laws by 0.44 against 0.90 N at the first step, so "not in the library" was said and
    nothing recommended. The spline must also win with a preload on both sides; here it does not, and the
    chain goes on to a depth law, the preload and the damping, ending within 1.2x the noise."""
    from tests.helpers import gen_holdout

    r = gen_holdout.generate(("cubic_stiffness", "preload", "quadratic_damping"), seed=3000028)
    prep = D.prepare(r.t, r.x, r.f)
    dg = D.diagnose(prep)
    assert "not in the library" not in dg.recommendation_text, dg.recommendation_text
    assert dg.recommendation in ("hunt_crossley", "cubic_stiffness"), dg.recommendation_text
    add, last = D.follow_recommendations(prep, 6)
    assert {"preload", "quadratic_damping"} <= set(add), add
    assert set(add) & {"hunt_crossley", "cubic_stiffness"}, add
    assert last.fit.rms_error_N <= 1.2 * last.noise_floor_N


def test_a_soft_contact_on_a_fixed_object_gets_one_rest_position_searched_with_its_exponent():
    """The project's simulator, a hunt_crossley object at a fixed rest position (the benchmark's seed 3
    record 64: n 1.693, rest 50 mm). A power-law force rises from zero slope, so each contact's force step comes
    late; refined contact by contact (0.2 to 0.7 mm off) with n, the model left 0.22 N against a 0.13 N noise
    and cubic_stiffness was added beside it. One rest position searched together with n finds both and nothing
    more is recommended."""
    from common.app import lockstep as SIM
    from common.app import scenario as S

    o = {"environment.hidden": ["hunt_crossley"], "duration_s": 45.7, "seed": 3000073,
         "environment.mass_kg": 0.442, "environment.damping_Ns_m": 27.07, "environment.stiffness_N_m": 1581.0,
         "sensors.force_noise_N": 0.1319, "sensors.encoder_resolution_m": 3.574e-06,
         "environment.hunt_crossley_n": 1.6932, "environment.hunt_crossley_k": 67720.7,
         "environment.hunt_crossley_lambda": 60367.2}
    sc = S.load("quick", o)
    res = SIM.run(sc)
    prep = D.prepare(res.slave["t"], res.slave["x"], res.slave["f"])
    add, dg = D.follow_recommendations(prep, 6)
    assert add == ["hunt_crossley"], (add, dg.recommendation_text)
    n = T.parse_spec(next(s for s in dg.fit.state.specs if s.startswith("hunt_crossley"))).args["n"]
    assert abs(n - 1.6932) <= 0.03, n
    assert dg.fit.state.rest_position_m is not None
    assert abs(dg.fit.state.rest_position_m - sc.environment.rest_position_m) <= 0.05e-3
    assert dg.fit.rms_error_N <= 1.1 * dg.noise_floor_N
    # asked for by hand, with an exponent given (to the 0.001 the diagnosis keeps n to): kept, the rest position searched
    fixed = D.diagnose(prep, add=["hunt_crossley(n=1.654)", "contact_position"])
    assert "hunt_crossley(n=1.654)" in fixed.fit.state.specs, fixed.fit.state.specs
    assert fixed.fit.state.rest_position_m is not None
    assert abs(fixed.fit.state.rest_position_m - sc.environment.rest_position_m) <= 0.5e-3
