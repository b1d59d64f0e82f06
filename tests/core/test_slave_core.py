"""Slave side core: HAL lifecycle, safety limits, watchdog, contact detection."""
import copy
import math

import numpy as np
import pytest

from common.control import LIMIT_FORCE, LIMIT_POSITION, LIMIT_VELOCITY, ServoLaw, ServoParams
from common.physics import ArmEnvironmentPhysics, ArmParams
from common.terms import Model
from slave.contact import ContactDetector, ContactParams
from slave.hal import Hardware, HardwareStateError, Lifecycle, SensorReading
from slave.servo import SlaveController, SlaveParams
from slave.simulated import SensorParams, SimulatedHardware

DT = 1e-3
BASE = Model(["mass", "damping", "stiffness"])


def _hw(**kw):
    return SimulatedHardware(ArmParams(), SensorParams(), BASE, [0.4, 5.0, 500.0], 0.05, **kw)


def test_simulated_hardware_implements_the_hal_protocol_and_has_one_owner():
    hw = _hw()
    assert isinstance(hw, Hardware)
    with pytest.raises(TypeError):
        copy.copy(hw)


def test_motor_is_energised_only_when_active():
    hw = _hw()
    with pytest.raises(HardwareStateError):
        hw.write(0.0, 1.0)
    hw.configure()
    with pytest.raises(HardwareStateError):
        hw.write(0.0, 1.0)
    hw.activate()
    hw.write(0.0, 5.0)
    hw.deactivate()
    assert hw.state is Lifecycle.INACTIVE
    x0 = hw.read(0.0).position_m
    x1 = hw.read(0.5).position_m
    assert x1 == pytest.approx(x0, abs=1e-9)  # no torque once inactive


def test_encoder_is_quantised_and_force_sensor_is_biased_and_noisy():
    hw = _hw(seed=3)
    hw.configure(); hw.activate()
    hw.write(0.0, -3.0)  # away from the object: free motion
    xs, fs = [], []
    for i in range(1, 200):
        r = hw.read(i * DT)
        xs.append(r.position_m); fs.append(r.force_N)
    steps = np.array(xs) / 1e-6
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    assert np.mean(fs) == pytest.approx(0.2, abs=0.02)
    assert np.std(fs) == pytest.approx(0.05, rel=0.25)


def test_contact_is_an_inelastic_impact_that_conserves_momentum():
    ph = ArmEnvironmentPhysics(ArmParams(damping_Ns_m=0.0), BASE, [0.4, 0.0, 500.0], 0.05, x0_m=0.049)
    ph.v_a = 0.1
    p_before = ph.arm.mass_kg * ph.v_a
    for _ in range(20):
        ph.advance(1e-3 / 4, 0.0)  # 5 ms: reaches the object after ~10 ms... keep stepping
        if ph.in_contact:
            break
    while not ph.in_contact:
        ph.advance(1e-3 / 4, 0.0)
    assert ph.in_contact
    assert (ph.arm.mass_kg + 0.4) * ph.v_a == pytest.approx(p_before, rel=0.01)


def test_arm_separates_when_it_would_have_to_pull_on_the_object():
    ph = ArmEnvironmentPhysics(ArmParams(), BASE, [0.4, 5.0, 500.0], 0.05, x0_m=0.06)
    assert ph.in_contact
    for _ in range(200):
        ph.advance(1e-3, -30.0)  # pull back hard
    assert not ph.in_contact
    assert ph.x_a < ph.x_b


@pytest.mark.parametrize("target,flag", [(0.5, LIMIT_POSITION), (-0.5, LIMIT_POSITION)])
def test_commands_outside_the_workspace_are_clamped(target, flag):
    law = ServoLaw(ServoParams(workspace_m=(-0.05, 0.15)), DT)
    law.set_command(0.0, target, 0.0)
    x = 0.0
    ref = []
    for i in range(2000):
        law.step(i * DT, x)
        ref.append(law.x_ref)
        x = law.x_ref  # perfect arm
    assert law.limits & flag
    assert -0.05 <= min(ref) and max(ref) <= 0.15


