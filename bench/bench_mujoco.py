"""The MuJoCo back-end's cost (issue 14), each figure next to its reference measured in the same run.

* ``step_read``: one servo period of hardware work, ``hw.read(t)`` + ``hw.write(t, f)`` (the engine stepping
  1 ms in its fixed 0.25 ms steps, the touch sensor read, the encoder quantised), for the MuJoCo back-end and the
  simulated back-end, interleaved in batches of 1000 periods; the motor force is a 0.5 Hz sine pushing the arm
  into the block and out again (contact on and off). Median and p99 per period, µs.
* ``loops``: the slave node's 1 kHz loop lateness with ``--hardware mujoco`` and with the simulated back-end,
  each with a master connected over loopback Zenoh, next to a bare ``PeriodicLoop`` started at the same time
  (the method of bench_loops.py). Goal: slave p99 <= 1.25x the bare loop's.
* ``render``: one camera frame, render + JPEG encode (quality 80), MuJoCo's renderer (EGL; Mesa's software
  EGL on a machine without GPU) against the built-in renderer (slave/camera.py), at 320x240 and 640x480;
  interleaved, median ms.
* ``master_vision``: the master's work per frame (decode + calibrate + localise block and arm) on MuJoCo frames
  (homography, grid target) against built-in frames (flat model), interleaved, median ms.

    .venv/bin/python bench/bench_mujoco.py [--seconds 20] [--skip-loops]

Prints one JSON line per figure.
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from _nodes import BareLoop, Node, emit, free_ports, loop_fields, machine, wait_running, workdir  # noqa: E402


def _pct(v: list[float], q: float) -> float:
    v = sorted(v)
    return v[min(len(v) - 1, int(q * (len(v) - 1) + 0.5))]


def step_read(periods: int = 20000, batch: int = 1000) -> list[dict]:
    from common.app import scenario as scenario_mod
    from common.app.build import hardware_from

    hws = {}
    for name in ("simulated", "mujoco"):
        sc = scenario_mod.load("paper", {"hardware.backend": name})
        hw = hardware_from(sc).hw
        hw.configure()
        hw.activate()
        hws[name] = [hw, 0, []]  # hardware, period index, samples (µs)
    pc = time.perf_counter_ns
    while hws["mujoco"][1] < periods:
        for name, st in hws.items():
            hw, i0, samples = st
            for i in range(i0, i0 + batch):
                t = i * 1e-3
                f = 6.0 * math.sin(2 * math.pi * 0.5 * t) + 2.0
                a = pc()
                hw.read(t)
                hw.write(t, f)
                samples.append((pc() - a) / 1e3)
            st[1] = i0 + batch
    out = []
    ref = _pct(hws["simulated"][2], 0.5)
    for name, (_hw, _i, s) in hws.items():
        d = {"bench": "mujoco", "figure": "step_read", "backend": name, "periods": len(s),
             "median_us": round(_pct(s, 0.5), 2), "p99_us": round(_pct(s, 0.99), 2)}
        if name == "mujoco":
            d["median_vs_simulated"] = round(_pct(s, 0.5) / ref, 2)
        out.append(d)
    return out


def loops(seconds: float) -> list[dict]:
    out = []
    for backend in ("mujoco", "simulated"):
        wd = workdir("mujoco-loops")
        (port,) = free_ports(1)
        ep = f"tcp/127.0.0.1:{port}"
        nodes = []
        try:
            nodes.append(Node("slave", ["--robot", "mj", "--listen", ep, "--status-every", "0", "--hardware", backend], wd))
            nodes.append(Node("master", ["--robot", "mj", "--connect", ep, "--status-every", "0"], wd))
            nodes.append(BareLoop(wd, "bare", catch_up=True))
            wait_running(nodes)
            time.sleep(2.0)
            for n in nodes:
                n.reset_stats()
            time.sleep(seconds)
            res = {n.name: n.stop() for n in nodes}
        finally:
            for n in nodes:
                n.kill()
        bare = res["bare"]
        slave = res["slave"].get("loop", {})
        d = {"bench": "mujoco", "figure": "loops", "backend": backend, "slave": loop_fields(slave),
             "bare": loop_fields(bare)}
        if slave.get("p99_ms") and bare.get("p99_ms"):
            d["p99_vs_bare"] = round(slave["p99_ms"] / bare["p99_ms"], 2)
            d["missed_minus_bare"] = slave["missed"] - bare["missed"]
        out.append(d)
    return out


def render(frames: int = 40) -> list[dict]:
    from slave.camera import SimCamera, encode_jpeg
    from slave.mujoco_camera import MujocoCamera, gl_available

    why = gl_available()
    if why is not None:
        return [{"bench": "mujoco", "figure": "render", "skipped": why}]
    out = []
    for w, h in ((320, 240), (640, 480)):
        cams = {"mujoco": MujocoCamera(width=w, height=h), "builtin": SimCamera(width=w, height=h, seed=1)}
        times = {k: [] for k in cams}
        for i in range(frames + 3):
            xa = 0.03 + 0.02 * math.sin(i / 5)
            for k, c in cams.items():
                a = time.perf_counter()
                encode_jpeg(c.render_image(i / 30, xa, max(0.05, xa), 0.05), 80)
                if i >= 3:  # the first frames warm caches up
                    times[k].append((time.perf_counter() - a) * 1e3)
        ref = _pct(times["builtin"], 0.5)
        for k, v in times.items():
            d = {"bench": "mujoco", "figure": "render", "renderer": k, "size": f"{w}x{h}", "frames": len(v),
                 "median_ms": round(_pct(v, 0.5), 2), "p99_ms": round(_pct(v, 0.99), 2)}
            if k == "mujoco":
                d["median_vs_builtin"] = round(_pct(v, 0.5) / ref, 1)
            out.append(d)
        cams["mujoco"].close()
    return out


def master_vision(frames: int = 30) -> list[dict]:
    """Master side per frame: decode + calibrate + localise block and arm, MuJoCo frames (homography from the
    grid target, searched in the whole image every frame) against built-in frames (flat model, tracked)."""
    from master.vision import CalibrationTarget, Calibrator, decode_frame, localise_arm_tip, localise_block
    from common.app.build import MUJOCO_TARGET_ROWS_M
    from slave.camera import SimCamera, encode_jpeg
    from slave.mujoco_camera import MujocoCamera, gl_available

    if gl_available() is not None:
        return []
    out = []
    for w, h in ((320, 240), (640, 480)):
        src = {"mujoco": (MujocoCamera(width=w, height=h), CalibrationTarget(rows_below_axis_m=MUJOCO_TARGET_ROWS_M)),
               "builtin": (SimCamera(width=w, height=h, seed=1), CalibrationTarget())}
        jpegs = {k: [encode_jpeg(c.render_image(i / 30, 0.03 + 0.02 * math.sin(i / 5), 0.05, 0.05), 80)
                     for i in range(frames)] for k, (c, _t) in src.items()}
        cal = {k: Calibrator(t) for k, (_c, t) in src.items()}
        times = {k: [] for k in src}
        for i in range(frames):
            for k in src:
                a = time.perf_counter()
                img = decode_frame(jpegs[k][i], (h, w))
                c = cal[k].update(img)
                localise_block(img, c)
                localise_arm_tip(img, c)
                times[k].append((time.perf_counter() - a) * 1e3)
        ref = _pct(times["builtin"], 0.5)
        for k, v in times.items():
            d = {"bench": "mujoco", "figure": "master_vision", "frames_from": k, "size": f"{w}x{h}",
                 "median_ms": round(_pct(v, 0.5), 2), "p99_ms": round(_pct(v, 0.99), 2)}
            if k == "mujoco":
                d["median_vs_builtin"] = round(_pct(v, 0.5) / ref, 1)
            out.append(d)
        src["mujoco"][0].close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="loop measurement per back-end (s)")
    ap.add_argument("--skip-loops", action="store_true")
    a = ap.parse_args()
    emit({"bench": "mujoco", "figure": "machine", **machine()})
    for d in step_read():
        emit(d)
    for d in render():
        emit(d)
    for d in master_vision():
        emit(d)
    if not a.skip_loops:
        for d in loops(a.seconds):
            emit(d)


if __name__ == "__main__":
    main()
