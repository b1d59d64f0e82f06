"""Valid-looking but hostile input: what the haptic safety layer changes in lock-step runs (issue 13, item 3)."""

from __future__ import annotations

import numpy as np


def test_item3_the_paper_runs_unchanged_the_layer_never_engages_in_full_mode(paper_full):
    _, r = paper_full  # the whole 120 s paper run (tests/conftest.py), shared with test_sim.py; was its first 40 s
    h = r.stats["haptic"]
    assert h["clamped"] == 0 and h["rate_limited"] == 0 and h["nonfinite"] == 0
    assert np.array_equal(r.master["f_reflected"], r.master["f_device"])
