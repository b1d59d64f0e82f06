"""A user's effect file is accepted by every command that builds a model, resolved in the composition root."""

from __future__ import annotations

import json
import subprocess

from tests.helpers import ROOT, TEELOP

EFFECT = ROOT / "docs" / "examples" / "my_effect.py"


def test_teleop_sim_adds_a_user_term_from_an_effects_file_to_the_running_model_and_sals_estimates_it(tmp_path):
    out = tmp_path / "sim"
    p = subprocess.run([str(TEELOP), "sim", "--scenario", "quick", "--duration", "12", "--effects-file", str(EFFECT),
                        "--add-effect", "hysteretic_stiffness", "--quiet", "--no-plots", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert "k_h" in m["params"] and m["stats"]["final_model"][-1] == "hysteretic_stiffness"
    assert abs(m["params"]["stiffness"] - 500.0) < 25.0  # the user term did not spoil the base model


def test_without_the_file_the_same_term_is_refused_in_one_line():
    p = subprocess.run([str(TEELOP), "sim", "--scenario", "quick", "--add-effect", "hysteretic_stiffness", "--quiet",
                        "--no-plots"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "unknown term 'hysteretic_stiffness'" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_slave_master_sim_and_diagnose_all_take_effects_file_and_refuse_a_missing_one_in_one_line(tmp_path):
    for cmd in (["slave"], ["master"], ["sim", "--quiet"], ["diagnose", str(tmp_path / "none.csv")]):
        p = subprocess.run([str(TEELOP), *cmd, "--effects-file", str(tmp_path / "missing.py")],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (cmd, p.stderr)
        assert p.stderr.strip().splitlines() == [p.stderr.strip()] and "missing.py: effects file not found" in p.stderr