def test_too_fast_commands_are_rate_limited_and_force_is_always_limited():
    p = ServoParams(v_max_m_s=0.2, force_limit_N=30.0)
    law = ServoLaw(p, DT)
    law.set_command(0.0, 0.1, 0.0)  # a 10 cm jump
    f = law.step(0.0, 0.0)
    assert law.x_ref == pytest.approx(0.2 * DT)
    assert law.limits & LIMIT_VELOCITY
    law2 = ServoLaw(ServoParams(v_max_m_s=100.0, workspace_decel_m_s2=1e9), DT)  # no rate limit at all
    law2.set_command(0.0, 0.1, 0.0)
    assert abs(law2.step(0.0, 0.0)) <= 30.0 and law2.limits & LIMIT_FORCE


def test_the_reference_slows_down_into_a_workspace_bound_and_the_governor_caps_the_arms_speed():
    p = ServoParams(v_max_m_s=0.25, workspace_decel_m_s2=2.0, workspace_m=(-0.05, 0.15))
    law = ServoLaw(p, DT)
    law.set_command(0.0, 1.0, 0.0)  # far beyond the upper bound
    x = 0.0
    speeds = []
    for k in range(2000):  # a perfect arm: it is where the reference is
        law.step(k * DT, x)
        speeds.append((law.x_ref - x) / DT)
        x = law.x_ref
    assert x == pytest.approx(0.15)  # reached the bound, not beyond
    assert max(speeds) == pytest.approx(0.25)
    # within d of the bound the reference moves at most sqrt(2 a d)
    law = ServoLaw(p, DT)
    law.set_command(0.0, 1.0, 0.0)
    law.resume(0.149)  # the reference restarts at the arm, 1 mm from the bound
    law.step(0.0, 0.149)
    assert 0.0 < (law.x_ref - 0.149) / DT <= (2 * 2.0 * 0.001) ** 0.5 + 1e-9  # 0.089 m/s, not 0.25
    # the governor: an arm moving at 0.3 m/s (above v_max) gets no push along its motion, only braking
    law = ServoLaw(p, DT)
    law.set_command(0.0, 0.1, 0.3)
    for k in range(50):  # the velocity filter sees the arm moving at 0.3 m/s
        f = law.step(k * DT, 0.3 * k * DT)
    assert law.v_est > 0.25 and f < 0.0 and law.limits & LIMIT_VELOCITY


def _slave():
    return SlaveController(SlaveParams(), DT)


def _reading(t, x=0.0, f=0.2):
    return SensorReading(t, x, f)


def test_watchdog_holds_when_commands_stop_and_resumes_only_on_fresh_ones():
    s = _slave()
    assert s.state_fields(0.0)["watchdog"] == "idle"
    t = 0.0
    for k in range(10):
        s.on_command(t, {"seq": k, "x_m": 0.01, "xd_m": 0.0})
        for _ in range(10):
            s.step(t, _reading(t)); t += DT
    assert s.watchdog == "ok"
    # commands stop: hold within the gap plus one servo period
    t_last = t - 10 * DT
    while s.watchdog == "ok":
        s.step(t, _reading(t)); t += DT
    assert t - DT - t_last <= 0.1 + 2 * DT
    assert s.watchdog == "hold" and s.servo.holding
    # a stale (replayed) command does not resume motion
    assert not s.on_command(t, {"seq": 3, "x_m": 0.05, "xd_m": 0.0})
    s.step(t, _reading(t)); t += DT
    assert s.watchdog == "hold"
    # a fresh one does
    assert s.on_command(t, {"seq": 10, "x_m": 0.02, "xd_m": 0.0})
    s.step(t, _reading(t))
    assert s.watchdog == "ok"


