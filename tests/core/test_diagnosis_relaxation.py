"""A memory effect no library term has — force relaxation in holds — is named, and a user term that sees time
and the contact episode (``docs/examples/relaxation.py``) explains it (issue 12).

Data: ``tests/helpers/csvgen.py`` presses (1 kHz, 1 µm encoder, σ = 0.05 N) with a Maxwell element added to the force
here: k_r·z, z the element's stretch, relaxing with τ = 0.4 s during every contact.
"""
import math
import runpy
from pathlib import Path

import pytest

from tests.helpers import csvgen  # noqa: E402

from common import diagnosis as D  # noqa: E402
from common import terms as T  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
K_R, TAU = 400.0, 0.4


def _relaxing_record(seed=3):
    r = csvgen.generate([], seed=seed, duration_s=40.0)
    p0 = D.prepare(r.t, r.x, r.f)
    f = r.f.copy()
    for ep in p0.episodes:           # the Maxwell element, written out here (not the example's code)
        z = 0.0
        for i in range(ep.i0, ep.i1):
            xe = max(p0.x_e[i], 0.0)
            xe_prev = max(p0.x_e[i - 1], 0.0) if i > ep.i0 else 0.0
            z = z * math.exp(-p0.dt_s / TAU) + (xe - xe_prev)
            f[i] += K_R * z
    return r.t, r.x, f


@pytest.fixture
def registry(monkeypatch):
    monkeypatch.setattr(T, "_FACTORIES", dict(T._FACTORIES))   # the example's term does not leak into other tests


def test_relaxation_is_not_blamed_on_a_library_effect_and_the_holds_are_named():
    t, x, f = _relaxing_record()
    dg = D.diagnose(D.prepare(t, x, f))
    assert dg.fit.rms_error_N > 2 * dg.noise_floor_N
    assert any(s.startswith("by time in a hold") and "relaxation" in s for s in dg.findings), dg.findings


def test_a_context_user_term_for_relaxation_is_found_with_its_stiffness(registry):
    runpy.run_path(str(ROOT / "docs" / "examples" / "relaxation.py"))
    t, x, f = _relaxing_record()
    p = D.prepare(t, x, f)
    lib = [f"relaxation(tau={TAU:g})"] + [n for n in D.default_library() if n != "relaxation"]
    dg = D.diagnose(p, library=lib)
    assert dg.recommendation == "relaxation", dg.recommendation_text
    top = next(c for c in dg.candidates if c.effect == "relaxation")
    assert top.parameters["k_r"] == pytest.approx(K_R, rel=0.15)
    assert top.rms_error_N <= 1.5 * dg.noise_floor_N
