"""Valid-looking but hostile input, in the plain cores and the command-line tools (issue 13).

Each test names the finding of issue 13 it covers (docs/reliability.md has the
table). Messages here pass :func:`common.wire.decode` — they are well formed —
and carry hostile content; the node-level versions over real Zenoh are in
``tests/nodes/test_hostile.py``.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from common import terms, wire
from common.app import build
from common.app import scenario as scenario_mod
from common.app.scenario import ScenarioError
from tests.helpers.nodes import ROOT

SEQ_MAX = 2**63 - 1


def _master(correction="full", **overrides):
    sc = scenario_mod.load("paper", {"correction": correction, **overrides})
    master, _op = build.master_from(sc)
    return sc, build.slave_from(sc), master


def _state(seq, t, **kw):
    msg = dict(seq=seq, t=t, x_s=0.0, xd_s=0.0, f_s=0.0, motor_N=0.0, cmd_seq=-1, cmd_age_s=0.0, in_contact=False,
               contact_position_m=None, watchdog="idle", limits=0)
    msg.update(kw)
    return wire.decode(wire.encode("state", **msg), "state")


def _params(terms_, theta, model_id=0, valid=True):
    n = len(theta)
    return wire.decode(wire.encode("params", seq=0, t=0.0, model_id=model_id, terms=terms_, theta=theta,
                                   stderr=[0.0] * n, valid=valid, reason="ok", cond=1.0, n_samples=100, window=100,
                                   identified=[True] * n), "params")


def _run_master(master, t0, n, x=0.05, dt=0.001):
    """n periods with the handle held at x; returns the largest |force| sent to the device."""
    peak = 0.0
    for i in range(n):
        f, _ = master.step(t0 + i * dt, x, 0.0)
        assert math.isfinite(f)
        peak = max(peak, abs(f))
    return peak


# ---------------------------------------------------------------------------------------------------------------
# item 1 and 8: term specs -- one parser (common/terms.py) for slave, master, console and diagnose

@pytest.mark.parametrize("spec", ["coulomb(v_s=nan)", "coulomb(v_s=inf)", "stribeck(v_s=1e-300)",
                                  "stribeck(v_c=1e-300)", "stribeck(v_s=1e300)",
                                  "coulomb(v_s=0.002" + "0" * 60 + "1)", "mass" + " " * 70])
def test_item1_8_a_hostile_term_spec_is_refused_with_one_line_by_the_one_parser(spec):
    with pytest.raises(ValueError) as e:
        terms.parse_spec(spec)
    assert "\n" not in str(e.value)


def test_item1_8_the_spec_length_limit_is_what_the_wire_carries():
    assert terms.MAX_SPEC_LEN == wire.MAX_TERM_LEN
    ok = "coulomb(v_s=0.002)"
    assert terms.parse_spec(ok).name == "coulomb"


def test_item1_a_slave_core_refuses_a_hostile_model_keeps_its_model_and_takes_the_next_good_one():
    from slave.hal import SensorReading
    from slave.servo import SlaveController, SlaveParams

    s = SlaveController(SlaveParams(), 0.001)
    for mid, spec in enumerate(["stribeck(v_s=1e-300)", "coulomb(v_s=nan)"], start=1):
        assert not s.on_model(0.1 * mid, {"model_id": mid, "terms": ["mass", "damping", "stiffness", spec]})
        assert s.model.specs == ["mass", "damping", "stiffness"] and "refused" in s.model_error
    assert [w.fault for w in s.drain_refusals()] == ["bad_term"] * 2  # counted by the node, by fault
    for i in range(50):  # SALS runs on the kept model: nothing raises
        s.step(1.0 + i * 0.001, SensorReading(1.0 + i * 0.001, 0.06, 5.0))
    assert s.on_model(2.0, {"model_id": 3, "terms": ["mass", "damping", "stiffness", "coulomb"]})
    assert s.model.specs[-1] == "coulomb"


def test_item8_a_model_change_that_could_not_go_on_the_wire_is_refused_before_it_is_published():
    _sc, _slave, master = _master()
    for bad in (["mass", "coulomb(v_s=0.002" + "0" * 60 + "1)"], ["mass"] * 2, ["stribeck(v_s=1e-300)"]):
        with pytest.raises(ValueError):
            master.change_model(bad)
    assert master.model_id == 0
    fields = master.change_model(["mass", "damping", "stiffness", "coulomb"])
    wire.encode("model", seq=0, t=0.0, **fields)  # what the loop does next: must not raise


# ---------------------------------------------------------------------------------------------------------------
# item 2: params -- the terms asked for, one finite plausible value each, never a raise in the loop

@pytest.mark.parametrize("terms_,theta", [
    (["mass", "damping", "stiffness", "bogus_term"], [0.4, 5.0, 500.0, 1.0]),      # unknown term
    (["mass", "mass", "stiffness"], [0.4, 0.4, 500.0]),                            # repeated term
    (["mass", "damping", "stiffness", "stribeck(v_s=1e-300)"], [0.4, 5.0, 500.0, 1.0]),
    (["mass", "damping", "stiffness"], [0.4, 5.0, 500.0, 7.0]),                    # one value too many
    (["mass", "damping", "stiffness"], [-0.4, 5.0, 500.0]),                        # negative mass
    (["mass", "damping", "stiffness"], [0.4, 5.0, 1e7]),                           # 1e7 N/m: 71 N in the issue
])
def test_item2_a_hostile_params_message_is_refused_counted_and_the_next_good_one_is_used(terms_, theta):
    _sc, _slave, master = _master()
    _run_master(master, 0.0, 10)
    master.on_params(0.01, _params(terms_, theta))  # raised inside the 1 kHz loop before
    (ch, why), = master.drain_refusals()
    assert ch == "params" and why.fault in ("implausible", "seq_jump", "model_mismatch", "bad_term")
    assert master.vm.params_updates == 0 and master.vm.env_theta == [0.2, 10.0, 300.0]
    master.on_params(0.02, _params(["mass", "damping", "stiffness"], [0.4, 5.0, 500.0]))
    assert master.vm.params_updates == 1 and master.vm.env_theta == [0.4, 5.0, 500.0]
    assert _run_master(master, 0.02, 100) <= 12.0


def test_item2_params_must_be_of_the_model_the_master_asked_for():
    _sc, _slave, master = _master()
    master.change_model(["mass", "damping", "stiffness", "coulomb"])
    master.on_params(0.0, _params(["mass", "damping", "stiffness"], [0.4, 5.0, 500.0], model_id=1))
    assert master.drain_refusals()[0][1].fault == "model_mismatch"
    master.on_params(0.0, _params(["mass", "damping", "stiffness", "coulomb"], [0.4, 5.0, 500.0, 0.8], model_id=1))
    assert master.vm.params_updates == 1


# ---------------------------------------------------------------------------------------------------------------
# item 3: the haptic safety layer, in every correction mode

def test_item3_the_haptic_layer_limits_force_and_rate_and_turns_nan_into_zero_with_a_flag():
    from master.haptic_limit import HapticLimit

    h = HapticLimit(max_force_N=10.0, max_rate_N_s=1000.0, dt_s=0.001)
    out = [h.step(i * 0.001, 200.0) for i in range(30)]
    assert out[0] == pytest.approx(1.0) and max(out) == 10.0 and h.clamped == 30
    assert all(b - a <= 1.0 + 1e-12 for a, b in zip(out, out[1:]))
    f = [h.step(0.03 + i * 0.001, math.nan) for i in range(20)]
    assert h.flag and h.nonfinite == 20 and f[-1] == 0.0 and all(math.isfinite(v) for v in f)
    assert h.step(0.06, math.inf) == 0.0
    assert h.step(0.061, 3.0) == pytest.approx(1.0) and h.flag == ""
    with pytest.raises(ValueError):
        HapticLimit(max_force_N=math.nan)


@pytest.mark.parametrize("correction", ["none", "geometric", "full", "direct"])
def test_item3_a_hostile_state_never_pushes_the_hand_beyond_the_limit_in_any_mode(correction):
    sc, _slave, master = _master(correction)
    lim = sc.master.max_feedback_force_N
    _run_master(master, 0.0, 100, x=0.055)
    t = 0.1
    # a contact position half a metre off (200.7 N before), and a measured force of 1e300 (direct mode)
    master.on_state(t, _state(0, t, contact_position_m=-0.5, f_s=1e300))
    master.on_state(t, _state(1, t, f_s=1e300))
    peak = _run_master(master, t, 500, x=0.055)
    assert peak <= lim
    assert master.vm.env_rest_m != -0.5  # the implausible contact position was refused, not applied
    if correction == "direct":
        assert master.reflected_N == 1e300 and master.device_N == lim and master.haptic.clamped > 0


def test_item3_a_nan_force_gives_zero_on_the_device_and_the_status_flag():
    _sc, _slave, master = _master("full")
    _run_master(master, 0.0, 10)
    master.vm.physics.theta = [math.nan] * 3  # a virtual model blown up, whatever the cause
    master.vm.physics.in_contact = True
    peak = _run_master(master, 0.01, 50, x=0.07)
    assert master.device_N == 0.0 and "NOT FINITE" in master.safety_flag() and peak <= 12.0


# ---------------------------------------------------------------------------------------------------------------
# item 5: one extreme number must not disable a function for good

def test_item5_cmd_seq_of_2_63_minus_1_is_refused_and_the_next_command_is_applied():
    from slave.hal import SensorReading
    from slave.servo import SlaveController, SlaveParams

    s = SlaveController(SlaveParams(), 0.001)
    for k in range(10):
        assert s.on_command(k * 0.01, {"seq": k, "t": k * 0.01, "x_m": 0.01, "xd_m": 0.0})
    assert not s.on_command(0.095, {"seq": SEQ_MAX, "t": 0.095, "x_m": 0.1, "xd_m": 0.0})
    assert not s.on_command(0.096, {"seq": SEQ_MAX, "t": -1e300, "x_m": 0.1, "xd_m": 0.0})  # also late
    assert [w.fault for w in s.drain_refusals()] == ["seq_jump"] * 2
    assert s.on_command(0.1, {"seq": 10, "t": 0.1, "x_m": 0.01, "xd_m": 0.0})
    s.step(0.1, SensorReading(0.1, 0.01, 0.0))
    assert s.applied_seq == 10 and s.watchdog == "ok"
    # a real gap (commands lost in a 5 s cut at 100 Hz) is accepted
    assert s.on_command(5.1, {"seq": 510, "t": 5.1, "x_m": 0.01, "xd_m": 0.0})


def test_item5_model_id_of_2_63_minus_1_is_refused_and_a_new_master_numbers_again():
    from slave.servo import SlaveController, SlaveParams

    s = SlaveController(SlaveParams(), 0.001)
    assert not s.on_model(1.0, {"model_id": SEQ_MAX, "terms": ["mass", "damping", "stiffness"]})
    assert s.drain_refusals()[0].fault == "seq_jump" and s.model_id == 0
    assert s.on_model(2.0, {"model_id": 1, "terms": ["mass", "damping", "stiffness", "coulomb"]})
    assert s.on_model(3.0, {"model_id": 2, "terms": ["mass", "damping", "stiffness"]})
    s.reset_commands()  # the master's token came back: a restarted master numbers its models from 1
    assert s.on_model(4.0, {"model_id": 1, "terms": ["mass", "damping", "stiffness", "coulomb"]})
    assert s.model_id == 1


def test_item5_a_maximal_state_seq_is_refused_and_later_states_are_still_taken():
    _sc, _slave, master = _master()
    for k in range(5):
        master.on_state(k * 0.01, _state(k, k * 0.01))
    master.on_state(0.05, _state(SEQ_MAX, 0.05))
    assert master.link.refused_states == 1 and master.drain_refusals()[0][1].fault == "seq_jump"
    master.on_state(0.06, _state(5, 0.06))
    assert master.link.states == 6


def test_item5_a_state_answer_in_the_masters_future_is_refused():
    _sc, _slave, master = _master()
    for i in range(20):
        master.step(i * 0.001, 0.0, 0.0)
    master.on_state(0.02, _state(0, 0.02, cmd_seq=0, cmd_age_s=1e300, watchdog="ok"))
    assert master.link.refused_states == 1 and master.last_answer_t is None


def test_item5_a_state_answering_the_newest_command_cannot_empty_the_table_of_commands_sent():
    _sc, _slave, master = _master()
    for i in range(30_000):  # 30 s of commands at 100 Hz
        master.step(i * 0.001, 0.0, 0.0)
    for k in range(5):  # the slave answers commands 20 s old (a 10 s one-way link)
        master.on_state(30.0 + k * 0.01, _state(k, 30.0 + k * 0.01, cmd_seq=1000 + k, watchdog="ok"))
    assert master.link.rtt_s is not None and master.link.refused_states == 0
    # a hostile state answering the newest command, one answering a command not sent yet; the legitimate go on
    master.on_state(30.05, _state(5, 30.05, cmd_seq=master.seq, watchdog="ok"))
    master.on_state(30.06, _state(6, 30.06, cmd_seq=master.seq + 1000, watchdog="ok"))
    assert master.link.refused_states == 1 and master.link.foreign_answers == 1  # state used, its answer not
    master.on_state(30.07, _state(7, 30.07, cmd_seq=1006, watchdog="ok"))
    assert master.last_answer_t == pytest.approx(10.06)  # still in the table: nothing was trimmed
    # a slave that held through a 10 s cut of the commands then answers a command 1 100 newer: accepted
    for i in range(30_000, 40_000):
        master.step(i * 0.001, 0.0, 0.0)
    master.on_state(40.0, _state(8, 40.0, cmd_seq=2106, watchdog="ok"))
    assert master.link.refused_states == 1 and master.last_answer_t == pytest.approx(21.06)


def _jpeg():
    import cv2

    ok, buf = cv2.imencode(".jpg", np.zeros((480, 640, 3), np.uint8))
    return buf.tobytes()


def test_item5_a_frame_captured_at_1e300_is_refused_and_later_frames_are_taken():
    from master.vision import FrameIntake

    fi = FrameIntake()
    jpeg = _jpeg()
    assert fi.offer(jpeg, 10.0, slave_now_s=10.0) is not None
    assert fi.offer(jpeg, 1e300, slave_now_s=10.1) is None
    assert fi.offer(jpeg, 10.2, slave_now_s=10.2) is not None
    # without a slave time yet, a hostile time is taken, but the first state puts the order right
    fi2 = FrameIntake()
    assert fi2.offer(jpeg, 1e300) is not None
    assert fi2.offer(jpeg, 5.0, slave_now_s=5.0) is not None and fi2.clock_resets == 1


def test_item6_after_a_slave_restart_frames_are_taken_as_soon_as_its_first_state_arrives():
    from master.vision import FrameIntake

    fi = FrameIntake()
    jpeg = _jpeg()
    for i in range(170):  # the old slave ran 17 s at 10 fps
        assert fi.offer(jpeg, i * 0.1, slave_now_s=i * 0.1) is not None
    ok_before = fi.frames_ok
    # the new slave's clock starts at 0; its first state arrives with its first frames
    got = [fi.offer(jpeg, 0.1 + i * 0.1, slave_now_s=0.1 + i * 0.1) is not None for i in range(20)]
    assert all(got) and fi.frames_ok == ok_before + 20 and fi.clock_resets == 1


# ---------------------------------------------------------------------------------------------------------------
# item 12: teleop diagnose on hostile files -- the one-line refusal, exit 2, bounded memory

def _csv(t=None, x=None, f=None, n=3000):
    t0 = np.arange(n) * 0.001
    t = t0 if t is None else t
    x = 0.05 + 0.01 * np.sin(2 * np.pi * t0) if x is None else x
    f = np.where(x > 0.05, 500 * (x - 0.05), 0.0) if f is None else f
    return "t,x,f\n" + "".join(f"{float(a)!r},{float(b)!r},{float(c)!r}\n" for a, b, c in zip(t, x, f))


def _diagnose(path, *extra):
    code = ("import resource, sys\nfrom common.app.cli import main\ntry:\n    rc = main(sys.argv[1:])\nfinally:\n"
            "    print('MAXRSS_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\nsys.exit(rc)")
    cmd = [sys.executable, "-c", code,
           "diagnose", str(path), "--no-report", *extra]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    err = [ln for ln in p.stderr.splitlines() if not ln.startswith("MAXRSS_KB")]
    rss = int(next((ln for ln in p.stderr.splitlines() if ln.startswith("MAXRSS_KB")), "x 0").split()[1])
    return p.returncode, err, p.stdout, rss


@pytest.mark.parametrize("kind", ["binary", "field_over_128k", "bad_utf8_after_line_1", "huge_t", "huge_x",
                                  "huge_f", "contact_position_inf"])
def test_item12_every_hostile_diagnose_input_ends_with_the_one_line_refusal(tmp_path, kind):
    t0 = np.arange(3000) * 0.001
    x0 = 0.05 + 0.01 * np.sin(2 * np.pi * t0)
    base = _csv()
    lines = base.split("\n")
    extra = []
    if kind == "binary":  # good rows, then junk: the refusal names where the junk starts
        data = "\n".join(lines[:101]).encode() + b"\n" + bytes(range(256)) * 40
    elif kind == "field_over_128k":
        lines[100] = "0.0999," + "9" * 140_000 + ",1"
        data = "\n".join(lines).encode()
    elif kind == "bad_utf8_after_line_1":
        data = base.encode() + b"3.0,\xff\xfe,0\n"
    elif kind == "huge_t":
        data = _csv(t=t0 * 1e300).encode()
    elif kind == "huge_x":
        data = _csv(x=x0 * 1e200).encode()
    elif kind == "huge_f":
        data = _csv(f=np.where(x0 > 0.05, 1e300, 0.0)).encode()
    else:
        data = base.encode()
        extra = ["--contact-position=-inf"]
    p = tmp_path / "hostile.csv"
    p.write_bytes(data)
    rc, err, out, _ = _diagnose(p, *extra)
    assert rc == 2 and len(err) == 1 and err[0].startswith("teleop diagnose: error:"), (rc, err[-3:])
    assert "nan" not in out.lower()
    if kind == "binary":
        assert "line 102" in err[0], err[0]


def test_item12_a_line_of_256_mib_is_refused_in_bounded_memory(tmp_path):
    p = tmp_path / "long.csv"
    with open(p, "wb") as fh:
        fh.write(b"t,x,f\n0,0.05,0\n0.001,")
        chunk = b"9" * (1 << 20)
        for _ in range(256):
            fh.write(chunk)
        fh.write(b",0\n")
    rc, err, _out, rss_kb = _diagnose(p)
    assert rc == 2 and len(err) == 1 and "longer than" in err[0]
    assert rss_kb < 400 * 1024, f"peak RSS {rss_kb / 1024:.0f} MiB for a 256 MiB line"  # interpreter + numpy ~100 MiB


# ---------------------------------------------------------------------------------------------------------------
# item 13: hostile scenario values -> ScenarioError (the CLI's one line, exit 2), never a traceback or a crash

@pytest.mark.parametrize("key,value", [
    ("arm.damping_Ns_m", 1e12), ("servo.velocity_filter_hz", 1e12), ("contact.tare_tau_s", 0.0),
    ("sals.window", 10**12), ("sals.filter_hz", 1e12), ("sals.cond_limit", -1.0), ("sals.cond_limit", 0.0),
    ("duration_s", 1e12), ("master.max_feedback_force_N", -1.0), ("master.max_feedback_force_N", 0.0),
])
def test_item13_a_hostile_scenario_value_is_refused_naming_its_key(key, value):
    with pytest.raises(ScenarioError) as e:
        scenario_mod.load("paper", {key: value})
    assert key.split(".")[-1] in str(e.value) and "\n" not in str(e.value)


def test_item13_the_scenario_knows_every_hardware_back_end_the_builder_has():
    assert set(scenario_mod.HARDWARE_BACKENDS) == set(build.BACKENDS)
    with pytest.raises(ScenarioError, match="hardware.backend"):
        scenario_mod.load("paper", {"hardware.backend": "nan"})
    with pytest.raises(ScenarioError, match="cmd_rate_hz"):
        scenario_mod.load("paper", {"link.cmd_rate_hz": 5e-324})


def test_item13_the_cli_refuses_a_hostile_scenario_file_with_one_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('extends = "paper"\n[sals]\nwindow = 1000000000000\n')
    r = subprocess.run([sys.executable, "-m", "common.app.cli", "sim", "--scenario", str(p), "--duration", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "sals.window" in r.stderr


# ---------------------------------------------------------------------------------------------------------------
# item 14, 15, 16

def test_item14_effects_file_says_it_runs_python_in_help_and_readme():
    r = subprocess.run([sys.executable, "-m", "common.app.cli", "diagnose", "--help"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    text = " ".join(r.stdout.split())
    assert "as code" in text and "trust" in text
    assert "runs the file as Python" in " ".join((ROOT / "README.md").read_text().split())


@pytest.mark.parametrize("flag", ["--port", "--netem-port"])
@pytest.mark.parametrize("port", ["99999", "0", "-1"])
def test_item15_certs_refuses_a_port_outside_1_to_65535(tmp_path, flag, port):
    from common.app import certs_cmd as certs_cli

    assert certs_cli.main([str(tmp_path / "c"), flag, port]) == 2
    assert not (tmp_path / "c").exists()


def test_item15_the_direct_link_files_do_not_trust_netem_its_own_layout_does():
    from common.shell import security

    confs = security.deployment_configs("r1", "/certs")
    names = lambda c: {n for s in c["access_control"]["subjects"] for n in s["cert_common_names"]}  # noqa: E731
    assert names(confs["master"]) == {"teleop-slave-r1"} and names(confs["slave"]) == {"teleop-master-r1"}
    assert names(confs["master-netem"]) == {"teleop-netem-r1"} and names(confs["slave-netem"]) == {"teleop-netem-r1"}
    assert "master-netem" not in security.deployment_configs("r1", "/certs", trust_netem=False)


def test_item16_export_series_includes_a_killed_masters_master_sent_spill(tmp_path):
    from common.shell.series import SeriesLog

    run = tmp_path / "run"
    run.mkdir()
    for stem, cols, n in (("master_log", ("t", "x_m"), 3000), ("master_sent", ("t",), 300)):
        s = SeriesLog(cols, spill_dir=run / f"{stem}.spill", chunk_rows=100)
        for i in range(n):
            s.add(*([i * 0.001] * len(cols)))
        s._flush()  # what a SIGKILL leaves: whole chunks on disk, no npz
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "common.app.cli", "export", str(run), "--series", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    sent = np.loadtxt(out / "master_sent.csv", delimiter=",", skiprows=1)
    assert len(sent) == 300
