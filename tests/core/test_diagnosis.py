"""teleop diagnose: claims about finding where the model fails and which effect is missing.

The data come from ``tests/helpers/csvgen.py``, a generator written independently of
the simulator and of ``common.terms``: a mass-spring-damper block pushed by a
position-controlled tool, scripted presses at varied depths and speeds, 1 kHz,
1 µm encoder, σ = 0.05 N force noise, optionally with hidden effects.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import csvgen

from common.app import diagnose_cmd as CLI  # noqa: E402
from common import diagnosis as D  # noqa: E402
from common.diagnosis.engine import Engine  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
NOISE = 0.05

_cache: dict = {}


def record(hidden=(), seed=1, duration_s=40.0, **kw):
    key = (tuple(hidden), seed, duration_s, tuple(sorted(kw.items())) if kw else ())
    if key not in _cache:
        _cache[key] = csvgen.generate(list(hidden), seed=seed, duration_s=duration_s, **kw)
    return _cache[key]


def diagnosis(hidden=(), seed=1, add=(), model=D.T.BASE_TERMS, **kw):
    key = ("diag", tuple(hidden), seed, tuple(add), tuple(model))
    if key not in _cache:
        r = record(hidden, seed)
        p = D.prepare(r.t, r.x, r.f)
        _cache[key] = D.diagnose(p, model=model, add=add, **kw)
    return _cache[key]


def csv_file(tmp_path, hidden=(), seed=1, name="data.csv", **kw):
    path = tmp_path / name
    csvgen.write_csv(path, record(hidden, seed, **kw))
    return path


def run_cli(argv, capsys):
    rc = CLI.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


# ---------------------------------------------------------------------------
# the measurement side: contact, noise floor, derivatives


def test_contact_position_of_each_episode_is_found_from_the_force_step():
    r = record()
    p = D.prepare(r.t, r.x, r.f)
    assert len(p.episodes) == len(r.contact_positions_m)
    err = np.array([e.contact_position_m for e in p.episodes]) - np.array(r.contact_positions_m)
    assert np.max(np.abs(err)) < 60e-6, err          # the block's rest position drifts ±0.3 mm between presses
    assert np.median(np.abs(err)) < 15e-6


def test_noise_floor_is_the_force_std_in_free_motion_and_the_sensor_bias_is_tared():
    r = record()
    p = D.prepare(r.t, r.x, r.f)
    assert p.noise_floor_N == pytest.approx(NOISE, rel=0.08)
    assert p.f_offset_N == pytest.approx(r.truth.force_bias_N, abs=0.005)


def test_zero_phase_derivatives_do_not_lag_the_motion():
    dt = 1e-3
    t = np.arange(0, 4, dt)
    w = 2 * math.pi * 2.0
    x = np.round(0.005 * np.sin(w * t) / 1e-6) * 1e-6       # 1 µm encoder
    xs, xd, xdd = D.estimate_derivatives(x, dt)
    inner = slice(100, -100)
    v = 0.005 * w * np.cos(w * t)
    a = -0.005 * w * w * np.sin(w * t)
    assert np.max(np.abs(xd[inner] - v[inner])) < 0.01 * np.max(np.abs(v))
    assert np.max(np.abs(xdd[inner] - a[inner])) < 0.03 * np.max(np.abs(a))
    lag = np.argmax(np.correlate(xd[inner], v[inner], "full")) - (len(v[inner]) - 1)
    assert lag == 0


# ---------------------------------------------------------------------------
# which effect is missing


@pytest.mark.parametrize("effect", ["coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping"])
def test_hidden_effect_is_the_top_candidate_and_adding_it_leaves_only_noise(effect):
    dg = diagnosis([effect])
    top = dg.candidates[0]
    assert top.effect == effect, [(c.effect, round(c.rms_error_N, 4)) for c in dg.candidates]
    assert top.rms_error_N <= 0.5 * dg.fit.rms_error_N          # cuts the held-out error at least in half
    assert top.rms_error_N <= 1.5 * dg.noise_floor_N            # what is left is close to the noise floor
    assert top.plausible
    assert dg.recommendation == effect


def test_hidden_hunt_crossley_replaces_stiffness_and_damping_with_its_exponent_found():
    top = diagnosis(["hunt_crossley"]).candidates[0]
    assert sorted(top.replaces) == ["damping", "stiffness"]
    assert top.parameters["n"] == pytest.approx(1.5, abs=0.08)
    assert top.other_variant is not None and top.other_variant["variant"] == "added"
    assert top.other_variant["rms_error_N"] > top.rms_error_N


def test_hidden_coulomb_friction_is_found_with_its_size_and_unit():
    top = diagnosis(["coulomb"]).candidates[0]
    assert top.parameters["coulomb"] == pytest.approx(1.5, rel=0.05)
    assert top.units["coulomb"] == "N"
    assert "unloading" in top.evidence_text or "reversal" in top.evidence_text or "loading" in top.evidence_text


def test_no_hidden_effect_means_no_recommendation():
    dg = diagnosis([])
    assert dg.recommendation is None
    assert "no effect recommended" in dg.recommendation_text
    assert dg.fit.rms_error_N <= 1.2 * dg.noise_floor_N
    assert all(c.reduction < 0.10 for c in dg.candidates)


def test_two_hidden_effects_are_found_by_adding_the_top_candidate_then_the_next():
    both = {"coulomb", "cubic_stiffness"}
    first = diagnosis(sorted(both)).candidates[0].effect
    assert first in both
    dg2 = diagnosis(sorted(both), add=[first])
    second = dg2.candidates[0].effect
    assert {first, second} == both
    assert dg2.recommendation == second
    dg3 = diagnosis(sorted(both), add=[first, second])
    assert dg3.fit.rms_error_N <= 1.5 * dg3.noise_floor_N
    assert dg3.recommendation is None


def test_a_lagging_force_sensor_is_found_as_force_delay_with_its_lag():
    dg = diagnosis(["force_delay"])
    top = dg.candidates[0]
    assert top.effect == "force_delay"
    assert top.parameters["force_delay_s"] == pytest.approx(csvgen.HIDDEN_DEFAULTS["force_delay"]["d"], abs=0.002)
    assert top.rms_error_N <= 1.5 * dg.noise_floor_N


def test_under_a_delay_one_rest_position_stays_where_it_is():
    # a late force step is moved back by the tool's motion over d; one rest position is a place and is not: x_e is
    # x(t − d) − X on every contact sample (and on the searches' subset), whatever each contact's force step
    r = record(["displaced_rest"])
    p = D.prepare(r.t, r.x, r.f)
    e = Engine(p)
    xc = np.array([ep.contact_position_m for ep in p.episodes])
    X, d = 0.05, 0.012
    st = D.ModelState(list(D.T.BASE_TERMS), xc - X, d, (), X)
    xe, _, _ = e.state_arrays(st)
    assert np.allclose(xe, np.interp(e.t - d, p.t, p.x) - X, atol=1e-12)
    xs, _, _ = e.state_arrays(st, where=e.sub)
    assert np.allclose(xs, xe[e.sub], atol=1e-12)
    # the force steps (no rest position) still move by the motion over d at each onset
    t_on = np.array([ep.t_on_s for ep in p.episodes])
    moved = xc - np.interp(t_on, p.t, p.x) + np.interp(t_on - d, p.t, p.x)
    xe0, _, _ = e.state_arrays(D.ModelState(list(D.T.BASE_TERMS), 0.0, d))
    assert np.allclose(xe0, np.interp(e.t - d, p.t, p.x) - moved[e.ep_of], atol=1e-12)
    assert np.ptp(moved - xc) > 1e-4   # the tool moves at the onsets: the two differ here


def test_a_lagging_sensor_is_found_on_an_object_touched_away_from_its_rest_position():
    # one rest position for all contacts, and a sensor lag: the chain adds force_delay with its lag and leaves the
    # noise. When the rest position was moved with d like a force step, the delay found nothing (d ≈ 0.3 ms) and
    # the chain stopped at 1.5x the noise floor
    r = record(["displaced_rest", "force_delay"])
    p = D.prepare(r.t, r.x, r.f)
    add, dg = D.follow_recommendations(p)
    assert add == ["force_delay"]
    assert dg.fit.state.rest_position_m == pytest.approx(0.05, abs=2e-5)
    assert dg.fit.state.force_delay_s == pytest.approx(csvgen.HIDDEN_DEFAULTS["force_delay"]["d"], rel=0.05)
    assert dg.fit.rms_error_N <= 1.2 * dg.noise_floor_N


def test_look_alike_candidates_are_flagged_with_the_motion_that_separates_them():
    # with a cubic spring hidden, hunt_crossley at n = 3 explains the same force: the simpler one ranks first
    dg = diagnosis(["cubic_stiffness"])
    assert dg.candidates[0].effect == "cubic_stiffness"
    pairs = [w for w in dg.indistinguishable if {w.a, w.b} == {"cubic_stiffness", "hunt_crossley"}]
    assert pairs, dg.indistinguishable
    assert "separate" in pairs[0].advice and pairs[0].correlation > 0.9


def test_advice_for_velocity_look_alikes_is_to_vary_speed_at_fixed_depth():
    adv = D.advice("quadratic_damping", "hunt_crossley", {"v"}, {"x", "v"})
    assert adv.startswith("vary speed at fixed depth") and "quadratic_damping from hunt_crossley" in adv


def test_phases_cover_the_press_hold_release_cycle_and_findings_name_them():
    dg = diagnosis(["coulomb"])
    names = {s["name"] for s in dg.phase_summary}
    assert {"free_motion", "contact_onset", "loading", "hold", "unloading", "release", "velocity_reversal"} <= names
    assert any("x larger at" in f for f in dg.findings)
    assert dg.largest_spans and dg.largest_spans[0]["rms_error_N"] > 3 * NOISE


# ---------------------------------------------------------------------------
# the command line


def test_json_result_has_the_documented_schema(tmp_path, capsys):
    path = csv_file(tmp_path, ["coulomb"])
    rc, out, err = run_cli([path, "--json", "--no-report"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    assert r["model"] == ["mass", "damping", "stiffness"]
    for k in ("rms_error_N", "noise_floor_N"):
        assert isinstance(r[k], float)
    assert r["phases"] and set(r["phases"][0]) >= {"name", "t0", "t1", "rms_error_N"}
    assert {p["name"] for p in r["phases"]} <= set(D.PHASES)
    c = r["candidates"]
    assert c and set(c[0]) >= {"effect", "rms_error_N", "reduction", "parameters", "plausible"}
    assert c[0]["effect"] == "coulomb" and r["recommendation"] == "coulomb"
    assert c[0]["rms_error_N"] <= min(x["rms_error_N"] for x in c) * 1.05      # best first
    assert all(isinstance(x["plausible"], bool) for x in c)
    assert c[0]["reduction"] == pytest.approx(1 - c[0]["rms_error_N"] / r["rms_error_N"], abs=1e-9)


def test_add_refits_and_shows_the_error_falling_in_every_contact_phase(tmp_path, capsys):
    path = csv_file(tmp_path, ["coulomb"])
    rc, out, err = run_cli([path, "--add", "coulomb", "--no-report"], capsys)
    assert rc == 0, err
    assert "--add coulomb" in out and "before" in out and "after" in out
    rc, out, err = run_cli([path, "--add", "coulomb", "--no-report", "--json"], capsys)
    r = json.loads(out)
    assert r["model"] == ["mass", "damping", "stiffness", "coulomb"]
    (step,) = r["steps"]
    for name, before in step["before"]["phases"].items():
        if name != "free_motion":
            assert step["after"]["phases"][name] < before, name
    assert step["after"]["rms_error_N"] < 0.2 * step["before"]["rms_error_N"]
    assert "coulomb" not in {c["effect"] for c in r["candidates"]}      # the next candidates


def test_user_effects_file_registers_a_term_used_like_a_builtin(tmp_path, capsys):
    k_h = 300.0
    rec = csvgen.generate([], seed=4, duration_s=40.0,
                          extra_force=lambda xe, v, a: k_h * xe * np.tanh(v / 0.002))
    path = tmp_path / "hyst.csv"
    csvgen.write_csv(path, rec)
    fx = ROOT / "docs" / "examples" / "my_effect.py"
    rc, out, err = run_cli([path, "--effects-file", fx, "--json", "--no-report"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    top = r["candidates"][0]
    assert top["effect"] == "hysteretic_stiffness" and r["recommendation"] == "hysteretic_stiffness"
    assert top["parameters"]["k_h"] == pytest.approx(k_h, rel=0.1)
    rc, out, err = run_cli([path, "--effects-file", fx, "--add", "hysteretic_stiffness", "--json", "--no-report"],
                           capsys)
    r2 = json.loads(out)
    assert r2["model"][-1] == "hysteretic_stiffness" and r2["rms_error_N"] < 1.5 * r2["noise_floor_N"]
    rc, out, err = run_cli([path, "--effects-file", fx, "--model", "mass,damping,stiffness,hysteretic_stiffness",
                            "--json", "--no-report"], capsys)
    assert json.loads(out)["rms_error_N"] == pytest.approx(r2["rms_error_N"], rel=1e-6)


def test_model_option_starts_from_any_terms(tmp_path, capsys):
    path = csv_file(tmp_path, ["hunt_crossley"])
    rc, out, err = run_cli([path, "--model", "mass,hunt_crossley(n=1.5)", "--json", "--no-report"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    assert r["model"] == ["mass", "hunt_crossley"]
    assert r["rms_error_N"] < 1.5 * r["noise_floor_N"]
    assert "contact_shift_m" in r["parameters"]          # a soft contact: contact points from the loading curves


BAD = {
    "out of order": (lambda L: L[:5] + [L[6], L[5]] + L[7:], 6, "t"),
    "missing value": (lambda L: L[:8] + [",".join(L[8].split(",")[:1] + [""] + L[8].split(",")[2:])] + L[9:], 8, "x"),
    "non-numeric": (lambda L: L[:9] + [",".join(L[9].split(",")[:2] + ["abc"])] + L[10:], 9, "f"),
    "short row": (lambda L: L[:4] + [",".join(L[4].split(",")[:2])] + L[5:], 4, "f"),
    "nan cell": (lambda L: L[:3] + ["nan," + ",".join(L[3].split(",")[1:])] + L[4:], 3, "t"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_csv_is_refused_with_one_line_naming_the_row_and_column(tmp_path, capsys, case):
    edit, row, col = BAD[case]
    lines = ["t,x,f"] + [f"{i * 1e-3:.3f},{0.01:.6f},{0.0:.4f}" for i in range(50)]
    path = tmp_path / "bad.csv"
    path.write_text("\n".join([lines[0]] + edit(lines[1:])) + "\n")
    rc, out, err = run_cli([path, "--no-report"], capsys)
    assert rc == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert f"row {row + 1}" in err and f"column '{col}'" in err, err


def test_missing_column_is_refused_naming_the_column(tmp_path, capsys):
    path = tmp_path / "nof.csv"
    path.write_text("t,x,force\n0,0,0\n0.001,0,0\n")
    rc, out, err = run_cli([path], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "column 'f'" in err and "header" in err


def test_refusal_exit_status_is_2_from_the_command_line(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("t,x,f\n0.000,0,0\n0.002,0,0\n0.001,0,0\n")
    p = subprocess.run([sys.executable, "-m", "common.app.diagnose_cmd", str(path)], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "row 3" in p.stderr and "column 't'" in p.stderr


def test_teleop_cli_wires_diagnose_as_a_subcommand(tmp_path, capsys):
    cli = pytest.importorskip("common.app.cli")
    path = csv_file(tmp_path, ["coulomb"])
    rc = cli.main(["diagnose", str(path), "--json", "--no-report"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert json.loads(out)["recommendation"] == "coulomb"


def test_report_is_an_html_page_with_png_plots(tmp_path, capsys):
    path = csv_file(tmp_path, ["coulomb"])
    out_dir = tmp_path / "rep"
    rc, out, err = run_cli([path, "--out", out_dir, "--add", "coulomb"], capsys)
    assert rc == 0, err
    page = (out_dir / "index.html").read_text()
    for png in ("compare.png", "phases.png", "residuals.png", "candidates.png", "add.png"):
        assert (out_dir / png).stat().st_size > 5000 and png in page
    assert "Recommendation" in page


def test_default_report_goes_next_to_the_data(tmp_path, capsys):
    path = csv_file(tmp_path, [], name="slave.csv")
    rc, out, err = run_cli([path], capsys)
    assert rc == 0, err
    assert (tmp_path / "slave_diagnosis" / "index.html").exists()


def test_long_records_show_progress_on_stderr(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(CLI, "PROGRESS_ROWS", 1000)
    path = csv_file(tmp_path, [])
    rc, out, err = run_cli([path, "--json", "--no-report"], capsys)
    assert rc == 0
    assert "teleop diagnose:" in err and "done" in err
    json.loads(out)                      # stdout stays machine-readable


def test_mcap_recording_state_topic_is_read(tmp_path, capsys):
    recording = pytest.importorskip("common.shell.recording")
    r = record(["coulomb"])
    path = tmp_path / "run.mcap"
    with recording.Recorder(path, node="slave", clock="virtual") as rec:
        for i in range(len(r.t)):
            rec.write("teleop/r1/state", float(r.t[i]), {"x_s": float(r.x[i]), "f_s": float(r.f[i])})
    rc, out, err = run_cli([path, "--json", "--no-report"], capsys)
    assert rc == 0, err
    assert json.loads(out)["recommendation"] == "coulomb"


def test_an_object_touched_away_from_its_rest_position_gets_one_rest_position_in_the_fit_not_an_effect():
    # the contact geometry is part of every fit (issue 12): the model is fitted with one rest position for all
    # contacts, found where the block rests, and no effect is recommended for what is geometry
    dg = diagnosis(["displaced_rest"])
    assert dg.fit.state.rest_position_m == pytest.approx(0.05, abs=2e-5)   # the block's rest position
    assert dg.fit.rms_error_N <= 1.5 * dg.noise_floor_N
    assert dg.recommendation is None and dg.recommended_set == []
    assert any("one rest position" in n for n in dg.notes)
    assert all(c.effect != "contact_position" for c in dg.candidates)


def test_impact_spikes_at_contact_are_reported_and_left_out_of_the_fit():
    r = record(["impact"])
    p = D.prepare(r.t, r.x, r.f)
    assert len(p.spike_idx) == len(p.episodes)
    assert any("spikes" in n for n in p.notes)
    assert not np.isin(p.spike_idx, p.contact_idx).any()
    dg = D.diagnose(p)
    assert dg.fit.rms_error_N <= 1.2 * dg.noise_floor_N and dg.recommendation is None


@pytest.mark.slow  # a 60 s lock-step run, then the diagnosis (~5 s): like tests/sim/test_diagnosis_sim.py
def test_the_simulators_cubic_stiffness_scenario_is_diagnosed_as_cubic_stiffness(tmp_path, capsys):
    cli = pytest.importorskip("common.app.cli")
    pytest.importorskip("common.app.lockstep")
    out = tmp_path / "sim"
    rc = cli.main(["sim", "--scenario", "cubic_stiffness", "--duration", "60", "--delay", "1", "--out", str(out),
                   "--no-plots", "--quiet"])
    capsys.readouterr()
    assert rc == 0
    rc, text, err = run_cli([out / "slave.csv", "--json", "--no-report"], capsys)
    assert rc == 0, err
    assert json.loads(text)["recommendation"] == "cubic_stiffness"
