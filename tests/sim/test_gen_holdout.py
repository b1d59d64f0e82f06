"""tests/helpers/gen_holdout.py injects the effects it is asked for (its physics, not the diagnosis).

Until 2026-12-22 it injected none: it looked effects up by name in the dict of
their parameters (``"c2" in E``, never ``"quadratic_damping"``), so every
record was effect-free whatever its label, and a magnet-pinned object
(contact_position) was never pinned. These tests fail on either bug.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import gen_holdout as G

# the benchmark's generators, not the core or the lock-step system: ~10-15 s of records; make test runs them, make
# test-fast (≤ 90 s, issue 15) leaves them out
pytestmark = pytest.mark.slow

_base: dict = {}


def _pair(effect, seed):
    if seed not in _base:
        _base[seed] = G.generate((), seed=seed, duration_s=30.0, ratio=10.0)
    return _base[seed], G.generate((effect,), seed=seed, duration_s=30.0, ratio=10.0)


@pytest.mark.parametrize("effect", G.LIBRARY + G.OUTSIDE)
def test_each_effect_changes_the_noise_free_force(effect):
    # same seed: same motion, object and sensor; only the effect's own draws differ, and they come after those.
    # The effect must move the noise-free sensor output by a visible fraction of the noise (the weakest,
    # backlash, ≈ 1 σ RMS on these seeds and 30 s; the bug gave exactly 0)
    for seed in (5, 6):
        a, b = _pair(effect, seed)
        assert np.array_equal(a.x, b.x)
        d = a.meta["f_true"] - b.meta["f_true"]
        assert np.sqrt(np.mean(d * d)) > 0.1 * a.params["noise_N"], (effect, seed)


def test_contact_position_pins_the_object_off_its_rest():
    # pinned u in from rest, the object's spring is loaded when it is touched: the force steps up at contact
    a, b = _pair("contact_position", 7)
    u, k = b.params["effects"]["u"], b.params["k"]
    d = b.meta["f_true"] - a.meta["f_true"]
    assert d.max() > 0.3 * k * u