def test_a_command_applied_by_a_loop_catching_up_is_never_aged_from_before_it_arrived():
    """A loop catching up after a stall runs periods whose time is behind the clock its messages arrive by; a
    command that arrived at 1.060 s and is applied in the period of 1.010 s is 0 s old there, not 10 ms at 1.020 s
    (the age put the answer after its arrival at the master: a refused state, make test-loaded 12-25)."""
    s = _slave()
    t = 0.0
    for k in range(1000):   # commands at 1 kHz, applied at once: the age is 0
        s.on_command(t, {"seq": k, "x_m": 0.01, "xd_m": 0.0})
        s.step(t, _reading(t))
        assert s.state_fields(t)["cmd_age_s"] == 0.0
        t += DT
    assert s.state_fields(t + 0.004)["cmd_age_s"] == pytest.approx(0.004 + DT)  # the last one, 5 ms later
    # the loop stalled 50 ms; the next command arrived at its end, the loop runs the periods it missed
    t_arrival = t + 0.050
    s.on_command(t_arrival, {"seq": 1000, "x_m": 0.01, "xd_m": 0.0})
    ages = []
    for j in range(60):
        s.step(t, _reading(t))
        ages.append(s.state_fields(t)["cmd_age_s"])
        t += DT
    assert s.applied_seq == 1000
    assert max(ages[:50]) == 0.0  # periods before its arrival: no age yet
    assert ages[-1] == pytest.approx(t - DT - t_arrival)  # then it ages with the loop


def test_duplicated_and_reordered_commands_never_move_the_arm_backwards_in_time():
    s = _slave()
    seqs = [0, 1, 3, 2, 3, 1, 4]
    applied = []
    for i, k in enumerate(seqs):
        s.on_command(i * DT, {"seq": k, "x_m": 0.001 * k, "xd_m": 0.0})
        s.step(i * DT, _reading(i * DT))
        applied.append(s.applied_seq)
    assert applied == [0, 1, 3, 3, 3, 3, 4]
    assert s.stale_commands == 3


def test_hold_uses_the_reduced_force_limit():
    s = _slave()
    s.on_command(0.0, {"seq": 0, "x_m": 0.0, "xd_m": 0.0})
    s.step(0.0, _reading(0.0))
    t = DT
    while s.watchdog != "hold":
        s.step(t, _reading(t)); t += DT
    f = s.step(t, _reading(t, x=-0.05))  # pushed 5 cm away while holding
    assert abs(f) <= SlaveParams().servo.hold_force_limit_N + 1e-9


def _feed(det, forces, xs, vs):
    out = []
    for i, (f, x, v) in enumerate(zip(forces, xs, vs)):
        out.append(det.update(i * DT, x, f, v))
    return out


def test_force_step_gives_the_contact_position_and_the_dip_after_impact_is_not_a_release():
    det = ContactDetector(ContactParams(), DT)
    n_free = 500
    xs = [0.04 + 0.00003 * i for i in range(n_free)]  # approaching at 30 mm/s
    forces = [0.2] * n_free
    x_c = xs[-1]
    # impact spike, then the force dips (object not deflected yet), then loading
    forces += [8.0, 0.1, 0.1, 0.3, 0.8, 1.5] + [2.0 + 0.1 * i for i in range(50)]
    xs += [x_c + 0.00003 * (i + 1) for i in range(56)]
    vs = [0.03] * len(xs)
    _feed(det, forces, xs, vs)
    assert det.in_contact and det.episodes == 1
    assert det.contact_position_m == pytest.approx(x_c, abs=1e-9)
    assert det.tare_N == pytest.approx(0.2, abs=1e-6)


def test_a_recontact_while_retreating_does_not_relocate_the_object():
    det = ContactDetector(ContactParams(), DT)
    _feed(det, [0.0] * 300 + [3.0] * 100, [0.05] * 400, [0.01] * 400)
    cp = det.contact_position_m
    _feed(det, [0.0] * 100 + [2.0] * 50, [0.049] * 150, [-0.05] * 150)
    assert det.episodes == 2 and det.contact_position_m == cp


def _step_until_formed(s, t, reading, most=200):
    """Servo periods until a model change has taken effect; how many it took."""
    for k in range(1, most + 1):
        s.step(t + k * DT, reading(t + k * DT))
        if not s.model_forming:
            return k
    raise AssertionError(f"the model change did not take effect in {most} periods")


