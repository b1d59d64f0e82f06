"""Master-side vision in the networked master node (issue 4): real processes, short runs.

* a slave publishing camera frames and a master localising the object in them,
  holding its operator until the image has set the environment up, drawing the
  overlays into its recording and reporting the overlay error;
* bad frames (corrupt, truncated, wrong size, stale, not a wire message)
  published at a master by the test itself: dropped and counted, never a crash,
  whether the vision runs in a child process or a thread.

Every process is killed in a ``finally``; ports and robot ids are the test's own.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from common import wire
from common.shell.recording import read_recording, recording_info
from common.shell.zenoh_session import make_config
from tests.helpers.nodes import Proc, free_ports, processes, read_json, robot_id

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.network

TRUTH_REST_M = 0.05     # the paper scenario's environment.rest_position_m
APRIORI_REST_M = 0.06   # and what the master believes before the camera


def _ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def test_master_localises_the_object_in_slave_frames_holds_the_operator_and_records_the_overlays(tmp_path):
    (port,) = free_ports(1)
    robot = robot_id("mv")
    rec = tmp_path / "rec"
    with processes() as ps:
        slave = Proc("slave", ["--robot", robot, "--listen", _ep(port), "--frames", "10", "--status-every", "0",
                               "--duration", "40"], tmp_path)
        ps.append(slave)
        slave.wait_for("running", 30)
        master = Proc("master", ["--robot", robot, "--connect", _ep(port), "--status-every", "0", "--duration", "9",
                                 "--record", str(rec), "--wait-for-vision", "6"], tmp_path)
        ps.append(master)
        assert master.proc.wait(timeout=60) == 0, master.text()[-3000:]
        slave.interrupt()
    text = master.text()
    assert "from the camera" in text, text[-3000:]
    st = read_json(rec / "master_stats.json")
    v = st["vision"]
    assert v["mode"] == "process"
    assert v["frames_ok"] >= 40, v                    # ~9 s at 10 frames/s, less the start-up
    assert v["frames_dropped_total"] <= 2 and v["errors"] == 0, v
    assert v["vision_updates"] >= 1
    # the object's rest position from the image: within 1 mm of the truth, the a-priori belief 10 mm off
    assert abs(v["vision_estimate_m"] - TRUTH_REST_M) < 1e-3, v
    assert abs(APRIORI_REST_M - TRUTH_REST_M) >= 1e-2 - 1e-12
    # the operator was held until then: the handle leaves home only after the camera set the model up
    log = np.load(rec / "master_log.npz")
    t, x_m, env = log["t"], log["x_m"], log["env_rest_m"]
    moved = np.flatnonzero(np.abs(x_m) > 1e-3)
    assert len(moved), "the operator never moved"
    t_move = t[moved[0]]
    t_vision = t[np.flatnonzero(np.abs(env - APRIORI_REST_M) > 1e-4)[0]]
    assert t_vision < t_move, (t_vision, t_move)
    # overlaid frames in the recording, as foxglove.CompressedImage
    info = recording_info(rec / "master.mcap")
    topic = f"teleop/{robot}/overlay"
    assert info["schemas"].get(topic) == "foxglove.CompressedImage", info["schemas"]
    imgs = [r for r in read_recording(rec / "master.mcap", [topic])]
    assert len(imgs) >= 5
    assert imgs[0].jpeg[:2] == b"\xff\xd8" and "arm_px" in imgs[-1].msg
    # per-frame overlay errors for the demo's metrics: time-matched error small once corrected
    frames = json.loads((rec / "master_frames.json").read_text())["frames"]
    assert len(frames) == v["overlays"]
    late = [(f["capture_master_t_s"], abs(f["error"]["block_px"])) for f in frames
            if f["corrected"] and f["error"]["block_px"] is not None and f["capture_master_t_s"] is not None]
    # between the camera's update of the model and the operator's first move the block is at rest and the
    # corrected overlay sits on it (0.00-0.04 px); while it moves, a frame mis-timed by dt is off by the block's
    # speed x dt: 1.3-3.0 px on a quiet machine, and on a loaded one (fresh-clone make test 12-25, loops late
    # 0.8 ms median) 1-4 px, one 9.6 px, which made the median of all the corrected frames 1.04 px (the bound was
    # 1.0). Against the a-priori model's 24.5 px the correction is judged on each phase
    still = [e for tc, e in late if t_vision <= tc < t_move]
    moving = [e for tc, e in late if tc >= t_move]
    assert len(still) >= 5 and float(np.median(still)) < 0.5, late
    assert not moving or float(np.median(moving)) < 6.0, late


def _state(seq: int, t: float) -> bytes:
    return wire.encode("state", seq=seq, t=t, x_s=0.0, xd_s=0.0, f_s=0.0, motor_N=0.0, cmd_seq=-1, cmd_age_s=0.0,
                       in_contact=False, contact_position_m=None, watchdog="idle", limits=0)


def _frame(seq: int, t: float, jpeg: bytes, w: int = 640, h: int = 480) -> bytes:
    return wire.encode("frame", seq=seq, t=t, jpeg=jpeg, width=w, height=h, quality=80, capture_t=t, x_s=0.0,
                       f_s=0.0)


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_bad_frames_are_dropped_and_counted_never_a_crash(tmp_path, mode):
    import cv2

    from slave.camera import SimCamera, encode_jpeg

    cam = SimCamera(fps=10, seed=3)
    good = [encode_jpeg(cam.render_image(0.1 * i, 0.0, 0.05, 0.05)) for i in range(3)]
    small = encode_jpeg(cv2.resize(cam.render_image(0.0, 0.0, 0.05, 0.05), (320, 240)))
    (port,) = free_ports(1)
    robot = robot_id("bad")
    stats = tmp_path / "master.json"
    conf = make_config(listen=[_ep(port)])
    with processes() as ps, zenoh.open(conf) as session:
        pub_state = session.declare_publisher(wire.key(robot, "state"))
        pub_frame = session.declare_publisher(wire.key(robot, "frame"))
        master = Proc("master", ["--robot", robot, "--connect", _ep(port), "--status-every", "0", "--duration", "30",
                                 "--stats", str(stats), "--vision-worker", mode], tmp_path)
        ps.append(master)
        master.wait_for("running", 30)
        slave_t = 100.0
        seq = 0
        pub_state.put(_state(0, slave_t))
        time.sleep(0.5)
        pub_frame.put(_frame(0, slave_t - 0.1, good[2]))  # a first good frame starts the vision process
        time.sleep(4.0)
        sent = [
            _frame(0, slave_t, good[0]),                          # good
            _frame(1, slave_t + 0.1, good[1][: len(good[1]) // 2]),  # truncated transfer
            _frame(2, slave_t + 0.2, small, 320, 240),           # wrong size
            _frame(3, slave_t + 0.3, b"\x00\x01not a jpeg at all" * 10),  # not a JPEG
            _frame(4, slave_t - 50.0, good[2]),                  # captured 50 s before the newest state: stale
            b"\x93\x01\x02\x03 not msgpack map",                  # not a wire message
            _frame(5, slave_t + 0.4, good[1]),                   # good again
        ]
        for payload in sent:
            seq += 1
            pub_state.put(_state(seq, slave_t))                  # the slave's clock as the master knows it
            pub_frame.put(payload)
            time.sleep(0.5)                                      # one at a time: nothing superseded in the ring
        time.sleep(1.0)
        assert master.proc.poll() is None, master.text()[-3000:]
        assert master.interrupt() == 0
    st = read_json(stats)
    v = st["vision"]
    assert v["mode"] == mode
    assert v["frames_rx"] == len(sent) + 1, v
    assert v["ring_dropped"] == 0, v
    d = v["frames_dropped"]
    assert d["truncated"] == 1 and d["wrong_size"] == 1 and d["not_jpeg"] == 1 and d["stale"] == 1, v
    assert v["wire_rejected"] == 1 and v["errors"] == 0, v
    assert v["frames_ok"] == 3 and v["overlays"] == 3, v
    assert v["frames_dropped_total"] == 5
