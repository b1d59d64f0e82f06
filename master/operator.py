"""A simulated person holding the master arm.

The hand is an impedance (stiffness ``hand_k_N_m``, damping ``hand_b_Ns_m``)
pulling the master handle toward an *intended* position; the reflected force
pushes the handle back. The intention follows a script that a person probing
an object would follow: approach until something is felt, press to a target
force, hold (with a slow probing oscillation of the force), release back home,
rest, and repeat with varied target forces and speeds.

Like every core class it owns no clock: :meth:`step` takes the time and the
force felt, and returns the handle's position and velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class OperatorParams:
    handle_mass_kg: float = 0.5
    hand_k_N_m: float = 300.0
    hand_b_Ns_m: float = 25.0
    home_m: float = 0.0
    approach_speed_m_s: float = 0.03
    retreat_speed_m_s: float = 0.05
    touch_N: float = 0.3             # force at which the person notices contact
    targets_N: tuple[float, ...] = (6.0, 9.0, 4.0, 8.0, 5.0, 10.0)
    press_gain_m_sN: float = 0.004   # how fast the intention moves per newton of force error
    press_speed_m_s: float = 0.04    # limit on that motion
    hold_s: float = 3.0
    probe_hz: float = 1.0            # force oscillation while holding
    probe_fraction: float = 0.3      # its amplitude, fraction of the target
    rest_s: float = 1.0
    vary: float = 0.2                # random variation of targets and speeds (fraction)
    max_reach_m: float = 0.14        # the person never pushes the intention past this
    start_s: float = 0.0             # the person waits this long before the first approach

    def validate(self, where: str = "operator") -> None:
        for n in ("handle_mass_kg", "hand_k_N_m", "approach_speed_m_s", "retreat_speed_m_s", "press_speed_m_s"):
            if getattr(self, n) <= 0:
                raise ValueError(f"{where}.{n} must be > 0, got {getattr(self, n)}")
        if not self.targets_N or min(self.targets_N) <= 0:
            raise ValueError(f"{where}.targets_N must be a non-empty list of positive forces")


class SimulatedOperator:
    PHASES = ("approach", "press", "hold", "release", "rest")

    def __init__(self, params: OperatorParams, dt_s: float, seed: int = 0):
        params.validate()
        self.p = params
        self.dt = dt_s
        self._rng = np.random.default_rng(seed + 7919)
        self.x = params.home_m        # handle position
        self.v = 0.0
        self.x_i = params.home_m      # intended position
        self.v_i = 0.0
        self.phase = "rest"
        self._phase_t = 0.0
        self._cycle = -1
        self._target = params.targets_N[0]
        self._speed = params.approach_speed_m_s
        self._hold_t0 = 0.0

    def _next_cycle(self, t_s: float) -> None:
        p = self.p
        self._cycle += 1
        k = 1.0 + p.vary * (2.0 * self._rng.random() - 1.0)
        self._target = p.targets_N[self._cycle % len(p.targets_N)] * k
        self._speed = p.approach_speed_m_s * (1.0 + p.vary * (2.0 * self._rng.random() - 1.0))
        self._set_phase("approach", t_s)

    def _set_phase(self, name: str, t_s: float) -> None:
        self.phase = name
        self._phase_t = t_s

    @property
    def target_N(self) -> float:
        return self._target

    def step(self, t_s: float, felt_N: float) -> tuple[float, float]:
        """Advance by one period feeling ``felt_N``; returns (x, ẋ) of the handle."""
        p = self.p
        dt = self.dt
        if self.phase == "rest" and t_s - self._phase_t >= p.rest_s and t_s >= p.start_s:
            self._next_cycle(t_s)
        v_i = 0.0
        if self.phase == "approach":
            v_i = self._speed
            if felt_N > p.touch_N:
                self._set_phase("press", t_s)
        if self.phase == "press" or self.phase == "hold":
            target = self._target
            if self.phase == "hold":
                target *= 1.0 + p.probe_fraction * math.sin(2.0 * math.pi * p.probe_hz * (t_s - self._phase_t))
            v_i = p.press_gain_m_sN * (target - felt_N)
            v_i = max(-p.press_speed_m_s, min(p.press_speed_m_s, v_i))
            if self.phase == "press" and felt_N >= 0.95 * self._target:
                self._set_phase("hold", t_s)
            elif self.phase == "hold" and t_s - self._phase_t >= p.hold_s:
                self._set_phase("release", t_s)
        if self.phase == "release":
            v_i = -p.retreat_speed_m_s
            if self.x_i <= p.home_m:
                self.x_i = p.home_m
                v_i = 0.0
                self._set_phase("rest", t_s)
        x_i = self.x_i + v_i * dt
        if x_i > p.max_reach_m:
            x_i, v_i = p.max_reach_m, 0.0
        self.x_i, self.v_i = x_i, v_i
        return self.move_handle(felt_N)

    def move_handle(self, felt_N: float) -> tuple[float, float]:
        """One period of the handle: the hand's impedance pulls toward the intention (x_i, v_i), the
        reflected force pushes back; returns the handle's (x, ẋ). Also what a page-driven hand moves."""
        p, dt = self.p, self.dt
        f_hand = p.hand_k_N_m * (self.x_i - self.x) + p.hand_b_Ns_m * (self.v_i - self.v)
        a = (f_hand - felt_N) / p.handle_mass_kg
        self.v += a * dt
        self.x += self.v * dt
        return self.x, self.v