def test_a_model_change_forms_the_new_sums_from_the_window_samples():
    s = _slave()
    rng = np.random.default_rng(0)
    for i in range(300):
        xe, xd, xdd = rng.uniform(0.001, 0.02), rng.uniform(-0.05, 0.05), rng.uniform(-1, 1)
        f = 0.4 * xdd + 5 * xd + 500 * xe + 1.5 * np.tanh(xd / 0.002)
        s._raw.append((xe, xd, xdd, f))
    assert s.on_model(0.0, {"model_id": 1, "terms": ["mass", "damping", "stiffness", "coulomb"]})
    # formed over the next periods (free motion here: no sample joins the window meanwhile)
    assert s.model_forming and s.model_id == 0
    assert _step_until_formed(s, 0.0, _reading) >= 2
    assert s.model_id == 1 and s.model.names == ["mass", "damping", "stiffness", "coulomb"]
    assert s.sals.n_samples == 300
    A, C, _ = s.sals.normal_equations()
    np.testing.assert_allclose(np.linalg.solve(A, C), [0.4, 5, 500, 1.5], rtol=1e-6)
    # an unknown term keeps the current model and says why
    assert not s.on_model(1.0, {"model_id": 2, "terms": ["mass", "no_such_term"]})
    assert s.model.names == ["mass", "damping", "stiffness", "coulomb"]
    assert "no_such_term" in s.final_params()["reason"]


def _pressing(x_c=0.05, k=500.0, b=5.0):
    """A reading of a spring-damper pressed by a slow sine from 0.2 s on (the force step gives the contact)."""
    def reading(t):
        if t < 0.2:
            return SensorReading(t, x_c - 0.002, 0.0)
        w = 2 * math.pi * 0.7
        x = x_c + 0.004 + 0.003 * math.sin(w * (t - 0.2))
        return SensorReading(t, x, k * (x - x_c) + b * 0.003 * w * math.cos(w * (t - 0.2)))
    return reading


def test_a_model_change_in_contact_costs_the_servo_a_bounded_share_of_each_period_and_keeps_every_sample():
    """The sums of a new model are formed a few per period while samples keep coming; the estimator it switches
    to is the one formed at once from the window then (no sample lost or counted twice), and no period forms
    more than its share (MODEL_BUILD_PRODUCTS products)."""
    from common.sals import SlidingLeastSquares
    from slave.servo import MODEL_BUILD_PRODUCTS

    s = _slave()
    reading = _pressing()
    t = 0.0
    for k in range(2500):   # in contact: the raw window fills
        t = k * DT
        s.step(t, reading(t))
    assert len(s._raw) == s.p.sals.window and s.sals.n_samples == s.p.sals.window
    terms = ["mass", "damping", "stiffness", "coulomb", "hunt_crossley", "preload", "quadratic_damping",
             "cubic_stiffness"]
    before = s.sals_samples
    assert s.on_model(t, {"model_id": 1, "terms": terms})
    periods = _step_until_formed(s, t, reading)
    came = s.sals_samples - before
    assert came == periods  # samples joined the window while the sums were formed, one a period
    n_sums = (s.model.n_params + 1) * (s.model.n_params + 2) // 2
    per_period = max(1, MODEL_BUILD_PRODUCTS // s.p.sals.window)
    assert periods == math.ceil(n_sums / per_period), (periods, n_sums, per_period)
    raw = np.asarray(s._raw)
    ref = SlidingLeastSquares.from_samples(s.model.regressors(raw[:, 0], raw[:, 1], raw[:, 2]), raw[:, 3],
                                           s.p.sals.window, cond_limit=s.p.sals.cond_limit)
    for u, v in zip(s.sals.normal_equations(), ref.normal_equations()):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-300)
    assert s.sals.n_samples == ref.n_samples == s.p.sals.window
    # a newer change while one is forming replaces it
    assert s.on_model(t + 1.0, {"model_id": 2, "terms": ["mass", "damping", "stiffness"]})
    assert s.on_model(t + 1.001, {"model_id": 3, "terms": ["mass", "damping", "stiffness", "coulomb"]})
    _step_until_formed(s, t + 1.001, reading)
    assert s.model_id == 3 and s.model.names == ["mass", "damping", "stiffness", "coulomb"]


