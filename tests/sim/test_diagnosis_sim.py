"""Data with a hidden effect, made by `teleop sim --hidden EFFECT`, diagnosed without being told.

For each effect the simulator can hide: the top candidate is that effect, adding it cuts the
held-out error at least in half, and the remaining error is close to the noise floor. A run
with no hidden effect recommends nothing; two hidden effects are found one after the other.
"""
import json

import pytest

from common.app.cli import main as teleop

# six paper-length simulations, each diagnosed: about a minute on an idle 2-core machine (make test runs it,
# make test-fast leaves it out). The commands run in this process (`teleop`'s own entry point, the same argv, exit
# status and stdout as from a shell): 18 commands, each ~0.65 s of process start-up as a process of its own; the
# command lines themselves, their exit status and one-line errors are tested as processes elsewhere
# (tests/sim/test_sim.py, tests/core/test_diagnosis.py::test_refusal_exit_status_is_2_from_the_command_line).
pytestmark = pytest.mark.slow


def _sim(tmp_path, capsys, *args):
    out = tmp_path / "run"
    rc = teleop(["sim", "--out", str(out), "--no-plots", "--quiet", *args])
    err = capsys.readouterr().err
    assert rc == 0, err
    return out / "slave.csv"


def _diagnose(capsys, csv, *args):
    rc = teleop(["diagnose", str(csv), "--json", "--no-report", "--quiet", *args])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


@pytest.mark.parametrize("effect", ["coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping"])
def test_diagnosis_finds_the_effect_the_simulator_hid(tmp_path, capsys, effect):
    csv = _sim(tmp_path, capsys, "--scenario", "paper", "--hidden", effect)
    d = _diagnose(capsys, csv)
    top = d["candidates"][0]
    assert top["effect"] == effect
    assert d["recommendation"] == effect
    assert top["reduction"] >= 0.5
    assert top["rms_error_N"] <= 1.3 * d["noise_floor_N"]
    added = _diagnose(capsys, csv, "--add", effect)
    assert added["rms_error_N"] <= 0.5 * d["rms_error_N"]


def test_no_hidden_effect_means_no_effect_recommended(tmp_path, capsys):
    d = _diagnose(capsys, _sim(tmp_path, capsys, "--scenario", "paper"))
    assert d["rms_error_N"] <= 1.2 * d["noise_floor_N"]
    assert not d["recommendation"]


def test_two_hidden_effects_are_found_one_after_the_other(tmp_path, capsys):
    csv = _sim(tmp_path, capsys, "--scenario", "paper", "--hidden", "coulomb", "--hidden", "cubic_stiffness")
    first = _diagnose(capsys, csv)
    a = first["candidates"][0]["effect"]
    assert a in ("coulomb", "cubic_stiffness")
    second = _diagnose(capsys, csv, "--add", a)
    b = second["candidates"][0]["effect"]
    assert {a, b} == {"coulomb", "cubic_stiffness"}
    both = _diagnose(capsys, csv, "--add", a, "--add", b)
    assert both["rms_error_N"] <= 1.5 * both["noise_floor_N"]
