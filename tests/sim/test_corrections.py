"""The master's on-line corrections, checked by simulation (section 3 of the paper)."""
import pytest

from common.app import scenario
from common.app.sim_cmd import simulate


@pytest.fixture(scope="module")
def runs():
    out = {}
    for label, corr, sign in [("none", "none", -1.0), ("eq1", "geometric", -1.0), ("eq1_printed", "geometric", +1.0)]:
        # 15 s (was 25): free-motion tracking errors at 15 s are those at 25 s to 0.1 % (none 1.001 mm, eq1 0.028x
        # of none, printed sign 2.0x none and 71x eq1); the bounds below are 0.8 mm, 0.1x, 1.5x and 20x
        sc = scenario.load("quick", {"correction": corr, "duration_s": 15.0})
        out[label] = simulate(sc, None, eq1_sign=sign, plots=False)
    return out


def test_corrected_eq1_brings_the_virtual_arm_onto_the_slave_in_free_motion(runs):
    # the slave carries a 2 N load the master does not model: 1 mm tracking error
    assert runs["none"]["position_rms_error_free_m"] > 0.8e-3
    assert runs["eq1"]["position_rms_error_free_m"] < 0.1 * runs["none"]["position_rms_error_free_m"]


def test_eq1_with_the_printed_sign_doubles_the_error_instead(runs):
    printed = runs["eq1_printed"]["position_rms_error_free_m"]
    assert printed > 1.5 * runs["none"]["position_rms_error_free_m"]
    assert printed > 20 * runs["eq1"]["position_rms_error_free_m"]


def test_contact_step_moves_the_virtual_environment_to_the_slaves_contact_position():
    from common.app.lockstep import run
    sc = scenario.load("quick", {"correction": "geometric", "duration_s": 12.0})
    r = run(sc)
    rest = r.master["env_rest_m"]
    assert rest[0] == pytest.approx(sc.apriori.rest_position_m)
    assert rest[-1] == pytest.approx(sc.environment.rest_position_m, abs=1e-4)
