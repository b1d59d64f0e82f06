"""Builders: one per side, from a scenario (the composition root's wiring; nothing else builds).

* :func:`hardware_from` picks the slave's HAL back-end **by name** (``[hardware] backend``, ``--hardware``)
  from :data:`BACKENDS`; a new back-end (a real driver, a physics engine) is one entry there.
* :func:`slave_from`, :func:`master_from`, :func:`link_from`: the decision cores of each side. No node
  builds the other side: the master process never constructs the slave's simulated truth.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

from common.app.scenario import Scenario, ScenarioError
from common.physics import ArmParams
from master.core import MasterController
from master.operator import SimulatedOperator
from master.virtual_model import Beliefs
from netem.shaper import ChannelShaper, ShapeConfig
from slave.hal import Hardware, SimulatorView
from slave.servo import SlaveController, SlaveParams
from slave.simulated import SimulatedHardware


@dataclass
class Backend:
    """A built HAL back-end and what the loop that drives it needs to know."""

    hw: Hardware
    catch_up: bool                    # lives in tick time (a simulator): late periods are caught up, not skipped
    view: SimulatorView | None        # a simulator's world (truth, scene); None for a real driver


def _simulated(sc: Scenario) -> Backend:
    env_model, env_theta = sc.true_environment()
    hw = SimulatedHardware(sc.arm, sc.sensors, env_model, env_theta, sc.environment.rest_position_m,
                           seed=sc.seed, x0_m=sc.operator.home_m)
    phys = hw.physics
    view = SimulatorView(truth_sample=lambda: (phys.x_a, phys.contact_force_N),
                         scene_sample=lambda: (phys.x_a, phys.x_b, phys.rest_position_m),
                         nominal=hw.truth)
    return Backend(hw, catch_up=True, view=view)


def _mujoco(sc: Scenario) -> Backend:
    """The remote site in MuJoCo (``slave/mujoco_hw.py``): the scene and mapping the scenario names (default:
    the shipped rig, ``slave/scenes/rig.xml`` + ``rig.toml``). The scenario's ``[arm]`` is what the master
    believes of the arm, so it must be the scene's arm design: a mismatch is refused with one line."""
    try:
        from slave.mujoco_hw import MujocoHardware, SceneError
    except ImportError as e:  # pragma: no cover - the module itself has no hard dependency
        raise ScenarioError(f"hardware.backend: mujoco: {e}") from None
    h = sc.hardware
    try:
        hw = MujocoHardware(sc.arm, sc.sensors, h.scene or None, h.mapping or None, seed=sc.seed,
                            x0_m=sc.operator.home_m)
    except ImportError:
        raise ScenarioError("hardware.backend: mujoco needs MuJoCo: pip install 'teleop-vpm[mujoco]'") from None
    except SceneError as e:
        raise ScenarioError(f"hardware: {e}") from None
    d = hw.arm_design
    for k, unit in (("mass_kg", "kg"), ("damping_Ns_m", "N·s/m")):
        if abs(getattr(sc.arm, k) - getattr(d, k)) > 1e-3 * max(1.0, abs(getattr(d, k))):
            raise ScenarioError(f"arm.{k} is {getattr(sc.arm, k):g} but the scene's arm has {getattr(d, k):g} {unit}: "
                                f"set [arm] {k} = {getattr(d, k):g} (the master believes the scenario's arm)")
    phys = hw.physics
    view = SimulatorView(truth_sample=lambda: (phys.x_a, phys.contact_force_N),
                         scene_sample=lambda: (phys.x_a, phys.x_b, phys.rest_position_m),
                         nominal=hw.truth)
    return Backend(hw, catch_up=True, view=view)


#: back-end name -> builder; ``[hardware] backend = NAME`` in a scenario, ``--hardware NAME`` on the commands
BACKENDS: dict[str, Callable[[Scenario], Backend]] = {"simulated": _simulated, "mujoco": _mujoco}

# the calibration target of the shipped MuJoCo rig (slave/scenes/rig.xml): a second row of three dots
MUJOCO_TARGET_ROWS_M = (0.08,)
DEFAULT_FRAME = {"simulated": (640, 480), "mujoco": (320, 240)}  # MuJoCo's software renderer costs ~4x per pixel


