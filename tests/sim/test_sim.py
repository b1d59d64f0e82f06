"""`teleop sim`: the paper's claims at 15 s one way, determinism, scenario checking."""
import json
import multiprocessing
import subprocess
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from common.app import scenario
from common.app.scenario import ScenarioError
from common.app.sim_cmd import simulate
from common.app.lockstep import run
from tests.helpers import TEELOP


def full_metrics(paper_full) -> dict:
    sc, r = paper_full
    return simulate(sc, None, plots=False, result=r)


@pytest.fixture(scope="module")
def paper(paper_full):  # paper_full: tests/conftest.py
    """The paper run beside three other correction modes, 120 s each: ~14 s of lock-step, so the tests that compare
    modes are marked slow (``make test`` runs them, ``make test-fast`` does not: issue 15 wants it ≤ 90 s); the
    claims on the full correction alone read ``paper_full``, which the fast set has anyway."""
    # the three lock-step runs (deterministic, whatever runs beside them) in two worker processes, the full one's
    # metrics here meanwhile; spawn, not fork: this process may hold Zenoh's threads from the node tests
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        runs = {c: pool.submit(simulate, scenario.load("paper", {"correction": c}), None, plots=False)
                for c in ("geometric", "none", "direct")}
        out = {"full": full_metrics(paper_full)}
        out.update({c: f.result() for c, f in runs.items()})
    return out


@pytest.mark.slow
def test_full_correction_beats_geometric_beats_none_at_15_s_delay(paper):
    e = {c: paper[c]["force_rms_error_N"] for c in paper}
    assert paper["full"]["delay_s"] == 15.0
    assert e["full"] < e["geometric"] < e["none"]


def test_full_correction_error_is_at_most_5_percent_of_the_peak_force(paper_full):
    m = full_metrics(paper_full)
    assert m["force_rms_error_N"] <= 0.05 * m["force_peak_N"]


@pytest.mark.slow
def test_the_virtual_model_beats_reflecting_the_delayed_measured_force(paper):
    assert paper["direct"]["force_rms_error_N"] > 10 * paper["full"]["force_rms_error_N"]


@pytest.mark.slow
def test_warm_up_is_reported_separately_and_is_the_same_window_for_every_mode(paper):
    ends = {paper[c]["warmup_end_t_cmd_s"] for c in ("full", "geometric", "none")}
    assert len(ends) == 1
    assert paper["full"]["force_rms_error_warmup_N"] > paper["full"]["force_rms_error_N"]


def test_sals_recovers_stiffness_within_2_and_damping_within_10_percent(paper_full):
    sc, r = paper_full
    truth = r.truth
    assert r.final_params_valid
    assert abs(r.final_params["stiffness"] / truth["stiffness"] - 1) < 0.02
    assert abs(r.final_params["damping"] / truth["damping"] - 1) < 0.10
    # and not just at the end: the median of the valid estimates the master received after warm-up
    est = np.array([m["theta"] for t, m in r.params_log if m["valid"] and t > 2 * sc.link.delay_s + 5])
    assert len(est) > 100
    med = np.median(est, axis=0)
    assert abs(med[2] / truth["stiffness"] - 1) < 0.02
    assert abs(med[1] / truth["damping"] - 1) < 0.10
    # mass is weakly excited (slow presses: m·ẍ is a few hundredths of a newton); only its order
    assert 0.1 < med[0] < 1.0


def test_same_seed_gives_identical_metrics():
    a = simulate(scenario.load("quick", {"duration_s": 15.0}), None, plots=False)
    b = simulate(scenario.load("quick", {"duration_s": 15.0}), None, plots=False)
    a.pop("sim_speed"); b.pop("sim_speed")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    c = simulate(scenario.load("quick", {"duration_s": 15.0, "seed": 2}), None, plots=False)
    c.pop("sim_speed")
    assert json.dumps(a, sort_keys=True) != json.dumps(c, sort_keys=True)


def test_sim_writes_metrics_csv_plots_and_an_html_page(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([str(TEELOP), "sim", "--scenario", "quick", "--duration", "12", "--out", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    for k in ("delay_s", "duration_s", "correction", "force_rms_error_N", "force_rms_error_warmup_N", "force_peak_N",
              "position_rms_error_m", "params", "truth", "sim_speed"):
        assert k in m
    s = np.genfromtxt(out / "slave.csv", delimiter=",", names=True)
    assert {"t", "x", "f"} <= set(s.dtype.names) and len(s) == 12000
    for f in ("fig5.png", "fig7.png", "index.html", "master.csv", "aligned.csv"):
        assert (out / f).stat().st_size > 0


@pytest.mark.parametrize("toml,key", [
    ('extends = "paper"\n[environment]\nmass_kg = -1.0\n', "environment.mass_kg"),
    ('extends = "paper"\n[link]\ndelay_s = -2.0\n', "link.delay_s"),
    ('extends = "paper"\n[link]\nbogus = 1\n', "link.bogus"),
    ('extends = "paper"\nduraton_s = 5\n', "duraton_s"),
    ('extends = "paper"\n[sals]\nwindow = "big"\n', "sals.window"),
])
def test_bad_scenario_is_refused_with_one_line_naming_the_key_and_status_2(tmp_path, toml, key):
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        scenario.load(str(f))
    p = subprocess.run([str(TEELOP), "sim", "--scenario", str(f), "--quiet"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0]


def test_every_shipped_scenario_loads_and_each_hidden_effect_has_one():
    names = scenario.available()
    for h in scenario.HIDDEN_EFFECTS:
        assert h in names
        assert scenario.load(h).environment.hidden == [h]
    for n in names:
        scenario.load(n)


def test_delay_override_reaches_30_s_and_the_link_holds_delay_times_rate():
    # 45 s: the link is full (30 s of commands in flight) from t = 30 s on, and the slave has made 2 contacts by
    # t = 45 s (1 is needed; 70 s gave 4): what is checked below holds with a contact to spare
    sc = scenario.load("paper", {"link.delay_s": 30.0, "duration_s": 45.0})
    r = run(sc)
    held = 30.0 * sc.link.cmd_rate_hz
    assert held <= r.stats["m2s"]["max_held"] <= held + 2     # it does reach 30 s in flight, and holds no more
    assert r.stats["m2s"]["delivered"] == r.stats["m2s"]["offered"] - r.stats["m2s"]["held"]
    assert r.stats["contact_episodes"] >= 1 and r.stats["sals_samples"] > 0
