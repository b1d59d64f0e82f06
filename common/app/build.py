"""Builders: one per side, from a scenario (the composition root's wiring; nothing else builds).

* :func:`hardware_from` picks the slave's HAL back-end **by name** (``[hardware] backend``, ``--hardware``)
  from :data:`BACKENDS`; a new back-end (a real driver, a physics engine) is one entry there.
* :func:`slave_from`, :func:`master_from`, :func:`link_from`: the decision cores of each side. No node
  builds the other side: the master process never constructs the slave's simulated truth.
"""

from __future__ import annotations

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


#: back-end name -> builder; ``[hardware] backend = NAME`` in a scenario, ``--hardware NAME`` on the commands
BACKENDS: dict[str, Callable[[Scenario], Backend]] = {"simulated": _simulated}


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
                              x0_m=sc.operator.home_m, max_round_trip_s=sc.link.max_round_trip_s)
    return master, SimulatedOperator(sc.operator, sc.dt_s, seed=sc.seed)


def link_from(sc: Scenario) -> tuple[ChannelShaper, ChannelShaper]:
    """The lock-step link: (master -> slave, slave -> master) delay lines, a constant delay each way."""
    return (ChannelShaper(ShapeConfig(delay_s=sc.link.delay_s), seed=sc.seed),
            ChannelShaper(ShapeConfig(delay_s=sc.link.delay_s), seed=sc.seed + 1))
