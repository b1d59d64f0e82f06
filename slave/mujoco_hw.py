"""MuJoCo back-end of :class:`slave.hal.Hardware`: the remote site in a physics engine.

The arm, the environment object, their contact and the camera live in an MJCF scene (``slave/scenes/rig.xml``
by default); a *mapping* (``slave/scenes/rig.toml``, or the user's own) names its parts, so a user's scene works
without code changes:

* ``arm_joint``: the arm's slide joint along the contact axis; the encoder reads the tool face's position along
  the joint axis, ``x = qpos + tip0`` (``tip0``: the face of ``tool_geom`` at qpos = 0), quantised as the
  simulated encoder;
* ``actuator``: the motor on ``arm_joint`` (control = motor force, N; clamped to the scenario's arm force limit);
* ``force_sensor``: a MuJoCo ``touch`` sensor at the tool (normal contact force, N); the reading gets the
  simulated sensor's bias, white noise, outliers and saturation (:class:`slave.simulated.SensorParams`);
* ``block_body`` / ``block_joint`` / ``block_geom``: the environment object; ``truth()`` reports the MJCF's
  nominal mass (the body's subtree mass), damping and stiffness of ``block_joint``;
* ``camera``: the camera rendered by :class:`slave.mujoco_camera.MujocoCamera`.

The engine advances in the MJCF's fixed time step (``option timestep``) to the time each ``read`` asks; the last
motor command holds between writes. The drive's watchdog and holding brake behave as the simulated back-end's:
no command for ``arm.drive_timeout_s`` switches the torque off and a viscous brake (``brake_Ns_m``, limited to
``brake_force_N``) engages, evaluated every engine step. The scenario's ``arm.load_N`` is applied as a constant
generalised force opposing +x (an unmodelled load, as in the simulated back-end).

Time is an argument; nothing here reads a clock.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from common.physics import ArmParams

from .hal import CameraFrame, DriveWatchdogMixin, Lifecycle, SensorReading
from .simulated import SensorParams

MAPPING_KEYS = ("arm_joint", "actuator", "force_sensor", "tool_geom", "block_body", "block_joint", "block_geom",
                "camera")


def import_mujoco():
    """``import mujoco`` with ``MUJOCO_GL=egl`` unless the environment chose: the GL platform is fixed at the
    first import, and the camera (slave/mujoco_camera.py) needs an offscreen one (Mesa's EGL works without GPU)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    return mujoco


class SceneError(ValueError):
    """The MJCF or its mapping is unusable; the message says which part."""


def shipped_scene() -> tuple[str, str]:
    """Paths of the shipped rig scene and its mapping."""
    d = resources.files("slave") / "scenes"
    return str(d / "rig.xml"), str(d / "rig.toml")


@dataclass(frozen=True)
class Mapping:
    arm_joint: str = "arm_x"
    actuator: str = "motor"
    force_sensor: str = "tool_force"
    tool_geom: str = "tool"
    block_body: str = "block"
    block_joint: str = "block_x"
    block_geom: str = "block_face"
    camera: str = "side"

    @classmethod
    def load(cls, path: str | Path) -> "Mapping":
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise SceneError(f"mapping {path}: {e}") from None
        data = data.get("mapping", data)
        unknown = sorted(set(data) - set(MAPPING_KEYS))
        if unknown:
            raise SceneError(f"mapping {path}: unknown key {unknown[0]!r}; expected {', '.join(MAPPING_KEYS)}")
        if any(not isinstance(v, str) for v in data.values()):
            raise SceneError(f"mapping {path}: every value must be a name (string)")
        return cls(**data)


def _half_extent_along(model, data, geom_id: int, axis: np.ndarray) -> float:
    """Half the extent of a geom along a world axis (from its local bounding box)."""
    R = data.geom_xmat[geom_id].reshape(3, 3)
    local = R.T @ axis
    half = model.geom_aabb[geom_id][3:]
    return float(np.abs(local) @ half)


class _PhysicsView:
    """What the loop records and the camera draws (``x_a``, ``v_a``, ``x_b``, ``rest_position_m``,
    ``contact_force_N``), read from the engine's state: the same names as ``common.physics``."""

    __slots__ = ("_hw",)

    def __init__(self, hw: "MujocoHardware"):
        self._hw = hw

    @property
    def x_a(self) -> float:
        h = self._hw
        return float(h.data.qpos[h._qa]) + h.tip0_m

    @property
    def v_a(self) -> float:
        h = self._hw
        return float(h.data.qvel[h._va])

    @property
    def x_b(self) -> float:
        h = self._hw
        return float(h.data.qpos[h._qb]) + h.rest_position_m

    @property
    def rest_position_m(self) -> float:
        return self._hw.rest_position_m

    @property
    def contact_force_N(self) -> float:
        h = self._hw
        return float(h.data.sensordata[h._sens])

    @property
    def deflection_m(self) -> float:
        return self.x_b - self.rest_position_m


class MujocoHardware(DriveWatchdogMixin):
    """Arm + motor + sensors + environment in MuJoCo, advanced to the time asked."""

    def __init__(self, arm: ArmParams, sensors: SensorParams, scene: str | Path | None = None,
                 mapping: Mapping | str | Path | None = None, *, seed: int = 0, x0_m: float = 0.0, camera=None):
        mujoco = import_mujoco()
        arm.validate()
        sensors.validate()
        if scene is None:
            scene, default_map = shipped_scene()
            mapping = default_map if mapping is None else mapping
        if mapping is None:
            mapping = Mapping()
        elif not isinstance(mapping, Mapping):
            mapping = Mapping.load(mapping)
        self.scene_path = str(scene)
        self.mapping = mapping
        try:
            self.model = mujoco.MjModel.from_xml_path(str(scene))
        except (ValueError, OSError) as e:
            raise SceneError(f"scene {scene}: {str(e).strip().splitlines()[0]}") from None
        self.data = mujoco.MjData(self.model)
        self._mj = mujoco
        m = self.model
        obj = mujoco.mjtObj

        def ident(kind, name, what):
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise SceneError(f"scene {scene}: mapping names {what} {name!r}, which the scene does not have")
            return i

        ja = ident(obj.mjOBJ_JOINT, mapping.arm_joint, "arm_joint")
        jb = ident(obj.mjOBJ_JOINT, mapping.block_joint, "block_joint")
        for j, what in ((ja, "arm_joint"), (jb, "block_joint")):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_SLIDE:
                raise SceneError(f"scene {scene}: {what} must be a slide joint")
        self._act = ident(obj.mjOBJ_ACTUATOR, mapping.actuator, "actuator")
        s = ident(obj.mjOBJ_SENSOR, mapping.force_sensor, "force_sensor")
        if m.sensor_type[s] != mujoco.mjtSensor.mjSENS_TOUCH:
            raise SceneError(f"scene {scene}: force_sensor {mapping.force_sensor!r} must be a touch sensor")
        self._sens = int(m.sensor_adr[s])
        self._tool = ident(obj.mjOBJ_GEOM, mapping.tool_geom, "tool_geom")
        self._block_geom = ident(obj.mjOBJ_GEOM, mapping.block_geom, "block_geom")
        self._block_body = ident(obj.mjOBJ_BODY, mapping.block_body, "block_body")
        self.camera_id = ident(obj.mjOBJ_CAMERA, mapping.camera, "camera")
        self._qa, self._va = int(m.jnt_qposadr[ja]), int(m.jnt_dofadr[ja])
        self._qb, self._vb = int(m.jnt_qposadr[jb]), int(m.jnt_dofadr[jb])
        self._ja, self._jb = ja, jb
        # geometry along the contact axis at qpos = 0
        mujoco.mj_kinematics(m, self.data)
        axis = self.data.xaxis[ja].copy()
        self.axis = axis / np.linalg.norm(axis)
        self.tip0_m = float(self.data.geom_xpos[self._tool] @ self.axis) + _half_extent_along(m, self.data, self._tool, self.axis)
        self.rest_position_m = (float(self.data.geom_xpos[self._block_geom] @ self.axis)
                                - _half_extent_along(m, self.data, self._block_geom, self.axis))
        self.h_s = float(m.opt.timestep)
        self.sensors = sensors
        self.arm_design = ArmParams(mass_kg=float(m.body_subtreemass[m.jnt_bodyid[ja]] + m.dof_armature[self._va]),
                                    damping_Ns_m=float(m.dof_damping[self._va]), load_N=arm.load_N,
                                    force_limit_N=arm.force_limit_N, drive_timeout_s=arm.drive_timeout_s,
                                    brake_Ns_m=arm.brake_Ns_m, brake_force_N=arm.brake_force_N)
        self.data.qpos[self._qa] = x0_m - self.tip0_m
        self.data.qfrc_applied[self._va] = -arm.load_N
        mujoco.mj_forward(m, self.data)
        self.physics = _PhysicsView(self)
        self._rng = np.random.default_rng(seed)
        self._noise = self._rng.standard_normal(4096).tolist()
        self._noise_i = 0
        self._t: float | None = None
        self._steps = 0          # engine steps since the first read
        self._init_drive(arm)
        self.camera = camera
        self.state = Lifecycle.UNCONFIGURED

    # ---- what the report compares with ---------------------------------------
    def truth(self) -> dict[str, float]:
        m = self.model
        return {"mass": float(m.body_subtreemass[self._block_body] + m.dof_armature[self._vb]),
                "damping": float(m.dof_damping[self._vb]), "stiffness": float(m.jnt_stiffness[self._jb])}

    # ---- the servo's side -----------------------------------------------------
    def _set_motor(self, f: float) -> None:
        lim = self._arm.force_limit_N
        self.data.ctrl[self._act] = lim if f > lim else (-lim if f < -lim else f)

    def _step(self, n: int) -> None:
        if n > 0:
            self._mj.mj_step(self.model, self.data, n)
            self._steps += n

    def read(self, t_s: float) -> SensorReading:
        if self._t is None:
            self._t, self._t0 = t_s, t_s
        if t_s > self._t:
            target = int(round((t_s - self._t0) / self.h_s))
            if self.state is not Lifecycle.ACTIVE or self._t_write is None:
                self._set_motor(0.0)
                self._step(target - self._steps)
            else:
                self._advance_driven(t_s, target)
            self._t = t_s
        s = self.sensors
        q = s.encoder_resolution_m
        xa = float(self.data.qpos[self._qa]) + self.tip0_m
        x = round(xa / q) * q if q > 0 else xa
        i = self._noise_i
        if i >= len(self._noise):
            self._noise = self._rng.standard_normal(4096).tolist()
            i = 0
        self._noise_i = i + 1
        f = float(self.data.sensordata[self._sens]) + s.force_bias_N + s.force_noise_N * self._noise[i]
        if s.outlier_rate and self._rng.random() < s.outlier_rate:
            f += s.outlier_N if self._rng.random() < 0.5 else -s.outlier_N
        r = s.force_range_N
        f = r if f > r else (-r if f < -r else f)
        return SensorReading(t_s, x, f)

    def _advance_driven(self, t_s: float, target: int) -> None:
        """Step to ``target`` with the last command; past the drive timeout, torque off and the brake on."""
        a = self._arm
        off = int(math.floor((self._t_write + a.drive_timeout_s - self._t0) / self.h_s + 1e-9))
        self._set_motor(self._motor)
        if target <= off:
            self._step(target - self._steps)
            return
        self._step(off - self._steps)
        self._trip()
        d, va = self.data, self._va
        while self._steps < target:
            self._set_motor(self._brake_force(float(d.qvel[va])))
            self._step(1)

    def capture(self, t_s: float) -> CameraFrame | None:
        if self.camera is None:
            return None
        return CameraFrame(t_s, self.camera.render_data(self.data), self.physics.x_a)
