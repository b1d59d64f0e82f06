"""The slave's hardware back-ends, chosen by name (``[hardware] backend`` in the scenario, ``--hardware``).

``hardware_from(sc)`` builds the back-end a scenario names: ``"simulated"`` (``slave.simulated``, the default)
or ``"mujoco"`` (``slave.mujoco_hw``, needs the ``mujoco`` extra). Callers use what it returns through
:class:`slave.hal.Hardware` only; nothing downstream asks which back-end it is.
"""

from __future__ import annotations

BACKENDS = ("simulated", "mujoco")


class BackendError(RuntimeError):
    """The back-end cannot be built here (e.g. the mujoco extra is not installed); one line."""


def hardware_from(sc):
    """The hardware back-end the scenario names, configured from it (not yet configured/activated)."""
    name = sc.hardware.backend
    if name == "simulated":
        from .simulated import SimulatedHardware

        env_model, env_theta = sc.true_environment()
        return SimulatedHardware(sc.arm, sc.sensors, env_model, env_theta, sc.environment.rest_position_m,
                                 seed=sc.seed, x0_m=sc.operator.home_m)
    if name == "mujoco":
        try:
            from .mujoco_hw import import_mujoco

            import_mujoco()
        except ImportError:
            raise BackendError("the mujoco back-end needs MuJoCo: pip install 'teleop-vpm[mujoco]'") from None
        from .mujoco_hw import MujocoHardware

        h = sc.hardware
        return MujocoHardware(sc.arm, sc.sensors, h.scene or None, h.mapping or None, seed=sc.seed,
                              x0_m=sc.operator.home_m)
    raise BackendError(f"unknown hardware back-end {name!r}; known: {', '.join(BACKENDS)}")


def add_hardware_arguments(p) -> None:
    """``--hardware``, ``--scene``, ``--mapping`` for the commands that build the slave's hardware."""
    p.add_argument("--hardware", choices=BACKENDS,
                   help="the slave's hardware back-end (default: the scenario's [hardware] backend, simulated)")
    p.add_argument("--scene", metavar="MJCF", help="mujoco: the scene file (default: the shipped rig)")
    p.add_argument("--mapping", metavar="TOML", help="mujoco: the mapping of the scene's parts (default: the rig's)")


def hardware_overrides(args) -> dict:
    o: dict = {}
    if getattr(args, "hardware", None):
        o["hardware.backend"] = args.hardware
    if getattr(args, "scene", None):
        o["hardware.scene"] = args.scene
    if getattr(args, "mapping", None):
        o["hardware.mapping"] = args.mapping
    return o


# the calibration target of the shipped MuJoCo rig (slave/scenes/rig.xml): two rows of three dots
MUJOCO_TARGET_ROWS_M = (0.08,)


def camera_from(sc):
    """(camera, the calibration target the master knows) for the scenario's back-end.

    The camera has ``due(t)``, ``render_image(t, x_arm, x_block, rest)``, ``width``, ``height``.
    """
    from master.vision import CalibrationTarget

    c = sc.camera
    if sc.hardware.backend == "mujoco":
        from .mujoco_camera import MujocoCamera

        cam = MujocoCamera(sc.hardware.scene or None, sc.hardware.mapping or None, width=c.width, height=c.height,
                           fps=c.fps)
        return cam, CalibrationTarget(rows_below_axis_m=MUJOCO_TARGET_ROWS_M)
    from .camera import SimCamera

    return SimCamera(width=c.width, height=c.height, fps=c.fps, seed=sc.seed), CalibrationTarget()
