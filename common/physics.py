"""Rigid 1-DOF arm in unilateral contact with a mass-spring-damper object.

One integrator serves two owners:

* the slave's simulated hardware (``slave/simulated.py``) integrates it with
  the simulator's *true* environment (base terms plus any hidden effect);
* the master's virtual predictive model (``master/virtual_model.py``)
  integrates it with the *believed* environment (a-priori, then corrected).

Coordinates: ``x`` (m) along the contact axis, increasing into the
environment. The environment object's face rests at ``rest_position_m``; while
the arm pushes it, arm and object move together and the contact force is

    f_c = m_e·ẍ + f_env(x − x_rest, ẋ)            eq. (2), with f_env = b_e·ẋ + k_e·x
                                                    for the base model

Contact starts with a perfectly inelastic impact (the force *step* that the
paper's section 3.1 uses to find the contact) and ends when the arm would have
to pull on the object (f_c < 0). Between contacts the object relaxes on its
own dynamics back to its rest position, where it sits against a stop (it
cannot overshoot to negative deflection: a block resting against its mount). Integration is semi-implicit Euler with fixed sub-steps; time is
an argument (``advance(dt_s)``), the object owns no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

from .terms import Model


MIN_OBJECT_MASS_KG = 0.01       # an estimated mass below this is integrated as this (stability)
MAX_SUBSTEPS_PER_S = 64_000.0   # cap on integration sub-steps (64 per millisecond)


@dataclass
class ArmParams:
    mass_kg: float = 1.0          # moving mass of the arm (motor + link, reflected to the axis)
    damping_Ns_m: float = 2.0     # viscous friction of the arm
    load_N: float = 0.0           # constant load opposing +x (cable, gravity on an incline)
    force_limit_N: float = 40.0   # motor saturation (hardware)
    # the drive's own watchdog (hardware, below the servo's): no motor command for drive_timeout_s -> torque off
    # and the holding brake engages (viscous brake_Ns_m up to brake_force_N); the next command releases it.
    # Only the simulated slave hardware uses these; a real driver configures its drive the same way (slave/hal.py)
    drive_timeout_s: float = 0.02
    brake_Ns_m: float = 800.0
    brake_force_N: float = 60.0

    def validate(self, where: str = "arm") -> None:
        if self.mass_kg <= 0:
            raise ValueError(f"{where}.mass_kg must be > 0, got {self.mass_kg}")
        if self.damping_Ns_m < 0:
            raise ValueError(f"{where}.damping_Ns_m must be >= 0, got {self.damping_Ns_m}")
        if self.force_limit_N <= 0:
            raise ValueError(f"{where}.force_limit_N must be > 0, got {self.force_limit_N}")
        for name in ("drive_timeout_s", "brake_Ns_m", "brake_force_N"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{where}.{name} must be > 0, got {getattr(self, name)}")


class ArmEnvironmentPhysics:
    """State: arm (x_a, v_a), object face (x_b, v_b), contact flag."""

    __slots__ = (
        "arm", "model", "theta", "rest_position_m", "dt_sub", "x_a", "v_a", "a_a", "x_b", "v_b",
        "in_contact", "motor_N", "contact_force_N", "_impulse", "_m_env", "_split", "_fsum", "_tsum", "_n_min",
    )

    def __init__(self, arm: ArmParams, model: Model, theta, rest_position_m: float, *,
                 x0_m: float = 0.0, dt_sub_s: float = 2.5e-4):
        self.arm = arm
        self.dt_sub = dt_sub_s
        self.x_a = x0_m
        self.v_a = 0.0
        self.a_a = 0.0
        self.motor_N = 0.0
        self.in_contact = False
        self.contact_force_N = 0.0
        self._fsum = 0.0
        self._tsum = 0.0
        self.set_environment(model, theta, rest_position_m, relocate=True)

    # ---- environment beliefs/truth ------------------------------------------
    def set_environment(self, model: Model, theta, rest_position_m: float | None = None, *, relocate: bool = False) -> None:
        """Replace the environment model/parameters (and optionally its rest position).

        A free object is moved to its new rest position at once (``relocate``
        or not in contact); an object in contact keeps its state and the force
        changes to the new law.
        """
        self.model = model
        self.theta = [float(v) for v in theta]
        self._split = model.split_scalar
        self._m_env = max(self._split(self.theta, 0.0, 0.0)[0], MIN_OBJECT_MASS_KG)
        self._n_min = self._substeps_for_stability()
        if rest_position_m is not None:
            self.rest_position_m = float(rest_position_m)
            if relocate or not self.in_contact:
                self.x_b = self.rest_position_m
                self.v_b = 0.0
                if self.x_a > self.x_b and not self.in_contact:
                    # the arm already sits inside the relocated object: start in contact
                    self.in_contact = True
                    self.x_a = max(self.x_a, self.x_b)
                    self.x_b = self.x_a
                    self.v_b = self.v_a
        elif relocate:
            self.x_b = self.rest_position_m
            self.v_b = 0.0

    def _substeps_for_stability(self) -> float:
        """Sub-steps per second so that the explicit parts stay stable for *these* parameters.

        Local stiffness and damping of the environment law are probed by finite
        differences over the working range; the free object (smallest mass) sets
        the bound: h·ω ≤ 0.3 and h·c/m ≤ 0.5.
        """
        m = self._m_env
        k_max, c_max = 0.0, 0.0
        for xe in (0.0, 0.005, 0.01, 0.02, 0.04):
            for v in (0.0, 0.01, -0.01, 0.1, -0.1):
                f0 = self._split(self.theta, xe, v)[1]
                k = abs(self._split(self.theta, xe + 1e-5, v)[1] - f0) / 1e-5
                c = abs(self._split(self.theta, xe, v + 1e-5)[1] - f0) / 1e-5
                k_max, c_max = max(k_max, k), max(c_max, c)
        h = min(1.0, 0.3 / max(1e-9, (k_max / m) ** 0.5), 0.5 * m / max(c_max, 1e-9))
        if not h > 0.0:  # a law so stiff (or non-finite) over the working range that no step is small enough
            return MAX_SUBSTEPS_PER_S
        return min(1.0 / h, MAX_SUBSTEPS_PER_S)

    def env_force(self, x_b: float, v_b: float) -> float:
        """Non-inertial environment force at object state (x_b, v_b)."""
        return self._split(self.theta, x_b - self.rest_position_m, v_b)[1]

    # ---- integration ---------------------------------------------------------
    def advance(self, dt_s: float, motor_N: float) -> None:
        """Integrate for dt_s with a constant motor force (saturated here)."""
        lim = self.arm.force_limit_N
        if motor_N > lim:
            motor_N = lim
        elif motor_N < -lim:
            motor_N = -lim
        self.motor_N = motor_N
        n = max(1, int(round(dt_s / self.dt_sub)), int(dt_s * self._n_min + 0.999))
        h = dt_s / n
        M = self.arm.mass_kg
        b_a = self.arm.damping_Ns_m
        load = self.arm.load_N
        m_e = self._m_env
        theta = self.theta
        split = self._split
        x0 = self.rest_position_m
        fsum = 0.0   # impulse of impacts during this step (N·s / h)
        f_now = 0.0  # contact force at the end of the step
        for _ in range(n):
            if self.in_contact:
                v = self.v_a
                f_env = split(theta, self.x_a - x0, v)[1]
                a = (motor_N - b_a * v - load - f_env) / (M + m_e)
                f_c = m_e * a + f_env  # eq. (2): force the arm exerts on the object
                if f_c < 0.0:
                    self.in_contact = False
                    self.x_b = self.x_a
                    self.v_b = v
                    f_now = 0.0
                else:
                    v += a * h
                    self.v_a = v
                    self.x_a += v * h
                    self.x_b = self.x_a
                    self.v_b = v
                    self.a_a = a
                    f_now = f_c
                    continue
            # free arm, free object
            a = (motor_N - b_a * self.v_a - load) / M
            self.v_a += a * h
            self.x_a += self.v_a * h
            self.a_a = a
            f_now = 0.0
            ab = -split(theta, self.x_b - x0, self.v_b)[1] / m_e
            self.v_b += ab * h
            self.x_b += self.v_b * h
            if self.x_b < x0:  # back against its stop
                self.x_b = x0
                if self.v_b < 0.0:
                    self.v_b = 0.0
            if self.x_a >= self.x_b and self.v_a > self.v_b:
                # inelastic impact: common velocity from momentum; the impulse shows
                # as a force step averaged over this sub-step
                v = (M * self.v_a + m_e * self.v_b) / (M + m_e)
                fsum += m_e * (v - self.v_b) / h
                self.v_a = self.v_b = v
                self.x_a = self.x_b
                self.in_contact = True
        # what a force sensor sampled at the end of the step reads: the contact force at
        # that instant, plus any impact impulse of the step spread over the step (the step)
        if self.in_contact:
            # eq. (2) at the end state (the loop's f_c is from the start of the sub-step)
            f_now = m_e * self.a_a + split(theta, self.x_a - x0, self.v_a)[1]
        self._fsum = fsum / n
        self.contact_force_N = f_now + self._fsum

    @property
    def deflection_m(self) -> float:
        """Object face displacement from its rest position (x_e of eq. 2)."""
        return self.x_b - self.rest_position_m
