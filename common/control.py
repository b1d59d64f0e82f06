"""The position-tracking control law shared by the slave servo and the virtual arm.

The paper's virtual arm is "controlled by the operator in the same control law
with the slave arm" (section 4.1), so both sides run this one class: a PD law
on the received command with velocity feed-forward, the command extrapolated
between updates (commands arrive at 100 Hz, the loop runs at 1 kHz), a rate
limit and a workspace clamp on the reference, and force saturation.

Plain code: every call takes the time as an argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .filters import VelocityFilter

LIMIT_POSITION = 1
LIMIT_VELOCITY = 2
LIMIT_FORCE = 4


@dataclass
class ServoParams:
    kp_N_m: float = 2000.0            # proportional gain
    kd_Ns_m: float = 60.0             # derivative gain
    force_limit_N: float = 30.0       # software force (torque) limit, below the motor's
    hold_force_limit_N: float = 10.0  # force limit while the watchdog holds position
    v_max_m_s: float = 0.25           # reference rate limit ("too fast" commands)
    workspace_m: tuple[float, float] = (-0.05, 0.15)
    extrapolate_s: float = 0.02       # longest extrapolation of a command (2 periods at 100 Hz)
    velocity_filter_hz: float = 100.0  # corner of the velocity estimate from the encoder
    workspace_decel_m_s2: float = 2.0  # the reference slows down into a workspace bound at this deceleration

    def validate(self, where: str = "servo") -> None:
        for name in ("kp_N_m", "kd_Ns_m", "force_limit_N", "hold_force_limit_N", "v_max_m_s", "velocity_filter_hz",
                     "workspace_decel_m_s2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{where}.{name} must be > 0, got {getattr(self, name)}")
        lo, hi = self.workspace_m
        if not lo < hi:
            raise ValueError(f"{where}.workspace_m must be [min, max] with min < max, got {list(self.workspace_m)}")


class ServoLaw:
    """PD tracking with feed-forward, limits and hold; one instance per arm."""

    __slots__ = ("p", "dt", "_vel", "x_ref", "xd_ref", "_cmd_x", "_cmd_xd", "_cmd_t", "limits", "holding",
                 "_hold_x", "v_est", "_have_cmd")

    def __init__(self, params: ServoParams, dt_s: float):
        params.validate()
        self.p = params
        self.dt = dt_s
        self._vel = VelocityFilter(params.velocity_filter_hz, dt_s)
        self.x_ref = 0.0
        self.xd_ref = 0.0
        self._cmd_x = 0.0
        self._cmd_xd = 0.0
        self._cmd_t = 0.0
        self._have_cmd = False
        self.limits = 0
        self.holding = True
        self._hold_x: float | None = None
        self.v_est = 0.0

    def set_command(self, t_s: float, x_m: float, xd_m: float) -> None:
        """A new command (position m, velocity m/s) applied from t_s on."""
        self._cmd_x = x_m
        self._cmd_xd = xd_m
        self._cmd_t = t_s
        self._have_cmd = True
        self.holding = False
        self._hold_x = None

    def hold(self) -> None:
        """Stop following commands: hold the present position with limited force."""
        self.holding = True
        self._hold_x = None

    def resume(self, x_meas_m: float) -> None:
        """After a gap in the periods (a stalled process): start again from where the arm is.

        The velocity filter assumes one period between samples, so it starts afresh (a jump over the gap would
        read as a velocity spike and kick the motor), and the reference restarts at the measured position, from
        where the rate limit takes it back to the command (or the hold re-captures the position).
        """
        self._vel = VelocityFilter(self.p.velocity_filter_hz, self.dt)
        self._vel.step(x_meas_m)
        self.v_est = 0.0
        self.x_ref = x_meas_m
        self._hold_x = None

    def step(self, t_s: float, x_meas_m: float) -> float:
        """One control period: measured position in, motor force (N) out."""
        p = self.p
        v = self._vel.step(x_meas_m)
        self.v_est = v
        limits = 0
        if self.holding or not self._have_cmd:
            if self._hold_x is None:
                self._hold_x = x_meas_m
                self.x_ref = x_meas_m
            target, target_v = self._hold_x, 0.0
            flim = p.hold_force_limit_N
        else:
            age = t_s - self._cmd_t
            if age > p.extrapolate_s:
                age = p.extrapolate_s
            target = self._cmd_x + self._cmd_xd * age
            target_v = self._cmd_xd
            flim = p.force_limit_N
        lo, hi = p.workspace_m
        if target < lo:
            target, target_v, limits = lo, 0.0, limits | LIMIT_POSITION
        elif target > hi:
            target, target_v, limits = hi, 0.0, limits | LIMIT_POSITION
        # rate-limited reference: commands faster than v_max never reach the motor
        # and near a workspace bound the reference's speed towards it is at most sqrt(2 a d): it slows down into
        # the bound instead of stopping dead there, which a PD arm moving at v_max would overshoot by millimetres
        d = target - self.x_ref
        if d > 0.0:
            v_up = min(p.v_max_m_s, math.sqrt(2.0 * p.workspace_decel_m_s2 * max(0.0, hi - self.x_ref)))
            if d > v_up * self.dt:
                self.x_ref += v_up * self.dt
                limits |= LIMIT_VELOCITY
                # feed-forward: the command's own velocity, but never against the reference's motion (under a
                # command oscillating faster than v_max it points the other way half the time and drove the arm
                # at 2x v_max) and never above the reference's speed. Not +v_up itself: a command that jumps by a
                # little more than one period's step would then kick the motor with kd x v_max for a period
                target_v = 0.0 if target_v < 0.0 else (v_up if target_v > v_up else target_v)
            else:
                self.x_ref = target
        elif d < 0.0:
            v_dn = min(p.v_max_m_s, math.sqrt(2.0 * p.workspace_decel_m_s2 * max(0.0, self.x_ref - lo)))
            if -d > v_dn * self.dt:
                self.x_ref -= v_dn * self.dt
                limits |= LIMIT_VELOCITY
                target_v = 0.0 if target_v > 0.0 else (-v_dn if target_v < -v_dn else target_v)
            else:
                self.x_ref = target
        else:
            self.x_ref = target
        if target_v > p.v_max_m_s:
            target_v = p.v_max_m_s
        elif target_v < -p.v_max_m_s:
            target_v = -p.v_max_m_s
        self.xd_ref = target_v
        f = p.kp_N_m * (self.x_ref - x_meas_m) + p.kd_Ns_m * (target_v - v)
        # speed governor on the measured velocity: a rate-limited reference that reverses (a command oscillating
        # faster than v_max) leaves the arm behind it, and a linear PD catching up would drive the arm past v_max.
        # Along the motion the force is capped at G (v_max - |v|), G = 5 kd: no effect below v_max - f_lim / G
        # (0.15 m/s by default), zero push at v_max, braking above it
        g = 5.0 * p.kd_Ns_m
        if v > 0.0:
            cap = g * (p.v_max_m_s - v)
            if f > cap:
                f = cap
                if cap < flim:
                    limits |= LIMIT_VELOCITY
        elif v < 0.0:
            cap = g * (-p.v_max_m_s - v)
            if f < cap:
                f = cap
                if cap > -flim:
                    limits |= LIMIT_VELOCITY
        if f > flim:
            f, limits = flim, limits | LIMIT_FORCE
        elif f < -flim:
            f, limits = -flim, limits | LIMIT_FORCE
        self.limits = limits
        return f