def test_a_non_finite_reading_never_leaves_the_slave_and_stops_motion():
    import math
    s = _slave()
    t = 0.0
    for k in range(5):
        s.on_command(t, {"seq": k, "x_m": 0.01, "xd_m": 0.0})
        s.step(t, _reading(t)); t += DT
    m = s.step(t, SensorReading(t, float("nan"), float("inf")))
    st = s.state_fields(t)
    assert s.sensor_faults == 1 and st["watchdog"] == "hold"
    assert all(math.isfinite(v) for v in (m, st["x_s"], st["f_s"], st["xd_s"], st["motor_N"]))
    pf = s.final_params()
    assert all(math.isfinite(v) for v in pf["theta"] + pf["stderr"])


def test_force_spikes_and_saturation_do_not_spoil_sals_or_move_the_object():
    from common.app import scenario
    from common.app.lockstep import run
    sc = scenario.load("quick", {"duration_s": 30.0, "sensors.outlier_rate": 0.002, "sensors.outlier_N": 30.0,
                                 "sensors.force_range_N": 8.0})
    r = run(sc)
    assert r.stats["force_outliers"] > 20 and r.stats["force_saturated"] > 0 and r.stats["spurious_contacts"] > 0
    assert r.final_params_valid
    assert abs(r.final_params["stiffness"] / 500.0 - 1) < 0.02
    cp = r.slave["contact_position_m"]
    cp = cp[~np.isnan(cp)]
    assert np.all(np.abs(cp - 0.05) < 2e-4)  # spikes in free motion never relocated the object
    assert np.all(np.isfinite(r.slave["f"])) and np.all(np.isfinite(r.master["f_v"]))


def test_the_simulated_drive_switches_the_torque_off_and_brakes_when_the_servo_stops_writing():
    from common.app import scenario as scenario_mod
    from common.app import build

    hw = build.hardware_from(scenario_mod.load("paper")).hw
    hw.configure()
    hw.activate()
    hw.read(0.0)
    hw.write(0.0, 20.0)  # then nothing for 0.4 s: a stalled servo process
    hw.read(0.4)
    # 20 N on the 1 kg arm for the whole 0.4 s would be ~1.5 m; the drive cut it 20 ms in and the brake held
    assert hw.braked and hw.drive_trips == 1
    assert abs(hw.physics.x_a) < 0.01 and abs(hw.physics.v_a) < 0.01, (hw.physics.x_a, hw.physics.v_a)
    hw.write(0.4, 0.0)  # the next command releases it
    assert not hw.braked


def test_after_skipped_periods_the_servo_starts_again_from_the_arm_without_a_kick():
    """A 0.382 s gap in the loop while tracking: the jump must not read as a velocity spike."""
    from common.app import scenario as scenario_mod
    from common.app import build

    sc = scenario_mod.load("paper")
    hw, slave = build.hardware_from(sc).hw, build.slave_from(sc)
    hw.configure()
    hw.activate()
    seq, k, t, after = 0, 0, 0.0, []
    while t < 2.0:
        if k % 10 == 0:
            slave.on_command(t, {"seq": seq, "t": t, "x_m": 0.02 + 0.03 * math.sin(math.pi * t),
                                 "xd_m": 0.03 * math.pi * math.cos(math.pi * t)})
            seq += 1
        r = hw.read(t)
        f = slave.step(t, r)
        hw.write(t, f)
        if t >= 1.382:
            after.append(abs(f))
        k += 1
        t = k * DT + (0.382 if k * DT >= 1.0 else 0.0)
    assert slave.gaps == 1 and hw.drive_trips == 1
    # without the restart the first periods after the gap saturate the motor (30 N); with it a few N
    assert max(after[:5]) < 10.0, after[:5]
    assert slave.watchdog == "ok"
