"""The remote site in MuJoCo (slave/mujoco_hw.py): the same HAL, the same loop, data nobody here wrote.

Skips with one line when the ``mujoco`` extra is missing (``pip install -e '.[mujoco]'``).

"Effective stiffness": MuJoCo's contact is soft (solref/solimp), so the tool's penetration into the block is
a spring in series with the block's joint spring. What the slave's encoder and force sensor see, and what SALS
can identify, is the series stiffness ``k_eff = F / (x_arm - x_rest)`` under a static press ``F``; the tests
measure it with the arm pushing at constant force (``static_press``) and compare SALS with that measurement.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before the first import: the camera needs offscreen GL
mujoco = pytest.importorskip("mujoco", reason="mujoco not installed (pip install -e '.[mujoco]')")

from common.app import scenario as scenario_mod  # noqa: E402
from common.physics import ArmParams  # noqa: E402
from common.app.build import MUJOCO_TARGET_ROWS_M, hardware_from  # noqa: E402
from slave.hal import HardwareStateError, Lifecycle  # noqa: E402
from slave.mujoco_hw import MujocoHardware, SceneError  # noqa: E402
from slave.simulated import SensorParams  # noqa: E402

SCENES = Path(__file__).parent / "scenes"
USER_XML, USER_MAP = str(SCENES / "user_bench.xml"), str(SCENES / "user_bench.toml")


def static_press(scene=None, mapping=None, forces=(3.0, 6.0, 9.0), settle_s=4.0) -> list[tuple[float, float, float]]:
    """(F, k_eff from the encoder, k of the block's joint alone) after the arm pushed with F for settle_s."""
    hw = MujocoHardware(ArmParams(load_N=0.0), SensorParams(force_noise_N=0.0, force_bias_N=0.0), scene, mapping)
    hw.configure()
    hw.activate()
    out, t = [], 0.0
    for f in forces:
        for _ in range(int(settle_s / 1e-3)):
            t += 1e-3
            r = hw.read(t)
            hw.write(t, f)
        x_rest = hw.rest_position_m
        out.append((f, f / (r.position_m - x_rest), f / (hw.physics.x_b - x_rest)))
    return out


def test_static_press_gives_the_series_stiffness_of_contact_and_block_spring():
    press = static_press()
    k_block = MujocoHardware(ArmParams(), SensorParams()).truth()["stiffness"]
    for f, k_eff, k_joint in press:
        assert abs(k_joint - k_block) / k_block < 0.01        # the block's spring is the MJCF's 500 N/m
        assert k_eff < k_joint                                  # the contact's compliance is in series ...
        assert abs(k_eff - k_block) / k_block < 0.02            # ... and small at this solref (measured 499.4)


def test_lifecycle_watchdog_and_brake_as_the_simulated_backend():
    hw = MujocoHardware(ArmParams(load_N=0.0), SensorParams())
    with pytest.raises(HardwareStateError):
        hw.write(0.0, 1.0)
    hw.configure()
    hw.activate()
    t = 0.0
    for _ in range(200):  # 0.2 s at -10 N: the arm moves away from the block, freely
        t += 1e-3
        hw.read(t)
        hw.write(t, -10.0)
    v_before = hw.physics.v_a
    assert v_before < -1.0
    for _ in range(300):  # the servo stalls: the drive's watchdog trips and the brake stops the arm
        t += 1e-3
        hw.read(t)
    assert hw.braked and hw.drive_trips == 1
    assert abs(hw.physics.v_a) < 0.01
    with pytest.raises(ValueError):
        hw.write(t, float("nan"))
    hw.close()
    assert hw.state is Lifecycle.FINALIZED


def test_a_bad_mapping_is_refused_with_one_line_naming_the_part(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('arm_joint = "no_such_joint"\n')
    with pytest.raises(SceneError, match="arm_joint 'no_such_joint'"):
        MujocoHardware(ArmParams(), SensorParams(), None, str(bad))
    bad.write_text('arm_jont = "arm_x"\n')
    with pytest.raises(SceneError, match="unknown key 'arm_jont'"):
        MujocoHardware(ArmParams(), SensorParams(), None, str(bad))
    with pytest.raises(scenario_mod.ScenarioError, match="hardware.backend"):
        hardware_from(scenario_mod.load("quick", {"hardware.backend": "gazebo"}))
    with pytest.raises(scenario_mod.ScenarioError, match=r"arm.mass_kg is 2 but the scene's arm has 1 kg"):
        hardware_from(scenario_mod.load("quick", {"hardware.backend": "mujoco", "arm.mass_kg": 2.0}))
    with pytest.raises(scenario_mod.ScenarioError, match="hardware.scene"):
        scenario_mod.load("quick", {"hardware.backend": "mujoco", "hardware.scene": str(tmp_path / "none.xml")})


def test_backend_is_chosen_by_name_from_the_scenario():
    sim = hardware_from(scenario_mod.load("quick")).hw
    mj = hardware_from(scenario_mod.load("quick", {"hardware.backend": "mujoco"})).hw
    assert type(sim).__name__ == "SimulatedHardware" and isinstance(mj, MujocoHardware)
    assert mj.truth() == {"mass": 0.4, "damping": 5.0, "stiffness": 500.0}


def _sim(overrides):
    from common.app.sim_cmd import simulate

    sc = scenario_mod.load("quick", {"duration_s": 30.0, **overrides})
    return simulate(sc, None, plots=False)


def test_teleop_over_mujoco_reflects_force_within_5_percent_and_sals_finds_the_effective_stiffness():
    m = _sim({"hardware.backend": "mujoco"})
    assert m["force_rms_error_N"] <= 0.05 * m["force_peak_N"]
    k_eff = sum(k for _f, k, _j in static_press()) / 3
    assert abs(m["params"]["stiffness"] - k_eff) / k_eff < 0.05
    assert m["truth"]["stiffness"] == 500.0


def test_a_users_own_mjcf_runs_through_its_mapping_without_code_changes():
    hw = MujocoHardware(ArmParams(), SensorParams(), USER_XML, USER_MAP)
    assert hw.truth() == pytest.approx({"mass": 0.7, "damping": 8.0, "stiffness": 800.0})
    assert hw.rest_position_m == pytest.approx(0.065) and hw.arm_design.mass_kg == pytest.approx(1.6)
    # the scenario's [arm] is what the master believes: the user's design values (the back-end checks them)
    m = _sim({"hardware.backend": "mujoco", "hardware.scene": USER_XML, "hardware.mapping": USER_MAP,
              "arm.mass_kg": 1.6, "arm.damping_Ns_m": 3.0})
    k_eff = sum(k for _f, k, _j in static_press(USER_XML, USER_MAP)) / 3
    assert abs(m["params"]["stiffness"] - k_eff) / k_eff < 0.05   # 800 N/m in the user's scene, not the rig's 500
    assert abs(m["params"]["mass"] - 0.7) < 0.15
    assert m["force_rms_error_N"] <= 0.05 * m["force_peak_N"]


def test_the_mujoco_backend_missing_is_one_line(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_mujoco(name, *a, **k):
        if name == "mujoco":
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mujoco)
    with pytest.raises(scenario_mod.ScenarioError, match=r"pip install 'teleop-vpm\[mujoco\]'"):
        hardware_from(scenario_mod.load("quick", {"hardware.backend": "mujoco"}))


# ---- camera: MuJoCo's renderer, a perspective image, a homography from the grid target -------------------------

def _gl_or_skip():
    from slave.mujoco_camera import gl_available

    why = gl_available()
    if why is not None:
        pytest.skip(why)


POSES = ((0.0, 0.05), (0.02, 0.05), (0.035, 0.05), (0.06, 0.06), (0.075, 0.075), (-0.03, 0.05))


def _errors_mm(cam, calib):
    from master.vision import localise_arm_tip, localise_block

    out = []
    for xa, xb in POSES:
        img = cam.render_image(0.0, xa, xb)
        b, a = localise_block(img, calib), localise_arm_tip(img, calib)
        out.append((abs(b - xb) * 1e3 if b is not None else 99.0, abs(a - xa) * 1e3 if a is not None else 99.0))
    return out


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_vision_localises_block_and_arm_within_1_mm_in_mujocos_perspective_image(size):
    _gl_or_skip()
    import numpy as np

    from master.vision import CalibrationTarget, calibrate
    from slave.mujoco_camera import MujocoCamera

    cam = MujocoCamera(width=size[0], height=size[1])
    img = cam.render_image(0.0, 0.0, 0.05)
    assert img.shape == (size[1], size[0], 3)
    grid = calibrate(img, CalibrationTarget(rows_below_axis_m=MUJOCO_TARGET_ROWS_M))
    assert grid is not None and grid.residual_px < 0.5
    H = np.array(grid.H)
    assert abs(H[2, 0] / H[2, 2]) > 0.05  # perspective: the homography is not affine here
    errs = _errors_mm(cam, grid)
    assert max(max(e) for e in errs) < 1.0, errs
    # the flat model from the first row of dots alone, on the same images, is several times worse
    flat = calibrate(img, CalibrationTarget())
    flat_errs = _errors_mm(cam, flat) if flat is not None else [(99.0, 99.0)]
    assert max(max(e) for e in flat_errs) > 2 * max(max(e) for e in errs)


def test_the_homography_also_calibrates_the_built_in_renderer_with_a_grid_target_sub_millimetre():
    from master.vision import CalibrationTarget, calibrate, localise_arm_tip, localise_block
    from slave.camera import CalibrationTarget as SlaveTarget
    from slave.camera import SimCamera

    cam = SimCamera(seed=5, target=SlaveTarget(rows_below_axis_m=(0.065,)))
    cal = calibrate(cam.render_image(0.0, 0.0, 0.05, 0.05), CalibrationTarget(rows_below_axis_m=(0.065,)))
    assert cal is not None and cal.H is not None
    for xa, xb in ((0.0, 0.05), (0.03, 0.055), (0.06, 0.06)):
        img = cam.render_image(0.0, xa, xb, 0.05)
        assert abs(localise_block(img, cal) - xb) < 5e-4 and abs(localise_arm_tip(img, cal) - xa) < 5e-4


def test_teleop_sim_with_mujoco_frames_finds_the_block_and_the_overlay_error_falls():
    _gl_or_skip()
    # 15 s (not _sim's 30): the block is localised from the first frames (correction at 1.4 s), and 50 frames are
    # overlaid after it with 0.024x the error before (0.25x allowed); 30 s gave 0.025x over 200 frames
    m = _sim({"hardware.backend": "mujoco", "camera.enabled": True, "camera.width": 320, "camera.height": 240,
              "operator.start_s": 3.0, "duration_s": 15.0})
    v = m["vision"]
    assert v["rest_position_error_m"] < 1e-3 < v["apriori_rest_position_error_m"]
    o = m["overlay_error_px"]
    assert o["after"] < 0.25 * o["before"]


# ---- teleop diagnose on MuJoCo data: effects nobody here wrote ------------------------------------------------

def _diagnose_mujoco(tmp_path, scene, **overrides):
    """`teleop sim` over the MJCF (quick scenario), then `teleop diagnose` on its slave.csv, as a user runs them."""
    import json
    import subprocess
    import sys

    from common.app.sim_cmd import simulate

    out = tmp_path / "run"
    sc = scenario_mod.load("quick", {"hardware.backend": "mujoco", "hardware.scene": str(scene), **overrides})
    simulate(sc, out, plots=False)
    p = subprocess.run([sys.executable, "-m", "common.app.cli", "diagnose", str(out / "slave.csv"), "--json", "--no-report",
                        "--quiet"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


@pytest.mark.slow  # a 40 s MuJoCo run and a full `teleop diagnose` process (~5 s): beside tests/sim/test_diagnosis_sim.py
def test_diagnosis_names_the_friction_added_to_the_mjcf(tmp_path):
    d = _diagnose_mujoco(tmp_path, SCENES / "rig_friction.xml")  # block joint frictionloss = 0.8 N
    assert d["recommendation"] == "coulomb"
    top = d["candidates"][0]
    assert top["effect"] == "coulomb" and 0.6 < top["parameters"]["coulomb"] < 1.1
    assert top["rms_error_N"] < 0.4 * d["rms_error_N"]


@pytest.mark.slow  # a 40 s MuJoCo run and a full `teleop diagnose` process (~5 s): beside tests/sim/test_diagnosis_sim.py
def test_diagnosis_names_a_hardening_spring_for_the_mjcf_end_stop(tmp_path):
    # a soft joint limit 14 mm in, stiffer past 7 N: the operator presses to 8-10 N, so the data reach it
    d = _diagnose_mujoco(tmp_path, SCENES / "rig_endstop.xml", **{"operator.targets_N": [8.0, 10.0, 9.0, 10.0, 8.0, 10.0]})
    top = d["candidates"][0]
    hardening = top["effect"] == "cubic_stiffness" and top["parameters"]["k3"] > 0 or (
        top["effect"] == "hunt_crossley" and top["parameters"]["n"] > 1.3)
    assert hardening, top
    assert top["rms_error_N"] < 0.75 * d["rms_error_N"]  # measured 0.65x on this 40 s run, 0.27x on paper's 120 s
