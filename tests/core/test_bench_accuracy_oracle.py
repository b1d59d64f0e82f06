"""bench/bench_diagnosis_accuracy.py --oracle: how a failed record is classed (docs/diagnosis.md reads these).

The classes are the benchmark's account of why the recommendation chain missed the true set; each rule is
checked on a record made up to sit just inside or outside it.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "bench" / "bench_diagnosis_accuracy.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_diagnosis_accuracy", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rec(exact=False, category="pair", base=5.0, truth=1.1, chain=2.0, nxt=None):
    return {"category": category, "project": {"exact": exact},
            "oracle": {"base_over_noise": base, "truth_over_noise": truth, "chain_over_noise": chain,
                       "truth_next": nxt}}


@pytest.mark.parametrize("kw, want", [
    ({"exact": True}, None),                                     # right: not a failure
    ({"category": "none"}, None),                                # effect-free records are scored elsewhere
    ({"category": "outside"}, None),
    ({"base": 1.15}, "hidden"),                                  # the base model is within the noise already
    ({"base": 1.16, "truth": 1.1, "chain": 2.0}, "selection"),
    ({"base": 3.0, "truth": 2.2, "chain": 3.0}, "beyond"),       # the truth leaves > 1.5x and cuts < 30 %
    ({"base": 3.0, "truth": 2.0, "chain": 3.0}, "selection"),    # the truth cuts 33 %: not beyond
    ({"base": 5.0, "truth": 1.1, "chain": 1.0, "nxt": "preload"}, "not a stop"),
    ({"base": 5.0, "truth": 1.2, "chain": 1.26}, "equivalent"),  # the chain within 1.05x the truth's error
    ({"base": 5.0, "truth": 1.2, "chain": 1.27}, "selection"),
    ({"truth": None}, "error"),
])
def test_a_failed_record_is_classed_by_what_its_data_allow(bench, kw, want):
    assert bench.oracle_class(_rec(**kw)) == want


def test_the_lines_count_every_library_case_once(bench):
    rows = [dict(_rec(exact=True), i=0, generator="sim"), dict(_rec(base=1.0), i=1, generator="sim"),
            dict(_rec(category="triple", chain=1.1), i=2, generator="impact"),
            dict(_rec(category="none"), i=3, generator="impact")]
    lines = bench.oracle_lines(rows)
    assert "  oracle, all (n=3): exact 1, equivalent 1, hidden 1" in lines
    assert "  oracle, sim (n=2): exact 1, hidden 1" in lines
