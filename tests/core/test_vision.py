"""Camera frames, environment localisation and graphics–image fusion (sections 3.1 and 4.1)."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

from common.app import scenario
from master import vision as V
from slave import camera as C
from slave.camera import SimCamera, encode_jpeg
from slave.simulated import SimulatedHardware

H, W = 480, 640


class Scene:
    """Stand-in for the physics: what the camera reads."""

    def __init__(self, x_a, x_b, rest=None):
        self.x_a, self.x_b = x_a, x_b
        self.rest_position_m = x_b if rest is None else rest


def camera_for(seed, **kw):
    """A camera with its own, unknown to the master, scale/offset/rotation."""
    rng = np.random.default_rng(1000 + seed)
    params = dict(px_per_m=rng.uniform(2150.0, 2700.0), x0_px=rng.uniform(150.0, 215.0),
                  row_px=rng.uniform(195.0, 245.0), angle_rad=rng.uniform(-0.02, 0.02))
    params.update(kw)
    return SimCamera(seed=seed, **params)


def frame_image(cam, t_s, scene, quality=80):
    """What the master gets: the render, through the JPEG codec."""
    return V.decode_frame(encode_jpeg(cam.render(t_s, scene).image_bgr, quality), (H, W))


@pytest.fixture(scope="module")
def cam():
    return camera_for(7)


@pytest.fixture(scope="module")
def cal(cam):
    c = V.calibrate(frame_image(cam, 0.0, Scene(0.0, 0.05)))
    assert c is not None
    return c


# ---- the claim of section 3.1: the object's position "identified in the visual system" -------------

@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("rest_m", [0.04, 0.05, 0.07])
def test_vision_finds_the_block_rest_position_within_1_mm_before_contact_where_the_apriori_model_is_1_cm_off(seed, rest_m):
    sc = scenario.load("paper")
    apriori_m = rest_m + (sc.apriori.rest_position_m - sc.environment.rest_position_m)
    assert abs(apriori_m - rest_m) >= 0.01 - 1e-12  # the paper scenario's a-priori error
    env_model, env_theta = sc.true_environment()
    hw = SimulatedHardware(sc.arm, sc.sensors, env_model, env_theta, rest_m, seed=seed, camera=camera_for(seed))
    hw.configure()
    hw.activate()
    intake = V.FrameIntake()
    ph = hw.physics
    for i in range(600):  # the arm approaches the block, never touches it
        t = i * 1e-3
        hw.read(t)
        hw.write(t, 400.0 * (rest_m - 0.015 - ph.x_a) - 40.0 * ph.v_a + sc.arm.load_N)
        if hw.camera.due(t):
            frame = hw.capture(t)
            assert frame.position_m == ph.x_a
            intake.offer(encode_jpeg(frame.image_bgr, 80), frame.t_s, slave_now_s=t, x_s_m=frame.position_m,
                         in_contact=ph.in_contact)
    assert not ph.in_contact and ph.rest_position_m == rest_m
    assert intake.frames_ok == 18 and intake.frames_dropped == 0
    assert intake.localiser.ready and intake.localiser.n_frames == 18
    assert abs(intake.estimate_m - rest_m) < 1e-3
    assert abs(intake.estimate_m - rest_m) < 0.1 * abs(apriori_m - rest_m)
    # every single frame is within the millimetre as well, and the arm is seen where it was
    assert abs(intake.last_good.block_m - rest_m) < 1e-3
    assert abs(intake.last_good.arm_m - intake.last_good.x_s_m) < 1e-3


def test_calibration_recovers_the_cameras_unknown_scale_offset_and_rotation_from_the_marker():
    for seed in range(4):
        cam = camera_for(seed, angle_rad=(-0.03, -0.01, 0.0, 0.025)[seed])
        c = V.calibrate(frame_image(cam, 0.3 * seed, Scene(0.01, 0.05)))
        truth = cam.truth()
        assert c is not None
        assert c.px_per_m == pytest.approx(truth["px_per_m"], rel=2e-3)
        assert c.x0_px == pytest.approx(truth["x0_px"], abs=0.3)
        assert c.row_px == pytest.approx(truth["row_px"], abs=0.5)
        assert c.angle_rad == pytest.approx(truth["angle_rad"], abs=1e-3)
        assert c.residual_px < 0.3
        for x in (-0.05, 0.0, 0.1, 0.17):  # the mapping and its inverse agree with the camera's
            u, v = c.to_px(x)
            assert math.hypot(u - cam.to_px(x)[0], v - cam.to_px(x)[1]) < 0.6
            assert c.to_m(u, v) == pytest.approx(x, abs=1e-9)
            assert c.to_m(u) == pytest.approx(x, abs=1e-9)


def test_the_calibrator_keeps_the_last_good_calibration_while_the_marker_is_hidden(cam):
    img = frame_image(cam, 0.0, Scene(0.0, 0.05))
    cb = V.Calibrator()
    good = cb.update(img)
    assert good is not None and cb.found == 1
    hidden = img.copy()
    (u0, v0), (u1, v1) = cam.to_px(-0.02, -0.035 - 0.004), cam.to_px(0.12, -0.07)
    hidden[int(min(v0, v1)):int(max(v0, v1)), int(u0):int(u1)] = (110, 115, 120)  # something in front of the target
    assert V.calibrate(hidden) is None
    assert cb.update(hidden) is good and cb.missed == 1
    assert V.localise_block(hidden, cb.calibration) == pytest.approx(0.05, abs=1e-3)


def test_the_arm_tip_is_localised_in_free_motion_near_the_block_and_in_contact(cam, cal):
    for x_a, x_b in ((-0.04, 0.05), (0.013, 0.05), (0.047, 0.05), (0.0537, 0.0537), (0.068, 0.068)):
        img = frame_image(cam, 1.0, Scene(x_a, x_b, rest=0.05))
        assert V.localise_arm_tip(img, cal) == pytest.approx(x_a, abs=5e-4)
        assert V.localise_block(img, cal) == pytest.approx(x_b, abs=5e-4)  # deflected in contact
    off_left = frame_image(cam, 1.0, Scene(-0.1, 0.05))  # the tip is outside the view
    assert V.localise_arm_tip(off_left, cal) is None
    assert V.localise_block(off_left, None) is None and V.localise_arm_tip(off_left, None) is None


# ---- bad input ------------------------------------------------------------------------------

def _patched_dims(jpeg: bytes, w: int, h: int) -> bytes:
    i = jpeg.index(b"\xff\xc0")
    b = bytearray(jpeg)
    b[i + 5:i + 7] = h.to_bytes(2, "big")
    b[i + 7:i + 9] = w.to_bytes(2, "big")
    return bytes(b)


def test_corrupt_truncated_garbage_and_wrong_size_frames_are_rejected_with_a_fault_code(cam):
    good = encode_jpeg(cam.render(0.0, Scene(0.0, 0.05)).image_bgr, 80)
    small = encode_jpeg(np.zeros((240, 320, 3), np.uint8), 80)
    png = cv2.imencode(".png", np.zeros((H, W, 3), np.uint8))[1].tobytes()
    header_only = good[:good.index(b"\xff\xda")]
    cases = {
        V.EMPTY: [b"", None, 12345],
        V.NOT_JPEG: [b"garbage" * 100, png, bytes(range(256)) * 10],
        V.TRUNCATED: [good[: len(good) // 2], good[:-2], good[:10], header_only],
        V.UNDECODABLE: [good[:2] + b"\x00" * 500 + b"\xff\xd9", good[:2] + b"\xff\xd9"],
        V.WRONG_SIZE: [small, _patched_dims(good, 641, 480)],
        V.TOO_LARGE: [_patched_dims(good, 60000, 60000)],
    }
    for fault, payloads in cases.items():
        for p in payloads:
            with pytest.raises(V.FrameError) as e:
                V.decode_frame(p, (H, W))
            assert e.value.fault == fault, (fault, str(e.value))
    assert V.decode_frame(good, (H, W)).shape == (H, W, 3)
    assert V.decode_frame(good).shape == (H, W, 3)
    # entropy data scrambled but the envelope intact: decoded (as garbage) or refused, never a crash
    bad = bytearray(good)
    rng = np.random.default_rng(0)
    start = good.index(b"\xff\xda") + 20
    bad[start:len(bad) - 2] = rng.integers(0, 255, len(bad) - 2 - start, dtype=np.uint8).tobytes()
    try:
        V.decode_frame(bytes(bad), (H, W))
    except V.FrameError as e:
        assert e.fault in V.FAULTS


def test_bad_and_stale_frames_are_dropped_and_counted_and_the_last_good_localisation_is_kept(cam):
    intake = V.FrameIntake(max_age_s=0.5)
    for k in range(6):
        t = k / 30
        assert intake.offer(encode_jpeg(cam.render(t, Scene(0.0, 0.06)).image_bgr), t, slave_now_s=t) is not None
    est, last = intake.estimate_m, intake.last_good
    assert est == pytest.approx(0.06, abs=1e-3)
    good = encode_jpeg(cam.render(1.0, Scene(0.0, 0.06)).image_bgr)
    blank = encode_jpeg(np.full((H, W, 3), 128, np.uint8))  # decodes, shows nothing
    bad = [(b"", 1.0, V.EMPTY), (b"\x00garbage", 1.0, V.NOT_JPEG), (good[:5000], 1.0, V.TRUNCATED),
           (encode_jpeg(np.zeros((240, 320, 3), np.uint8)), 1.0, V.WRONG_SIZE),
           (good, 0.2, V.STALE),                  # captured 0.8 s before the newest slave time
           (good, 0.1, V.STALE),                  # older than the last good frame (reordered)
           (good, float("nan"), V.STALE)]
    for payload, capture_t, fault in bad:
        assert intake.offer(payload, capture_t, slave_now_s=1.0) is None
        assert intake.last_error.fault == fault
    assert intake.dropped == {V.EMPTY: 1, V.NOT_JPEG: 1, V.TRUNCATED: 1, V.UNDECODABLE: 0, V.WRONG_SIZE: 1,
                              V.TOO_LARGE: 0, V.STALE: 3}
    assert intake.frames_dropped == 7 and intake.frames_ok == 6
    assert intake.last_good is last and intake.estimate_m == est
    assert intake.offer(blank, 1.0, slave_now_s=1.0) is not None  # a good frame showing nothing
    assert intake.misses["no_block"] == 1 and intake.misses["no_arm"] == 1
    assert intake.last_block_m == pytest.approx(0.06, abs=1e-3) and intake.estimate_m == est
    assert intake.calibration is not None  # kept from the earlier frames


def test_the_environment_localiser_uses_only_free_frames_rejects_outliers_and_follows_a_moved_block():
    loc = V.EnvironmentLocaliser(window=9, min_frames=3, outlier_m=0.003, contact_gap_m=0.002)
    assert loc.estimate_m is None and not loc.ready
    for k in range(5):
        assert loc.update(k, 0.0500 + 1e-4 * (k % 2), arm_m=0.02)
    assert loc.ready and loc.estimate_m == pytest.approx(0.05, abs=2e-4)
    assert not loc.update(5, 0.062, arm_m=0.062, in_contact=True)   # deflected, in contact
    assert not loc.update(6, 0.0505, arm_m=0.0495)                    # the arm is at the face
    assert not loc.update(7, None)
    assert not loc.update(8, 0.09)                                     # one wild estimate
    assert loc.rejected == {"contact": 1, "near_arm": 1, "missing": 1, "outlier": 1}
    assert loc.estimate_m == pytest.approx(0.05, abs=2e-4) and loc.n_frames == 5
    for k in range(3):  # the block really moved: consistent new estimates take over
        loc.update(10 + k, 0.0551 + 1e-4 * k)
    assert loc.estimate_m == pytest.approx(0.0552, abs=2e-4) and loc.relocations == 1


# ---- graphics–image fusion (Fig. 4) ---------------------------------------------------------

def _changed(a, b, uv, r=2):
    u, v = int(round(uv[0])), int(round(uv[1]))
    return bool(np.any(a[v - r:v + r + 1, u - r:u + r + 1] != b[v - r:v + r + 1, u - r:u + r + 1]))


def test_the_overlay_draws_the_virtual_arm_and_block_where_the_model_puts_them(cam, cal):
    img = frame_image(cam, 0.0, Scene(0.0, 0.05))
    g = V.SceneGeometry()
    for x_arm, x_block in ((0.01, 0.05), (0.03, 0.062)):
        out = V.draw_overlay(img.copy(), cal, x_arm, x_block, V.LIVE_COLOR, "live", rest_m=0.05)
        assert out.shape == img.shape and out.dtype == np.uint8
        assert _changed(out, img, cal.to_px(x_arm, 0.0))                          # tool pad's leading face
        assert _changed(out, img, cal.to_px(x_arm, 0.5 * g.pad_half_height_m))
        assert _changed(out, img, cal.to_px(x_block, 0.0))                        # block's contact face
        assert _changed(out, img, cal.to_px(x_block + g.block_length_m, 0.02))    # its back
        assert not _changed(out, img, cal.to_px(x_arm + 0.006, 0.0))              # nothing between
        assert not _changed(out, img, cal.to_px(x_block + 0.5 * g.block_length_m, 0.0), r=3)
        assert not _changed(out, img, cal.to_px(x_arm - 0.5 * g.pad_length_m, 0.03))
    both = V.fuse(img, cal, live=(0.01, 0.05), predicted=(0.02, 0.055), rest_m=0.05)
    assert not np.shares_memory(both, img)
    u, v = (int(round(c)) for c in cal.to_px(0.02, 0.0))
    assert tuple(both[v, u - 1:u + 2].max(axis=0)) != tuple(img[v, u - 1:u + 2].max(axis=0))
    magenta = np.all(np.abs(both.astype(int) - V.PREDICTED_COLOR) < 60, axis=2)
    cyan = np.all(np.abs(both.astype(int) - V.LIVE_COLOR) < 60, axis=2)
    assert magenta.sum() > 200 and cyan.sum() > 200
    assert np.array_equal(V.fuse(img, None, live=(0.01, 0.05)), img)


def test_overlay_error_is_zero_when_the_prediction_is_the_truth_and_equals_the_offset_when_shifted(cam, cal):
    x_a, x_b = 0.021, 0.05
    img = frame_image(cam, 2.0, Scene(x_a, x_b))
    e = V.overlay_error(img, cal, x_a, x_b)
    assert abs(e["arm_m"]) < 2e-4 and abs(e["block_m"]) < 2e-4
    assert abs(e["arm_px"]) < 0.5 and abs(e["block_px"]) < 0.5
    e = V.overlay_error(img, cal, x_a + 0.004, x_b - 0.01)
    assert e["arm_m"] == pytest.approx(0.004, abs=2e-4) and e["block_m"] == pytest.approx(-0.01, abs=2e-4)
    assert e["arm_px"] == pytest.approx(0.004 * cam.px_per_m, abs=0.5)
    assert e["block_px"] == pytest.approx(-0.01 * cam.px_per_m, abs=0.5)
    assert e["arm_px"] == pytest.approx(e["arm_m"] * cal.px_per_m)
    none = V.overlay_error(img, None, x_a, x_b)
    assert none["arm_m"] is None and none["block_px"] is None


def test_a_frame_is_matched_to_the_model_state_the_slave_was_answering_at_capture():
    hist = V.PredictionHistory(horizon_s=40.0, min_interval_s=0.005)
    for k in range(60_000):  # 60 s at 1 kHz; entries every 5 ms are kept
        t = k * 1e-3
        hist.record(t, 0.001 * t, 0.05)
    assert hist.at(30.0025) == pytest.approx((0.0300025, 0.05))
    assert hist.at(5.0) is None  # forgotten: beyond the horizon
    assert len(hist) <= 40.0 / 0.005 + 2
    clocks = V.SlaveClockMap()
    assert clocks.to_master(3.0) is None
    for k in range(30):  # slave clock 1000 s ahead; the state answers the master instant t_sent + cmd_age
        clocks.observe(1000.0 + k * 0.01, k * 0.01 + (0.0005 if k % 7 == 0 else 0.0))
    assert clocks.to_master(1000.5) == pytest.approx(0.5)


# ---- the camera ---------------------------------------------------------------------------------

def test_the_camera_is_deterministic_for_a_seed_with_noise_and_a_slow_lighting_change():
    scene = Scene(0.01, 0.05)
    a, b, other = SimCamera(seed=3), SimCamera(seed=3), SimCamera(seed=4)
    fa = a.render(1.5, scene)
    assert isinstance(fa.image_bgr, np.ndarray) and fa.image_bgr.shape == (H, W, 3) and fa.image_bgr.dtype == np.uint8
    assert fa.t_s == 1.5 and fa.position_m == 0.01
    assert np.array_equal(fa.image_bgr, b.render(1.5, scene).image_bgr)
    assert encode_jpeg(fa.image_bgr, 80) == encode_jpeg(b.render(1.5, scene).image_bgr, 80)
    assert not np.array_equal(fa.image_bgr, other.render(1.5, scene).image_bgr)
    quiet = SimCamera(seed=3, noise_std=0.0, lighting=0.0)
    q0, q1 = quiet.render(0.0, scene).image_bgr, quiet.render(4.0, scene).image_bgr
    assert np.array_equal(q0, q1)
    n0, n1 = a.render(0.0, scene).image_bgr.astype(int), a.render(1 / 30, scene).image_bgr.astype(int)
    assert 2.0 < np.std(n0[20:60, 20:200] - n1[20:60, 20:200]) < 12.0  # sensor noise, new each frame
    means = [a.render(t, scene).image_bgr.mean() for t in np.arange(0.0, 8.0, 0.5)]
    assert 3.0 < max(means) - min(means) < 40.0                        # mild lighting drift


def test_the_camera_is_due_once_per_frame_slot_and_skips_slots_it_missed():
    cam = SimCamera(fps=30.0, seed=0, noise_std=0.0)
    due = [k for k in range(1000) if cam.due(k * 1e-3)]
    assert len(due) == 30 and due[:3] == [0, 34, 67]
    assert cam.frames_due == 30 and cam.frames_skipped == 0
    assert cam.due(1.2) and cam.frames_skipped == 6  # slots 30..35 passed without a call
    assert not cam.due(1.21)


def test_the_master_and_the_slave_describe_the_same_calibration_target_and_scene():
    assert dataclasses.asdict(V.CalibrationTarget()) == dataclasses.asdict(C.CalibrationTarget())
    assert dataclasses.asdict(V.SceneGeometry()) == dataclasses.asdict(C.SceneGeometry())


def test_encode_jpeg_refuses_an_impossible_quality():
    with pytest.raises(ValueError):
        encode_jpeg(np.zeros((8, 8, 3), np.uint8), 0)


def test_a_calibrated_fixed_camera_can_be_rechecked_every_nth_frame(cam):
    img = frame_image(cam, 0.0, Scene(0.0, 0.05))
    cb = V.Calibrator(recheck_every=5)
    first = cb.update(img)
    for _ in range(9):
        assert cb.update(img) is not None
    assert cb.found == 2 and cb.skipped == 8 and cb.missed == 0
    assert cb.calibration.px_per_m == pytest.approx(first.px_per_m, rel=1e-4)
