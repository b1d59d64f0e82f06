"""Live path of the diagnosis in lock-step simulation: add an effect to the running model."""
import pytest

from common.app import scenario
from common.app.sim_cmd import simulate


@pytest.mark.slow  # a 130 s paper-length run (~5 s): the error after the change needs a round trip and a window to settle
def test_adding_the_hidden_coulomb_term_while_running_makes_the_force_error_fall():
    sc = scenario.load("coulomb", {"duration_s": 130.0, "model_change.add_effects": ["coulomb"],
                                   "model_change.at_s": 55.0})
    m = simulate(sc, None, plots=False)
    c = m["model_change"]
    assert c["terms"] == ["mass", "damping", "stiffness", "coulomb"]
    assert c["force_rms_error_after_N"] < 0.5 * c["force_rms_error_before_N"]
    assert m["stats"]["final_model"] == c["terms"]
    assert m["params"]["coulomb"] == pytest.approx(sc.environment.coulomb_N, rel=0.1)


def test_an_unknown_effect_in_a_model_change_is_refused_by_the_scenario():
    with pytest.raises(scenario.ScenarioError, match="model_change.add_effects"):
        scenario.load("paper", {"model_change.add_effects": ["telekinesis"]})
