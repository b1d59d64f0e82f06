"""`teleop demo --hardware mujoco`: slave, netem and master over Zenoh, the slave's world and camera in MuJoCo.

Skips with one line when the ``mujoco`` extra is missing or no offscreen GL is available.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before the first import: the camera needs offscreen GL
pytest.importorskip("mujoco", reason="mujoco not installed (pip install -e '.[mujoco]')")

from slave.mujoco_camera import gl_available  # noqa: E402
from tests.helpers.nodes import ROOT, robot_id  # noqa: E402


@pytest.mark.slow
def test_demo_over_zenoh_on_mujoco_identifies_the_block_and_localises_it_in_mujoco_frames(tmp_path):
    why = gl_available()
    if why is not None:
        pytest.skip(why)
    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "common.app.cli", "demo", "--hardware", "mujoco", "--delay", "1", "--duration", "45",
           "--out", str(out), "--quiet", "--no-plots", "--robot", robot_id("mjdemo"), "--no-console"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["truth"] == {"mass": 0.4, "damping": 5.0, "stiffness": 500.0}  # the slave ran the MJCF
    # lock-step over MuJoCo: 2.3 % of the peak (tests/sim); real time adds late periods and transport jitter
    # (measured here 1.5 % on a lightly loaded machine, 5.3 % at load 20 on 2 cores): the bound allows twice
    # the lock-step goal, as tests/nodes/test_nodes.py allows the simulated demo 0.15 N or 50 % over its sim
    assert m["force_rms_error_N"] <= 0.10 * m["force_peak_N"]
    assert abs(m["params"]["stiffness"] - 499.4) < 0.05 * 499.4
    v = m["vision"]
    assert v["frames_ok"] > 50
    assert v["rest_position_error_m"] < 1e-3 < v["apriori_rest_position_error_m"]
    o = m["overlay_error_px"]
    assert o["after"] < 0.25 * o["before"]
