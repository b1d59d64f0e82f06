"""Markers by folder and the test runs' recording folder (fixtures live in tests/helpers/).

tests/core/   the pure cores and files: no process, no network          (fast)
tests/sim/    lock-step runs of the whole system in virtual time          (fast to a few seconds each)
tests/nodes/  real ``teleop`` processes over real Zenoh                   (marker ``network``)
"""

import os
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

# MuJoCo fixes its GL platform when first imported, and any test module may import it first (tests/helpers/gen_mujoco.py
# at collection): offscreen EGL for all of them, unless the environment chose (`pytest tests/sim` alone aborted in
# the camera's set-up otherwise)
os.environ.setdefault("MUJOCO_GL", "egl")

# slave and master record every run by default (runs/<role>-<robot>-<time>): nodes that tests start without
# --record write under a temporary folder, never into the checkout's runs/
os.environ.setdefault("TELEOP_RUNS_DIR", tempfile.mkdtemp(prefix="teleop-test-runs-"))


def pytest_collection_modifyitems(config, items):
    for item in items:
        if Path(str(item.fspath)).resolve().is_relative_to(HERE / "nodes"):
            item.add_marker(pytest.mark.network)


@pytest.fixture(autouse=True)
def _term_registry_per_test(monkeypatch):
    """Terms a test registers (a user term, an ``--effects-file`` plug-in run in-process) stay in that test: the
    default library of the diagnosis is every registered term, so one left behind changed the candidates of other
    tests on the same pytest-xdist worker (``tests/core/test_terms.py``'s user term was found by a selection test)."""
    from common import terms

    monkeypatch.setattr(terms, "_FACTORIES", dict(terms._FACTORIES))


@pytest.fixture(scope="session")
def shared_demo(tmp_path_factory):
    """`teleop demo` at 1 s one way for 25 s and `teleop sim` on the same scenario, run once for the session: the
    demo test (tests/nodes/test_nodes.py) checks this run and the container tests (tests/nodes/test_compose.py)
    compare theirs with it. (out, robot, demo metrics, sim metrics)"""
    from common.app import scenario as scenario_mod
    from common.app.sim_cmd import simulate
    from tests.helpers.nodes import DEMO_DELAY_S, DEMO_DURATION_S, robot_id, run_demo

    out = tmp_path_factory.mktemp("shared-demo") / "demo"
    robot = robot_id("demo")
    m = run_demo(out, robot)
    sc = scenario_mod.load("paper", {"link.delay_s": DEMO_DELAY_S, "duration_s": DEMO_DURATION_S})
    return out, robot, m, simulate(sc, None, plots=False)


@pytest.fixture(scope="session")
def paper_full():
    """One lock-step run of the paper scenario as shipped (full correction, 120 s), ``(scenario, SimResult)``: its
    metrics and its raw logs are read by tests in tests/sim/test_sim.py and tests/sim/test_hostile_sim.py, so it
    is simulated once a session (~5 s). Read it, never modify it."""
    from common.app import scenario as scenario_mod
    from common.app.lockstep import run

    sc = scenario_mod.load("paper")
    return sc, run(sc)
