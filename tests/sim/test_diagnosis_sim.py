"""Data with a hidden effect, made by `teleop sim --hidden EFFECT`, diagnosed without being told.

For each effect the simulator can hide: the top candidate is that effect, adding it cuts the
held-out error at least in half, and the remaining error is close to the noise floor. A run
with no hidden effect recommends nothing; two hidden effects are found one after the other.
"""
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import pytest

from common.app.cli import main as teleop
from tests.helpers import teleop_captured

# five paper-length simulations and the session's paper run (tests/conftest.py), each diagnosed: about a minute on
# an idle 2-core machine (make test runs it, make test-fast leaves it out). The commands run in this process
# (`teleop`'s own entry point, the same argv, exit status and stdout as from a shell), the simulations two at a
# time in worker processes (the same entry point): 17 commands, each ~0.65 s of process start-up as a process of
# its own; the command lines themselves, their exit status and one-line errors are tested as processes elsewhere
# (tests/sim/test_sim.py, tests/core/test_diagnosis.py::test_refusal_exit_status_is_2_from_the_command_line).
pytestmark = pytest.mark.slow

EFFECTS = ["coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping"]
HIDDEN = {**{e: [e] for e in EFFECTS}, "coulomb+cubic_stiffness": ["coulomb", "cubic_stiffness"]}


@pytest.fixture(scope="module")
def hidden_runs(tmp_path_factory):
    """``teleop sim --scenario paper --hidden ...`` for each entry of HIDDEN, all submitted at once to two worker
    processes (lock-step: deterministic, whatever runs beside it; two cores), in the order the tests read them:
    each test waits for its own run only and diagnoses it while the next ones are simulated.
    {name: (future of (status, stdout, stderr), slave.csv)}"""
    d = tmp_path_factory.mktemp("hidden")
    # spawn, not fork: this process may hold Zenoh's threads from the node tests
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        runs = {}
        for name, hidden in HIDDEN.items():
            argv = ["sim", "--out", str(d / name), "--no-plots", "--quiet", "--scenario", "paper"]
            runs[name] = (pool.submit(teleop_captured, argv + [a for h in hidden for a in ("--hidden", h)]),
                          d / name / "slave.csv")
        yield runs


def _sim(hidden_runs, name):
    future, csv = hidden_runs[name]
    rc, _out, err = future.result()
    assert rc == 0, err
    return csv


def _diagnose(capsys, csv, *args):
    rc = teleop(["diagnose", str(csv), "--json", "--no-report", "--quiet", *args])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


@pytest.mark.parametrize("effect", EFFECTS)
def test_diagnosis_finds_the_effect_the_simulator_hid(hidden_runs, capsys, effect):
    csv = _sim(hidden_runs, effect)
    d = _diagnose(capsys, csv)
    top = d["candidates"][0]
    assert top["effect"] == effect
    assert d["recommendation"] == effect
    assert top["reduction"] >= 0.5
    assert top["rms_error_N"] <= 1.3 * d["noise_floor_N"]
    added = _diagnose(capsys, csv, "--add", effect)
    assert added["rms_error_N"] <= 0.5 * d["rms_error_N"]


def test_no_hidden_effect_means_no_effect_recommended(tmp_path, capsys, paper_full):
    # `teleop sim --scenario paper` is the session's paper run (tests/conftest.py): written from it here, its
    # slave.csv is byte for byte the command's (checked when this was changed), one paper-length simulation less
    from common.app.sim_cmd import simulate

    sc, r = paper_full
    simulate(sc, tmp_path / "run", plots=False, result=r)
    d = _diagnose(capsys, tmp_path / "run" / "slave.csv")
    assert d["rms_error_N"] <= 1.2 * d["noise_floor_N"]
    assert not d["recommendation"]


def test_two_hidden_effects_are_found_one_after_the_other(hidden_runs, capsys):
    csv = _sim(hidden_runs, "coulomb+cubic_stiffness")
    first = _diagnose(capsys, csv)
    a = first["candidates"][0]["effect"]
    assert a in ("coulomb", "cubic_stiffness")
    second = _diagnose(capsys, csv, "--add", a)
    b = second["candidates"][0]["effect"]
    assert {a, b} == {"coulomb", "cubic_stiffness"}
    both = _diagnose(capsys, csv, "--add", a, "--add", b)
    assert both["rms_error_N"] <= 1.5 * both["noise_floor_N"]
