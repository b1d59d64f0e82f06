"""slave.model_gate: at most one model change per interval, the newest waiting one wins (issue 13, item 10)."""

import math

import pytest

from slave.model_gate import ModelGate


def _m(i):
    return {"model_id": i, "terms": ["mass"]}


def test_the_first_change_goes_at_once_and_later_ones_wait_for_the_interval_newest_first():
    g = ModelGate(1.0)
    g.offer(0.0, _m(1))
    assert g.take(0.0)["model_id"] == 1
    g.applied(0.0)
    for k in range(2, 50):
        g.offer(0.02 * k, _m(k))
        assert g.take(0.02 * k + 0.001) is None
    g.offer(0.99, _m(3))  # older than the one waiting: ignored
    assert g.take(0.999) is None and g.waiting
    assert g.take(1.0)["model_id"] == 49 and not g.waiting
    assert g.superseded == 47 and g.deferred == 1


def test_a_refused_or_repeated_model_does_not_use_up_the_interval():
    g = ModelGate(1.0)
    g.offer(0.0, _m(1))
    assert g.take(0.0) is not None  # not applied (say the slave refused it): the next may go at once
    g.offer(0.1, _m(2))
    assert g.take(0.1)["model_id"] == 2


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_an_interval_that_is_not_finite_and_non_negative_is_refused(bad):
    with pytest.raises(ValueError):
        ModelGate(bad)
