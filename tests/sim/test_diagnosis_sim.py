"""Data with a hidden effect, made by `teleop sim --hidden EFFECT`, diagnosed without being told.

For each effect the simulator can hide: the top candidate is that effect, adding it cuts the
held-out error at least in half, and the remaining error is close to the noise floor. A run
with no hidden effect recommends nothing; two hidden effects are found one after the other.
"""
import json
import subprocess

import pytest

from tests.helpers import TEELOP

# six paper-length simulations, each diagnosed: about a minute on an idle 2-core machine (make test runs it,
# make test-fast leaves it out)
pytestmark = pytest.mark.slow


def _sim(tmp_path, *args):
    out = tmp_path / "run"
    p = subprocess.run([str(TEELOP), "sim", "--out", str(out), "--no-plots", "--quiet", *args],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return out / "slave.csv"


def _diagnose(csv, *args):
    p = subprocess.run([str(TEELOP), "diagnose", str(csv), "--json", "--no-report", "--quiet", *args],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


@pytest.mark.parametrize("effect", ["coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping"])
def test_diagnosis_finds_the_effect_the_simulator_hid(tmp_path, effect):
    csv = _sim(tmp_path, "--scenario", "paper", "--hidden", effect)
    d = _diagnose(csv)
    top = d["candidates"][0]
    assert top["effect"] == effect
    assert d["recommendation"] == effect
    assert top["reduction"] >= 0.5
    assert top["rms_error_N"] <= 1.3 * d["noise_floor_N"]
    added = _diagnose(csv, "--add", effect)
    assert added["rms_error_N"] <= 0.5 * d["rms_error_N"]


def test_no_hidden_effect_means_no_effect_recommended(tmp_path):
    d = _diagnose(_sim(tmp_path, "--scenario", "paper"))
    assert d["rms_error_N"] <= 1.2 * d["noise_floor_N"]
    assert not d["recommendation"]


def test_two_hidden_effects_are_found_one_after_the_other(tmp_path):
    csv = _sim(tmp_path, "--scenario", "paper", "--hidden", "coulomb", "--hidden", "cubic_stiffness")
    first = _diagnose(csv)
    a = first["candidates"][0]["effect"]
    assert a in ("coulomb", "cubic_stiffness")
    second = _diagnose(csv, "--add", a)
    b = second["candidates"][0]["effect"]
    assert {a, b} == {"coulomb", "cubic_stiffness"}
    both = _diagnose(csv, "--add", a, "--add", b)
    assert both["rms_error_N"] <= 1.5 * both["noise_floor_N"]
