"""A force_delay within 2 samples is the force sensor's own low-pass lag, not an effect to recommend.

tests/helpers/gen_holdout.py passes the force through a 2nd-order Butterworth low-pass (here 416 Hz: 0.54 ms of
group delay, √2/(2π f_c)). On this record (coulomb + preload, no delay injected) the chain used to end on
coulomb + preload + force_delay(d ≈ 1 ms).
"""

from __future__ import annotations

import pytest

from common import diagnosis as D
from common.diagnosis import effects as E
from tests.helpers import gen_holdout


@pytest.fixture(scope="module")
def prep():
    r = gen_holdout.generate(("coulomb", "preload"), seed=1 * 1_000_003 + 33)
    assert 0.4e-3 < 2 ** 0.5 / (2 * 3.14159 * r.params["f_corner_Hz"]) < 0.7e-3
    return D.prepare(r.t, r.x, r.f)


def _delay(dg):
    return next(c for c in dg.candidates if c.effect == "force_delay")


def test_the_sensor_s_own_lag_is_not_recommended(prep):
    dg = D.diagnose(prep, add=["coulomb", "preload"])
    c = _delay(dg)
    assert 0.0 <= c.parameters["force_delay_s"] < 2 * prep.dt_s
    assert not c.significant and any("sensor's own low-pass lag" in n for n in c.notes)
    assert dg.recommendation != "force_delay"


def test_without_the_rule_the_lag_passes_for_a_delay(prep, monkeypatch):
    # the same candidate without the rule: consistent over the folds, so it was the rule that stopped it
    monkeypatch.setattr(E, "SENSOR_LAG_SAMPLES", 0)
    c = _delay(D.diagnose(prep, add=["coulomb", "preload"]))
    assert c.significant and c.parameters["force_delay_s"] < 2 * prep.dt_s


def test_the_rule_is_two_samples_and_never_more_than_2_ms():
    # at 1 kHz: two samples; on a record decimated to 100 Hz (an MCAP's state topic) a 15 ms lag is a real delay,
    # which two samples (20 ms) would have hidden
    assert E.is_sensor_lag(1.5e-3, 1e-3) and not E.is_sensor_lag(2.5e-3, 1e-3)
    assert E.is_sensor_lag(0.5e-3, 0.5e-3) and not E.is_sensor_lag(1.2e-3, 0.5e-3)
    assert E.is_sensor_lag(1e-3, 1e-2) and not E.is_sensor_lag(15e-3, 1e-2) and not E.is_sensor_lag(3e-3, 1e-2)
    assert not E.is_sensor_lag(-0.5e-3, 1e-3)  # the position lagging the force is said otherwise
