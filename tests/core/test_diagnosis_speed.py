"""The diagnosis's speed-ups compute the same numbers as the plain code they replace."""

from __future__ import annotations

import numpy as np

from common.diagnosis.engine import interp_many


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


def test_interp_many_lets_numpy_handle_infinite_values():
    xp = np.array([0.0, 1.0, 2.0, 3.0])
    fp = np.array([1.0, np.inf, np.inf, 2.0])
    x = np.array([-1.0, 0.5, 1.0, 1.5, 2.5, 3.0, 4.0])
    assert np.array_equal(interp_many(x, xp, [fp])[0], np.interp(x, xp, fp))
