"""The master's virtual predictive model and its on-line corrections.

The virtual arm runs the slave's control law (:class:`common.control.ServoLaw`)
on the same commands, with no delay, against a virtual environment; the force
the virtual environment returns is reflected to the operator at once (eq. 11).
Three corrections bring the model toward the remote site (section 3):

* **geometric correction, eq. (1)** — the paper prints
  ``x_v(t) = x_m(t) + (x_m(t−2τ) − x_s(t−τ))``. Simulation shows the sign of
  the correction term is wrong: when the slave lags its command
  (x_s < x_m), adding ``x_m − x_s`` pushes the virtual arm further *ahead*
  of where the slave will be. The right correction subtracts it:
  ``x_v(t) = x_m(t) − (x_m(t−2τ) − x_s(t−τ))``, i.e. the virtual arm is
  shifted by the slave's measured offset ``x_s − x_nominal`` for the same
  command. We generalise ``x_m`` to the nominal virtual arm's position
  (which equals x_m for perfect tracking), find "the same command" by the
  sequence number the slave echoes, and update the offset only in free motion
  (in contact the difference is an environment error, which the next two
  corrections own). ``tests/sim/test_corrections.py`` checks both signs.
* **environment position** from the slave's contact step (section 3.1);
* **dynamic correction** — the virtual environment's parameters are replaced
  by the slave's SALS estimates (eqs. 6-10) as they arrive, when valid.

Plain code: time is an argument of every method.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from common.control import ServoLaw, ServoParams
from common.physics import ArmEnvironmentPhysics, ArmParams
from common.terms import Model

CORRECTIONS = ("none", "geometric", "full", "direct")


@dataclass
class Beliefs:
    """What the master knows a priori about the remote site."""

    arm: ArmParams
    servo: ServoParams
    model: Model
    theta: list[float]
    rest_position_m: float


class GeometricCorrection:
    """Offset between the slave and the nominal virtual arm, eq. (1) (sign corrected).

    ``record(t_s, x_nominal, in_contact)`` every master period builds the
    history; ``observe(t_answer_s, x_s, slave_in_contact)`` takes a slave sample
    answering the command sent at ``t_answer_s`` (master clock: t_sent(k) +
    cmd_age). The history is trimmed to what can still be answered, so memory
    is bounded by round trip x loop rate (and by ``max_history`` entries,
    the longest round trip x the loop rate, whatever happens on the link).
    """

    def __init__(self, smoothing_s: float = 0.2, sign: float = -1.0, max_history: int = 200_000):
        self.offset_m = 0.0
        self.sign = sign  # -1: corrected sign (default); +1: the equation as printed
        self._tau = smoothing_s
        self._hist: deque = deque()
        self._max = max_history
        self._last_t: float | None = None
        self.samples = 0

    def record(self, t_s: float, x_nominal_m: float, in_contact: bool) -> None:
        self._hist.append((t_s, x_nominal_m, in_contact))
        if len(self._hist) > self._max:
            self._hist.popleft()

    def _lookup(self, t_s: float):
        h = self._hist
        while len(h) > 1 and h[1][0] <= t_s:
            h.popleft()
        if not h or h[0][0] > t_s + 1e-9:
            return None
        return h[0]

    def observe(self, t_answer_s: float, x_s_m: float, slave_in_contact: bool, dt_s: float) -> None:
        e = self._lookup(t_answer_s)
        if e is None:
            return
        _, x_nom, nom_contact = e
        if slave_in_contact or nom_contact:
            return
        # eq. (1): correction term x_m(t−2τ) − x_s(t−τ), with x_m -> nominal virtual arm
        term = x_nom - x_s_m
        target = self.sign * term
        a = min(1.0, dt_s / self._tau) if self._tau > 0 else 1.0
        self.offset_m += a * (target - self.offset_m)
        self.samples += 1


class VirtualModel:
    """Virtual arm + virtual environment, with the corrections switched by mode."""

    def __init__(self, beliefs: Beliefs, dt_s: float, correction: str = "full", *, x0_m: float = 0.0,
                 eq1_sign: float = -1.0, max_round_trip_s: float = 200.0):
        if correction not in CORRECTIONS:
            raise ValueError(f"correction must be one of {', '.join(CORRECTIONS)}, got {correction!r}")
        self.correction = correction
        self.dt = dt_s
        self.beliefs = beliefs
        self.servo = ServoLaw(beliefs.servo, dt_s)
        self.env_model = beliefs.model
        self.env_theta = list(beliefs.theta)
        self.env_rest_m = beliefs.rest_position_m  # in slave coordinates
        self.physics = ArmEnvironmentPhysics(beliefs.arm, beliefs.model, beliefs.theta, beliefs.rest_position_m,
                                             x0_m=x0_m, dt_sub_s=5e-4)
        self.geo = GeometricCorrection(sign=eq1_sign, max_history=int(math.ceil(max_round_trip_s / dt_s)) + 1)
        self.params_updates = 0
        self.contact_updates = 0
        self._motor = 0.0

    @property
    def uses_geometry(self) -> bool:
        return self.correction in ("geometric", "full")

    @property
    def uses_dynamics(self) -> bool:
        return self.correction == "full"

    # ---- inputs from the slave ------------------------------------------------
    def on_contact_position(self, x_contact_m: float) -> None:
        if not self.uses_geometry or x_contact_m == self.env_rest_m:
            return
        self.env_rest_m = x_contact_m
        self.contact_updates += 1
        self._apply_env()

    def on_vision_position(self, x_rest_m: float) -> bool:
        """Environment position localised in the camera image (before any contact).

        The paper sets up the environment "through camera information" first;
        the force step at the first contact then refines it, so vision is used
        only while no contact position has arrived.
        """
        if not self.uses_geometry or self.contact_updates:
            return False
        if abs(x_rest_m - self.env_rest_m) < 1e-6:
            return False
        self.env_rest_m = float(x_rest_m)
        self._apply_env()
        return True

    def on_params(self, model: Model, theta, valid: bool, identified=None) -> None:
        """SALS estimates from the slave; parameters it could not identify keep the model's value."""
        if not self.uses_dynamics or not valid:
            return
        theta = [float(v) for v in theta]
        if identified is not None:
            current = dict(zip(self.env_model.param_names, self.env_theta))
            theta = [v if ok or name not in current else current[name]
                     for name, v, ok in zip(model.param_names, theta, identified)]
        self.env_model = model
        self.env_theta = theta
        self.params_updates += 1
        self._apply_env()

    def on_slave_sample(self, t_answer_s: float, x_s_m: float, slave_in_contact: bool, dt_s: float) -> None:
        if not self.uses_geometry:
            return
        before = self.geo.offset_m
        self.geo.observe(t_answer_s, x_s_m, slave_in_contact, dt_s)
        if self.geo.offset_m != before and not self.physics.in_contact:
            self._apply_env()

    def _apply_env(self) -> None:
        # the nominal arm lives in coordinates shifted by the offset: the object sits at
        # rest - offset there, so x_v = x_nominal + offset touches it at its true place
        self.physics.set_environment(self.env_model, self.env_theta, self.env_rest_m - self.geo.offset_m)

    # ---- one master period -------------------------------------------------------
    def set_command(self, t_s: float, x_m: float, xd_m: float) -> None:
        # the nominal arm follows the command itself; the offset moves the object instead
        self.servo.set_command(t_s, x_m, xd_m)

    def step(self, t_s: float) -> None:
        """Advance the virtual arm one period (the same law as the slave's servo)."""
        ph = self.physics
        self._motor = self.servo.step(t_s, ph.x_a)
        ph.advance(self.dt, self._motor)
        self.geo.record(t_s + self.dt, ph.x_a, ph.in_contact)

    @property
    def x_v(self) -> float:
        """Corrected virtual arm position (m, slave coordinates)."""
        return self.physics.x_a + self.geo.offset_m

    @property
    def in_contact(self) -> bool:
        return self.physics.in_contact

    @property
    def virtual_force_N(self) -> float:
        """f_v = m_v·ẍ_v + b_v·ẋ_v + k_v·x_v, eq. (11), from the virtual environment."""
        return self.physics.contact_force_N
