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
DEFAULT_FRAME = {"simulated": (640, 480), "mujoco": (320, 240)}  # MuJoCo's renderer costs ~4x per pixel


def camera_spec(sc, fps: float | None = None) -> dict:
    """What a camera process needs to build the scenario's camera (plain values: it crosses a process spawn)."""
    c, h = sc.camera, sc.hardware
    w0, h0 = DEFAULT_FRAME[h.backend]
    return {"backend": h.backend, "scene": h.scene or None, "mapping": h.mapping or None, "width": c.width or w0,
            "height": c.height or h0, "fps": float(fps if fps is not None else c.fps), "seed": sc.seed}


def master_view(sc) -> tuple[tuple[int, int], object]:
    """(frame shape (rows, columns), the calibration target) the master expects from the scenario's camera."""
    from master.vision import CalibrationTarget

    s = camera_spec(sc)
    target = CalibrationTarget(rows_below_axis_m=MUJOCO_TARGET_ROWS_M) if s["backend"] == "mujoco" else CalibrationTarget()
    return (s["height"], s["width"]), target


def camera_of(spec: dict):
    """The camera a :func:`camera_spec` describes: ``due(t)``, ``render_image(t, x_arm, x_block, rest)``,
    ``width``, ``height``."""
    if spec["backend"] == "mujoco":
        from .mujoco_camera import MujocoCamera

        return MujocoCamera(spec["scene"], spec["mapping"], width=spec["width"], height=spec["height"], fps=spec["fps"])
    from .camera import SimCamera

    return SimCamera(width=spec["width"], height=spec["height"], fps=spec["fps"], seed=spec["seed"])


def camera_from(sc):
    """(camera, the calibration target the master knows) for the scenario's back-end."""
    return camera_of(camera_spec(sc)), master_view(sc)[1]
