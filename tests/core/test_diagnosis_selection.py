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
