"""Camera frames of a MuJoCo scene, from MuJoCo's own renderer (offscreen, EGL by default).

:class:`MujocoCamera` has the interface of :class:`slave.camera.SimCamera` that the camera paths use
(``due``, ``render_image(t, x_arm, x_block, rest)``, ``width``, ``height``): it loads the same scene and mapping
as the back-end, poses its own copy of the model from the positions it is given (arm tip, block face: what the
servo loop wrote last) and renders the mapping's camera. So it runs where the scene file is, in the lock-step sim
or in the slave's camera child process, without sharing the engine's state across processes.

``MUJOCO_GL`` is set to ``egl`` unless the environment chose (Mesa's software EGL works without a GPU:
~58 ms for 640x480 on the development machine, see docs/performance.md). :func:`gl_available` says whether a
context can be made here (the tests skip on it).
"""

from __future__ import annotations

import math
import os

import numpy as np

from common.physics import ArmParams

from .mujoco_hw import MujocoHardware, import_mujoco
from .simulated import SensorParams


def _mujoco():
    return import_mujoco()


_PROBE = """
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
r = mujoco.Renderer(m, 8, 8)
r.render()
"""
_gl_probe: list = []


def gl_available() -> str | None:
    """None when an offscreen GL context works here, else one line saying why not.

    Probed once in a child process: a GL platform that is missing can abort the process that tries it.
    """
    if not _gl_probe:
        import subprocess
        import sys

        try:
            r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=60)
            why = None if r.returncode == 0 else ((r.stderr.strip().splitlines() or ["exit %d" % r.returncode])[-1])
        except (OSError, subprocess.TimeoutExpired) as e:
            why = str(e)
        _gl_probe.append(None if why is None else
                         f"no offscreen GL for MuJoCo (MUJOCO_GL={os.environ.get('MUJOCO_GL', 'egl')}): {why}")
    return _gl_probe[0]


class MujocoCamera:
    """Renders the scene's mapped camera at the given arm and block positions (BGR uint8, height x width)."""

    def __init__(self, scene: str | None = None, mapping=None, *, width: int = 640, height: int = 480,
                 fps: float = 30.0):
        mujoco = _mujoco()
        # the same scene and mapping as the back-end: positions, offsets and names come from one place
        self._hw = MujocoHardware(ArmParams(), SensorParams(), scene, mapping)
        m = self._hw.model
        if m.vis.global_.offwidth < width or m.vis.global_.offheight < height:
            m.vis.global_.offwidth = max(width, m.vis.global_.offwidth)
            m.vis.global_.offheight = max(height, m.vis.global_.offheight)
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self._mj = mujoco
        self._renderer = mujoco.Renderer(m, self.height, self.width)
        self._last_frame = -1

    def frame_number(self, t_s: float) -> int:
        return int(math.floor(t_s * self.fps + 1e-9))

    def due(self, t_s: float) -> bool:
        """True once per frame slot of 1/fps."""
        n = self.frame_number(t_s)
        if n > self._last_frame:
            self._last_frame = n
            return True
        return False

    def render_image(self, t_s: float, x_arm_m: float, x_block_m: float, rest_position_m: float | None = None) -> np.ndarray:
        hw = self._hw
        d = hw.data
        d.qpos[hw._qa] = x_arm_m - hw.tip0_m
        d.qpos[hw._qb] = x_block_m - hw.rest_position_m
        self._mj.mj_kinematics(hw.model, d)
        r = self._renderer
        r.update_scene(d, camera=hw.camera_id)
        rgb = r.render()
        return np.ascontiguousarray(rgb[:, :, ::-1])

    def close(self) -> None:
        self._renderer.close()
