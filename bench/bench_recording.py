"""Recorder write cost, file size, read speed and SIGKILL loss (see docs/performance.md, Recording).

    .venv/bin/python bench/bench_recording.py
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import json, os, signal, struct, subprocess, sys, tempfile, time
from common.shell.recording import Recorder, read_recording
def state(k):
    return {"v": 1, "seq": k, "echo_seq": k - 3, "t_slave_s": 1e-3 * k, "x_s_m": 1e-3 * k, "v_s_m_s": 0.01,
            "f_e_N": 1.25, "tau_Nm": 0.3, "contact": False, "theta": [1.0, 2.0, 3.0, 4.0]}  # 180 B of JSON
def write(compression, topics, n, chunk_size=64 * 1024):
    path = os.path.join(tempfile.mkdtemp(), "b.mcap"); steps = []
    with Recorder(path, node="b", clock="virtual", compression=compression, chunk_size=chunk_size) as rec:
        for k in range(n):
            a = time.perf_counter()
            for i in range(topics):
                rec.write(f"teleop/r1/t{i}", k * 1e-3, state(k))
            steps.append(time.perf_counter() - a)
    m = n * topics; total = sum(steps); steps.sort()
    a = time.perf_counter(); sum(1 for _ in read_recording(path)); rd = time.perf_counter() - a
    print(json.dumps({"bench": "write", "compression": compression, "chunk_size": chunk_size, "topics_at_1kHz": topics,
        "us_per_message": round(total / m * 1e6, 2), "step_p50_us": round(steps[n // 2] * 1e6, 1),
        "step_p99_9_us": round(steps[int(n * 0.999)] * 1e6), "bytes_per_message": round(os.path.getsize(path) / m, 1),
        "read_messages_per_s": round(m / rd)}))
for c in ("zstd", "lz4", "none"):
    write(c, 1, 100_000)
write("zstd", 4, 50_000)
write("zstd", 4, 50_000, chunk_size=4 << 20)
frames = [os.urandom(50_000) for _ in range(600)]  # incompressible, like JPEG
path = os.path.join(tempfile.mkdtemp(), "i.mcap")
with Recorder(path, node="b", clock="virtual") as rec:
    a = time.perf_counter()
    for k, f in enumerate(frames):
        rec.write_image("teleop/r1/frame", k / 30, f, "camera", {"seq": k})
    dt = time.perf_counter() - a
print(json.dumps({"bench": "write_image", "jpeg_bytes": 50_000, "us_per_image": round(dt / 600 * 1e6),
                  "file_bytes_per_image": round(os.path.getsize(path) / 600)}))
# camera-like JPEG frames (a smooth 640x480 scene with sensor noise, quality 80, as the master's overlays): the CPU
# time of the writing thread per image, median, which is what a thread beside a 1 kHz loop holds the GIL for
import base64
import cv2
import numpy as np
rng = np.random.default_rng(2)
yy, xx = np.mgrid[0:480, 0:640]
cam = []
for i in range(200):
    img = 120 + 60 * np.sin(xx / (30 + i % 7)) * np.cos(yy / 40) + rng.normal(0, 6, (480, 640))
    cam.append(cv2.imencode(".jpg", np.clip(np.dstack([img, 0.9 * img, 0.8 * img]), 0, 255).astype(np.uint8),
                            [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes())
path = os.path.join(tempfile.mkdtemp(), "c.mcap")
cpu = []
with Recorder(path, node="b", clock="virtual") as rec:
    for rep in range(3):
        for k, f in enumerate(cam):
            a = time.thread_time()
            rec.write_image("teleop/r1/overlay", rep * 10 + k / 30, f, "camera", {"seq": k, "err_px": 0.3})
            cpu.append(time.thread_time() - a)
cpu.sort()
print(json.dumps({"bench": "write_image_camera", "jpeg_bytes_median": int(np.median([len(f) for f in cam])),
                  "frames_with_NaN_in_base64": sum("NaN" in base64.b64encode(f).decode() for f in cam),
                  "frames": len(cam), "cpu_us_per_image_p50": round(cpu[len(cpu) // 2] * 1e6),
                  "cpu_us_per_image_p90": round(cpu[int(0.9 * len(cpu))] * 1e6)}))

CHILD = """
import mmap, struct, sys
from common.shell.recording import Recorder
with open(sys.argv[2], "r+b") as f:
    shared = mmap.mmap(f.fileno(), 8)
with Recorder(sys.argv[1], node="slave", clock="virtual", flush_interval_s=0.5) as rec:
    k = 0
    while True:
        rec.write("teleop/r1/state", k * 1e-3, {"seq": k, "x_s_m": 1e-3 * k, "theta": [1.0, 2.0, 3.0]})
        shared[:8] = struct.pack("<d", k * 1e-3)
        k += 1
"""
losses = []
for i in range(20):
    d = tempfile.mkdtemp(); path = os.path.join(d, "k.mcap"); prog = os.path.join(d, "p")
    open(prog, "wb").write(struct.pack("<d", -1.0))
    c = subprocess.Popen([sys.executable, "-c", CHILD, path, prog])
    at = 0.5 + 0.37 * i
    while struct.unpack("<d", open(prog, "rb").read())[0] < at:
        time.sleep(0.0005)
    os.kill(c.pid, signal.SIGKILL); c.wait()
    last = struct.unpack("<d", open(prog, "rb").read())[0]
    losses.append(last - max(r.t_s for r in read_recording(path)))
losses.sort()
print(json.dumps({"bench": "sigkill", "kills": 20, "flush_interval_s": 0.5, "loss_s_min": round(losses[0], 3),
                  "loss_s_median": round(losses[10], 3), "loss_s_max": round(losses[-1], 3)}))
