"""`teleop sim --camera`: environment localised in the image before contact; overlays; the error falls."""
import json
import subprocess

import pytest

from common.app import scenario
from common.app.sim_cmd import simulate
from tests.helpers import TEELOP


@pytest.fixture(scope="module")
def cam_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cam")
    # 20 s: 190 frames arrive (> 100 needed) and 100 are overlaid after the correction (> 5 needed), the overlay error
    # falls to 0.008x (< 0.2x); 30 s gave the same figures with 100 frames more. No plots: `teleop sim`'s plots and
    # page are checked in test_sim.py, the camera's own outputs (recording, stills) are written without them.
    p = subprocess.run([str(TEELOP), "sim", "--scenario", "quick", "--duration", "20", "--camera", "--out", str(out),
                        "--quiet", "--no-plots"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return out, json.loads((out / "metrics.json").read_text())


def test_vision_finds_the_block_within_1_mm_before_any_contact_while_the_apriori_model_is_1_cm_off(cam_run):
    _, m = cam_run
    v = m["vision"]
    assert v["apriori_rest_position_error_m"] >= 0.01 - 1e-12
    assert v["rest_position_error_m"] < 0.001
    assert v["vision_updates"] >= 1 and v["frames_ok"] > 100


def test_overlay_error_falls_after_correction(cam_run):
    _, m = cam_run
    px = m["overlay_error_px"]
    assert px["before_frames"] > 5 and px["after_frames"] > 5
    assert px["after"] < 0.2 * px["before"]
    assert m["vision_position_error_m"]["after"] < 0.001


def test_overlaid_frames_are_part_of_the_recording(cam_run):
    out, _ = cam_run
    from common.shell.recording import read_recording, recording_info
    info = recording_info(out / "overlay.mcap")
    assert info["message_count"] > 10
    rec = next(iter(read_recording(out / "overlay.mcap")))
    assert rec.is_image and rec.jpeg[:2] == b"\xff\xd8"
    assert (out / "overlay_after.jpg").stat().st_size > 1000


def test_camera_run_is_deterministic_for_a_seed():
    sc = scenario.load("quick", {"duration_s": 8.0, "camera.enabled": True})
    a = simulate(sc, None, plots=False)
    b = simulate(sc, None, plots=False)
    for m in (a, b):
        m.pop("sim_speed")
    assert json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)