def camera_factory(sc: Scenario, fps: float | None = None):
    """A picklable zero-argument callable that builds the back-end's camera (``due``, ``render_image(t, x_arm,
    x_block, rest)``, ``width``, ``height``): in this process (the lock-step sim) or in the slave's camera child."""
    c, h = sc.camera, sc.hardware
    w0, h0 = DEFAULT_FRAME.get(h.backend, (640, 480))
    fps = float(fps if fps is not None else c.fps)
    if h.backend == "mujoco":
        from slave.mujoco_camera import MujocoCamera

        return functools.partial(MujocoCamera, h.scene or None, h.mapping or None, width=c.width or w0,
                                 height=c.height or h0, fps=fps)
    from slave.camera import SimCamera

    return functools.partial(SimCamera, width=c.width or w0, height=c.height or h0, fps=fps, seed=sc.seed)


def master_view(sc: Scenario):
    """(frame shape (rows, columns), calibration target) the master expects from the scenario's camera."""
    from master.vision import CalibrationTarget

    w0, h0 = DEFAULT_FRAME.get(sc.hardware.backend, (640, 480))
    shape = (sc.camera.height or h0, sc.camera.width or w0)
    if sc.hardware.backend == "mujoco":
        return shape, CalibrationTarget(rows_below_axis_m=MUJOCO_TARGET_ROWS_M)
    return shape, CalibrationTarget()


def add_hardware_arguments(p) -> None:
    """``--hardware``, ``--scene``, ``--mapping`` for the commands that build (or expect) the slave's hardware."""
    p.add_argument("--hardware", choices=sorted(BACKENDS),
                   help="the slave's hardware back-end (default: the scenario's [hardware] backend, simulated)")
    p.add_argument("--scene", metavar="MJCF", help="mujoco: the scene file (default: the shipped rig)")
    p.add_argument("--mapping", metavar="TOML", help="mujoco: the mapping of the scene's parts (default: the rig's)")


def hardware_overrides(args) -> dict:
    """Scenario overrides from those flags."""
    o: dict = {}
    if getattr(args, "hardware", None):
        o["hardware.backend"] = args.hardware
    if getattr(args, "scene", None):
        o["hardware.scene"] = args.scene
    if getattr(args, "mapping", None):
        o["hardware.mapping"] = args.mapping
    return o


def hardware_args(args) -> list[str]:
    """Those flags again, for a child node's command line (``teleop demo``)."""
    out: list[str] = []
    for flag in ("hardware", "scene", "mapping"):
        v = getattr(args, flag, None)
        if v:
            out += [f"--{flag}", str(v)]
    return out


def hardware_from(sc: Scenario) -> Backend:
    """The slave's hardware back-end named by the scenario (``[hardware] backend``)."""
    try:
        make = BACKENDS[sc.hardware.backend]
    except KeyError:
        raise ScenarioError(f"hardware.backend: must be one of {', '.join(sorted(BACKENDS))}, "
                            f"got {sc.hardware.backend!r}") from None
    return make(sc)


def slave_from(sc: Scenario) -> SlaveController:
    """The slave's decision core: servo, watchdog, contact detection, SALS."""
    return SlaveController(SlaveParams(servo=sc.servo, contact=sc.contact, sals=sc.sals,
                                       watchdog_s=sc.slave.watchdog_s, force_range_N=sc.sensors.force_range_N),
                           sc.dt_s)


def master_from(sc: Scenario) -> tuple[MasterController, SimulatedOperator]:
    """The master's decision core (virtual model with the a-priori beliefs) and the scripted operator."""
    ap_model, ap_theta = sc.apriori_environment()
    # the master knows the arm's design values but not its unmodelled load
    arm_belief = ArmParams(mass_kg=sc.arm.mass_kg, damping_Ns_m=sc.arm.damping_Ns_m, load_N=sc.apriori.arm_load_N,
                           force_limit_N=sc.arm.force_limit_N)
    beliefs = Beliefs(arm=arm_belief, servo=sc.servo, model=ap_model, theta=ap_theta,
                      rest_position_m=sc.apriori.rest_position_m)
    master = MasterController(beliefs, sc.dt_s, correction=sc.correction, cmd_rate_hz=sc.link.cmd_rate_hz,
                              x0_m=sc.operator.home_m, max_round_trip_s=sc.link.max_round_trip_s,
                              max_feedback_force_N=sc.master.max_feedback_force_N,
                              max_feedback_rate_N_s=sc.master.max_feedback_rate_N_s)
    return master, SimulatedOperator(sc.operator, sc.dt_s, seed=sc.seed)


def link_from(sc: Scenario) -> tuple[ChannelShaper, ChannelShaper]:
    """The lock-step link: (master -> slave, slave -> master) delay lines, a constant delay each way."""
    return (ChannelShaper(ShapeConfig(delay_s=sc.link.delay_s), seed=sc.seed),
            ChannelShaper(ShapeConfig(delay_s=sc.link.delay_s), seed=sc.seed + 1))
