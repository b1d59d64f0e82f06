"""The console's live diagnosis recommends only what the console can apply (issue 12).

The console adds a recommended effect to the slave's model with ``next_terms``, which takes terms of
``common.terms`` only; ``contact_position`` and ``force_delay`` are not such terms, so the live diagnosis
must not offer them. Data: ``tests/helpers/csvgen.py`` with a block touched away from its rest position (the
offline diagnosis recommends ``contact_position`` there) and with a force sensor that lags.
"""

import pytest

from tests.helpers import csvgen  # noqa: E402

from common import terms as T  # noqa: E402
from master.console import next_terms  # noqa: E402
from master.live_diagnosis import diagnose_arrays  # noqa: E402


@pytest.mark.parametrize("hidden", ["displaced_rest", "force_delay"])
def test_live_recommendation_is_a_term_the_console_can_add(hidden):
    r = csvgen.generate([hidden], seed=1, duration_s=30.0)
    out = diagnose_arrays(r.t, r.x, r.f, list(T.BASE_TERMS))
    assert "error" not in out, out
    effects = {c["effect"] for c in out["candidates"]}
    assert not effects & {"contact_position", "force_delay"}, effects
    if out["recommendation"]:
        next_terms(list(T.BASE_TERMS), out["recommendation"])   # raises ValueError for anything it cannot add
