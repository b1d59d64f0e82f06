"""Press records from the MuJoCo physics engine for ``teleop diagnose`` (independent of the project's generators).

A 1-DOF press experiment whose contact, impacts, ringing and bounces come from
MuJoCo's own soft-contact solver, not from equations written here:

* **Tool**: a probe (sphere tip, face at ``qpos(tool_x)``) on a slide joint of
  mass M_t, driven by MuJoCo's ``position`` actuator (kp, kv) with an
  acceleration feed-forward motor, following a scripted reference made of
  minimum-jerk (quintic) moves: slow and fast presses, holds, stairs, taps,
  back-and-forth wobbles, slow ramps; 8–60 s. The encoder reads the tool joint.
* **Contact**: one explicit contact pair, probe–block face, frictionless
  (condim 1), solref drawn as a natural frequency ω = 600–1100 rad/s per unit
  effective mass and a damping ratio 0.1–0.35 (time constant 1/(ω·ratio)), so
  each touch is an engine impact that rings (≈ 100–200 Hz) and fast presses
  kick the light block ahead of the probe (bounce, re-contact). solimp's
  impedance is 0.4–0.6: with 0.9–0.97 the contact's static stiffness
  (∝ d/(1−d)) is ~20× its dynamic one and holds fell into a 250 Hz limit cycle
  on 7 of 12 seeds at this step (0 of 12 at 0.4–0.6); the contact's series
  compliance stays under 0.6 % of the block's spring.
* **Block**: its own body of mass m_o on a slide joint with the joint's spring
  k, damping b (``stiffness``/``damping``, ``springref`` 0 at x_r). The force
  sensor is MuJoCo's ``touch`` sensor on the probe: the contact's normal force.
* Integration: ``implicitfast`` at 0.5 ms (2 steps per 1 kHz sample); x and f of
  a sample are the same engine state (the sensor of a step is computed before
  it integrates).

Effects, through the engine where it has them:

* ``coulomb``: the block joint's ``frictionloss`` F_c (MuJoCo's dry-friction
  constraint, made stiff: solreffriction 2 ms, solimpfriction 0.99; the block
  sticks where its spring cannot beat F_c, measured up to ≈ 0.9·F_c, and
  creeps below 0.1 mm/s there: the constraint is soft).
* ``contact_position``: before each press the block's stop (joint range) is
  moved to u_j = 0.3–1·u_max (u_max ≤ 1.5 mm) inside its spring's rest: the block waits there,
  spring loaded, and is touched away from the rest x_r of its force law.
* ``preload``: a constant applied force F0 holds the block against its stop.
* ``force_delay``: the sensor's reading lags by d = 3–20 ms.
* ``relaxation`` (outside): a Maxwell element built from engine parts: a light
  body on its own slide joint with joint damping c_r = k_r·τ, tied to the block
  by a fixed tendon with stiffness k_r (τ = 0.25–2 s).
* ``backlash`` (outside): the probe sits on its own slide joint inside the
  tool, with a range of ±g/2 (g = 50–300 µm) and a light frictionloss: at a
  reversal the tool travels the play before the probe follows.

and otherwise as ``qfrc_applied`` on the block joint, recomputed every step
from the block's displacement δ (from the spring's rest) and speed, with the
library's own regressors (``common.terms``) so the main parameter is the one
the diagnosis fits: ``cubic_stiffness`` k3·δ³, ``quadratic_damping`` c2·δ̇|δ̇|,
``stribeck`` F_st·exp(−(δ̇/v_s)²)·tanh(δ̇/v_c) (v_s 5–20 mm/s, v_c 1–3 mm/s),
``hunt_crossley`` k_h·δⁿ + λ·δⁿ·δ̇ replacing the joint's spring and damping
(n 1.3–2.5; the block rests on a stop at x_r), and the outside effect
``layered`` k2·max(δ − x_L, 0) (k2 = the size drawn, x_L = 0.3–0.6 of the
typical depth). ``drift`` (outside): the sensor's bias warms up and wanders
(exponential of 5–30 s plus a slow sine), added to the reading.

After simulation: encoder quantisation 1–10 µm, force noise 0.02–0.2 N
(Gaussian), a constant bias ±0.5 N.

Sizes: each effect is drawn at ``ratio`` = 3–50× the force noise (RMS of its
force over the reference's contact samples), unless given.

Usage::

    from tests.helpers import gen_mujoco
    rec = gen_mujoco.generate(["coulomb", "cubic_stiffness"], seed=4)
    gen_mujoco.write_csv("press.csv", rec)          # t,x,f: what `teleop diagnose` reads
    python -m tests.helpers.gen_mujoco out.csv coulomb cubic_stiffness --seed 3

Needs the ``mujoco`` extra (``pip install -e '.[mujoco]'``); ``available()`` says whether it is there.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field

import numpy as np

from common import terms as T
from tests.helpers.gen_impact import write_csv  # the t,x,f CSV `teleop diagnose` reads (no physics in it)

__all__ = ["LIBRARY", "OUTSIDE", "MujocoRecord", "available", "generate", "mjcf", "write_csv"]

LIBRARY = ("coulomb", "stribeck", "hunt_crossley", "cubic_stiffness", "quadratic_damping", "preload",
           "force_delay", "contact_position")
OUTSIDE = ("relaxation", "layered", "drift", "backlash")
DT = 1e-3                   # s, sample period
STEP = 5e-4                 # s, engine time step
SUB = int(round(DT / STEP))
R_TIP = 0.005               # m, probe radius


def available() -> bool:
    try:
        import mujoco  # noqa: F401
    except Exception:
        return False
    return True


@dataclass
class MujocoRecord:
    t: np.ndarray            # s
    x: np.ndarray            # m, encoder (quantised) tool position
    f: np.ndarray            # N, measured contact force (bias, noise, delay, drift)
    f_true: np.ndarray       # N, the engine's contact force (touch sensor, no sensor effects)
    x_block: np.ndarray      # m, block displacement from its spring's rest (qpos of block_x)
    x_tool: np.ndarray       # m, exact tool position
    in_contact: np.ndarray   # bool, f_true > 0
    effects: tuple
    main: dict               # effect -> main parameter in the library's units (n for hunt_crossley, s for delay)
    scale: dict              # effect -> scale of its error (contact_position: mean displacement of the touch)
    params: dict             # everything drawn
    holds: list              # (t0, t1) of the reference's holds in contact
    onsets: list             # t of each press's first touch
    truth_rest_m: float = 0.0
    meta: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------
# the model


def mjcf(P: dict, E: dict, effects: tuple) -> str:
    """The MJCF of one record: tool (probe) and block on slide joints along x, the effects the engine has."""
    hc = "hunt_crossley" in effects
    stop = hc or "preload" in effects or "contact_position" in effects
    k, b = (0.0, 0.0) if hc else (P["k"], P["b"])
    fl = f' frictionloss="{E["F_c"]:.9g}"' if "coulomb" in effects else ""
    rng_attr = ' range="0 0.2"' if stop else ""
    tip_geom = (f'<geom name="tip" type="sphere" size="{R_TIP}" pos="{-R_TIP} 0 0" mass="0"/>'
                f'<site name="touch" type="sphere" size="{1.6 * R_TIP}" pos="{-R_TIP} 0 0"/>')
    if "backlash" in effects:
        g = E["g"]
        tool_inner = (f'<body name="probe" pos="0 0 0"><joint name="probe_x" type="slide" axis="1 0 0" '
                      f'range="{-g / 2:.9g} {g / 2:.9g}" frictionloss="{E["F_play"]:.9g}" solreflimit="0.001 1"/>'
                      f'<inertial pos="0 0 0" mass="{E["m_tip"]:.9g}" diaginertia="1e-5 1e-5 1e-5"/>'
                      f'{tip_geom}</body>')
    else:
        tool_inner = tip_geom
    visco = ""
    tendon = ""
    if "relaxation" in effects:
        visco = (f'<body name="visco" pos="{P["x_r"]:.9g} 0 0"><joint name="visco_x" type="slide" axis="1 0 0" '
                 f'damping="{E["k_r"] * E["tau"]:.9g}"/>'
                 f'<inertial pos="0 0 0" mass="{E["m_v"]:.9g}" diaginertia="1e-6 1e-6 1e-6"/></body>')
        tendon = (f'<tendon><fixed name="maxwell" stiffness="{E["k_r"]:.9g}" springlength="0">'
                  f'<joint joint="block_x" coef="1"/><joint joint="visco_x" coef="-1"/></fixed></tendon>')
    return f"""<mujoco model="gen_mujoco">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{STEP}" integrator="implicitfast" gravity="0 0 0"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="tool" pos="0 0 0">
      <joint name="tool_x" type="slide" axis="1 0 0" damping="{P["b_t"]:.9g}"/>
      <inertial pos="-0.03 0 0" mass="{P["M_t"]:.9g}" diaginertia="1e-3 1e-3 1e-3"/>
      {tool_inner}
    </body>
    <body name="block" pos="{P["x_r"]:.9g} 0 0">
      <joint name="block_x" type="slide" axis="1 0 0" stiffness="{k:.9g}" damping="{b:.9g}" springref="0"{fl}{rng_attr}
             solreflimit="0.002 1" solreffriction="0.002 1" solimpfriction="0.99 0.99 0.001"/>
      <inertial pos="0.01 0 0" mass="{P["m_o"]:.9g}" diaginertia="1e-4 1e-4 1e-4"/>
      <geom name="face" type="box" size="0.01 0.02 0.02" pos="0.01 0 0" mass="0"/>
    </body>
    {visco}
  </worldbody>
  <contact>
    <pair geom1="tip" geom2="face" condim="1" solref="{P["tc"]:.9g} {P["dr"]:.9g}"
          solimp="{P["d0"]:.9g} {P["d1"]:.9g} 0.001 0.5 2"/>
  </contact>
  {tendon}
  <actuator>
    <position name="drive" joint="tool_x" kp="{P["Kp"]:.9g}" kv="{P["Kv"]:.9g}"/>
    <motor name="feedforward" joint="tool_x" gear="1"/>
  </actuator>
  <sensor><touch name="force" site="touch"/></sensor>
</mujoco>
"""


# ---------------------------------------------------------------------------
# reference motion: minimum-jerk moves


class _Script:
    def __init__(self, x0):
        self.p, self.v, self.a = [np.array([x0])], [np.zeros(1)], [np.zeros(1)]
        self.cur = x0
        self.holds = []
        self.presses = []

    @property
    def n(self):
        return sum(len(p) for p in self.p)

    def move(self, x1, v_peak):
        """Quintic point-to-point move to x1 whose peak speed is v_peak (1.875·D/T)."""
        D = x1 - self.cur
        if abs(D) < 1e-9:
            return
        T_ = max(1.875 * abs(D) / v_peak, 0.004)
        m = max(2, int(math.ceil(T_ / DT)))
        T_ = m * DT
        s = np.arange(1, m + 1) / m
        self.p.append(self.cur + D * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5))
        self.v.append(D / T_ * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4))
        self.a.append(D / T_ ** 2 * (60 * s - 180 * s ** 2 + 120 * s ** 3))
        self.cur = x1

    def hold(self, T_, contact=False):
        m = max(1, int(round(T_ / DT)))
        if contact:
            t0 = self.n * DT
            self.holds.append((t0, t0 + m * DT))
        self.p.append(np.full(m, self.cur))
        self.v.append(np.zeros(m))
        self.a.append(np.zeros(m))

    def arrays(self):
        return np.concatenate(self.p), np.concatenate(self.v), np.concatenate(self.a)


def _press_script(rng, x_r, depth, duration_s):
    sc = _Script(x_r - rng.uniform(0.003, 0.008))
    sc.hold(rng.uniform(0.8, 1.5))
    while sc.n * DT < duration_s - 3.0:
        d = depth(rng)
        fast = rng.random() < 0.4
        v_in = rng.uniform(0.04, 0.2) if fast else rng.uniform(0.003, 0.025)
        sc.move(x_r - rng.uniform(0.0015, 0.005), rng.uniform(0.03, 0.1))
        sc.hold(rng.uniform(0.1, 0.4))
        sc.presses.append(sc.n * DT)
        kind = ("hold", "stairs", "tap", "wobble", "ramp")[int(rng.integers(5))]
        if kind == "hold":
            sc.move(x_r + d, v_in)
            sc.hold(rng.uniform(0.6, 4.0), True)
        elif kind == "stairs":
            for lev in sorted(rng.uniform(0.3, 1.0, int(rng.integers(2, 4)))):
                sc.move(x_r + lev * d, v_in)
                sc.hold(rng.uniform(0.4, 1.8), True)
                v_in = rng.uniform(0.003, 0.03)
        elif kind == "tap":
            sc.move(x_r + d, v_in)
            sc.hold(rng.uniform(0.0, 0.05))
        elif kind == "wobble":
            sc.move(x_r + 0.6 * d, v_in)
            sc.hold(rng.uniform(0.2, 0.6), True)
            for _ in range(int(rng.integers(2, 6))):
                sc.move(x_r + rng.uniform(0.8, 1.0) * d, rng.uniform(0.005, 0.06))
                sc.move(x_r + rng.uniform(0.25, 0.5) * d, rng.uniform(0.005, 0.06))
            sc.hold(rng.uniform(0.2, 0.6), True)
        else:
            sc.move(x_r + d, rng.uniform(0.002, 0.006))
            sc.hold(rng.uniform(0.2, 1.0), True)
        sc.move(x_r - rng.uniform(0.002, 0.006), rng.uniform(0.01, 0.15))
        sc.hold(rng.uniform(0.3, 1.2))
    return sc


# ---------------------------------------------------------------------------
# one record


def _logu(rng, lo, hi):
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def _rms(a):
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


def generate(effects=(), seed: int = 0, duration_s: float | None = None, ratio: float | dict | None = None,
             params: dict | None = None) -> MujocoRecord:
    """One record with the named effects (see the module docstring). ``ratio``: effect size in noise units (one
    number, or per effect); ``params``: overrides of any drawn value by name (e.g. ``{"noise_N": 0.05}``)."""
    import mujoco

    effects = tuple(effects)
    for e in effects:
        if e not in LIBRARY + OUTSIDE:
            raise ValueError(f"unknown effect {e!r}; known: {', '.join(LIBRARY + OUTSIDE)}")
    rng = np.random.default_rng(seed)
    P = {"duration_s": duration_s if duration_s is not None else rng.uniform(8.0, 60.0),
         "m_o": _logu(rng, 0.08, 1.0), "k": _logu(rng, 300.0, 4000.0), "zeta": rng.uniform(0.05, 0.7),
         "M_t": _logu(rng, 0.3, 2.0), "Kp": _logu(rng, 1.0e4, 6.0e4), "zeta_t": rng.uniform(0.5, 1.0),
         "b_t": rng.uniform(0.5, 5.0), "w_c": rng.uniform(600.0, 1100.0), "dr": rng.uniform(0.1, 0.35),
         "d0": rng.uniform(0.4, 0.6), "noise_N": _logu(rng, 0.02, 0.2), "encoder_m": _logu(rng, 1e-6, 1e-5),
         "bias_N": rng.uniform(-0.5, 0.5), "x_r": 0.03 + rng.uniform(-0.01, 0.01), "F_max": rng.uniform(3.0, 15.0)}
    P["d1"] = min(P["d0"] + rng.uniform(0.02, 0.05), 0.99)
    if params:
        P.update({k_: v_ for k_, v_ in params.items() if k_ in P})
    P["b"] = 2 * P["zeta"] * math.sqrt(P["k"] * P["m_o"])
    P["Kv"] = 2 * P["zeta_t"] * math.sqrt(P["Kp"] * P["M_t"])
    # MuJoCo's soft contact is a mass-normalised spring-damper: ω ≈ 1/(timeconst·dampratio), ζ ≈ dampratio; ω·STEP
    # ≤ 0.55 keeps the engine's contact resolved (a stiffer ratio makes it chatter at this step)
    P["tc"] = 1.0 / (P["w_c"] * P["dr"])
    x_r, k_lin = P["x_r"], P["k"]

    def depth(r):
        return float(np.clip(r.uniform(0.4, 1.0) * P["F_max"] / k_lin, 0.001, 0.015))

    sc = _press_script(rng, x_r, depth, P["duration_s"])
    ref, ref_v, ref_a = sc.arrays()
    n = len(ref)
    inside = ref > x_r
    de, ve = (ref - x_r)[inside], ref_v[inside]
    d_typ = float(np.quantile(de, 0.9)) if de.size else 0.005

    def size(e):
        q = ratio.get(e) if isinstance(ratio, dict) else ratio
        return (q if q is not None else _logu(rng, 3.0, 50.0)) * P["noise_N"]

    main, E, scale = {}, {}, {}
    for e in effects:
        s = size(e)
        if e == "coulomb":
            E["F_c"] = main[e] = s
        elif e == "stribeck":
            E["v_s"], E["v_c"] = rng.uniform(0.005, 0.02), rng.uniform(0.001, 0.003)
            g = T.term(f"stribeck(v_s={E['v_s']}, v_c={E['v_c']})").regressor(de, ve, 0 * de)
            E["F_st"] = main[e] = s / max(_rms(g), 0.2)
        elif e == "hunt_crossley":
            E["n"] = main[e] = rng.uniform(1.3, 2.5)
            E["k_h"] = k_lin * d_typ ** (1 - E["n"])
            E["lam"] = E["k_h"] * rng.uniform(0.1, 1.0)
        elif e == "cubic_stiffness":
            E["k3"] = main[e] = s / max(_rms(de ** 3), 1e-12)
        elif e == "quadratic_damping":
            E["c2"] = main[e] = s / max(_rms(ve * np.abs(ve)), 1e-9)
        elif e == "preload":
            E["F0"] = main[e] = s
        elif e == "force_delay":
            E["d"] = main[e] = rng.uniform(0.003, 0.02)
        elif e == "contact_position":            # the force step k·u at touch is 1.5× the size drawn
            E["u_max"] = min(1.5 * s / k_lin, 0.4 * d_typ, 1.5e-3)
            E["u_max"] = max(E["u_max"], 1e-4)
            main[e] = x_r
        elif e == "relaxation":                  # the Maxwell force of a step to the typical depth: 1.5× the size
            E["tau"] = rng.uniform(0.25, 2.0)
            E["k_r"], E["m_v"] = 1.5 * s / max(d_typ, 1e-4), 0.005
        elif e == "layered":
            E["x_L"] = rng.uniform(0.3, 0.6) * d_typ
            E["k2"] = s / max(_rms(np.maximum(de - E["x_L"], 0.0)), 1e-6)
        elif e == "drift":
            E["A"] = s
            E["tau_w"], E["T_w"] = rng.uniform(5.0, 30.0), rng.uniform(20.0, 90.0)
            E["phi"], E["w"] = rng.uniform(0, 2 * math.pi), rng.uniform(0.3, 0.8)
        elif e == "backlash":
            E["g"] = rng.uniform(5e-5, 3e-4)
            E["F_play"], E["m_tip"] = 0.3, 0.05
    if params:
        E.update({k_: v_ for k_, v_ in params.items() if k_ in E})
        for e, key in (("coulomb", "F_c"), ("stribeck", "F_st"), ("cubic_stiffness", "k3"), ("preload", "F0"),
                       ("quadratic_damping", "c2"), ("force_delay", "d"), ("hunt_crossley", "n")):
            if e in main and key in params:
                main[e] = params[key]
    P["effects"] = E

    m = mujoco.MjModel.from_xml_string(mjcf(P, E, effects))
    d = mujoco.MjData(m)
    jt, jb = m.joint("tool_x").qposadr[0], m.joint("block_x").qposadr[0]
    db = m.joint("block_x").dofadr[0]
    jr = m.joint("block_x").id

    # applied forces on the block, the library's regressors (common.terms) of δ, δ̇
    laws = []
    if "cubic_stiffness" in effects:
        laws.append((E["k3"], T.term("cubic_stiffness").scalar))
    if "quadratic_damping" in effects:
        laws.append((E["c2"], T.term("quadratic_damping").scalar))
    if "stribeck" in effects:
        laws.append((E["F_st"], T.term(f"stribeck(v_s={E['v_s']}, v_c={E['v_c']})").scalar))
    hc_scalar = T.term(f"hunt_crossley(n={E['n']})").scalar if "hunt_crossley" in effects else None
    x_L, k2 = E.get("x_L", 0.0), E.get("k2", 0.0)
    F0 = E.get("F0", 0.0)
    step_laws = bool(laws) or hc_scalar is not None or k2 > 0

    def applied(q, v):
        f_ = F0
        for c, fn in laws:
            f_ += c * fn(q, v, 0.0)[0]
        if hc_scalar is not None and q > 0:
            p_, pv = hc_scalar(q, v, 0.0)
            f_ += E["k_h"] * p_ + E["lam"] * pv
        if k2 and q > x_L:
            f_ += k2 * (q - x_L)
        return -f_

    latch = "contact_position" in effects
    press_at = [int(round(tp / DT)) - 40 for tp in sc.presses]      # the stop moves 40 ms before each approach ends
    u_drawn = []
    d.qpos[jt] = ref[0]
    if "backlash" in effects:
        d.qpos[m.joint("probe_x").qposadr[0]] = 0.0
    d.qfrc_applied[db] = -F0
    mujoco.mj_forward(m, d)
    X, XB, F = np.empty(n), np.empty(n), np.empty(n)
    qpos, qvel, qfrc, ctrl, sens = d.qpos, d.qvel, d.qfrc_applied, d.ctrl, d.sensordata
    M_ff = P["M_t"] + E.get("m_tip", 0.0)
    step = mujoco.mj_step
    pj = 0
    for i in range(n):
        if latch and pj < len(press_at) and i == press_at[pj]:
            u = rng.uniform(0.3, 1.0) * E["u_max"]
            u_drawn.append(u)
            m.jnt_range[jr, 0] = u
            pj += 1
        ctrl[0] = ref[i]
        ctrl[1] = M_ff * ref_a[i]
        if step_laws:
            for _ in range(SUB - 1):
                qfrc[db] = applied(qpos[jb], qvel[db])
                step(m, d)
            qfrc[db] = applied(qpos[jb], qvel[db])
        elif SUB > 1:
            step(m, d, SUB - 1)
        X[i] = qpos[jt]
        XB[i] = qpos[jb]
        step(m, d)
        F[i] = sens[0]
    t = np.arange(n) * DT
    f_true = F.copy()
    f_sense = np.interp(t - E["d"], t, f_true, left=0.0) if "force_delay" in effects else f_true
    bias = np.full(n, P["bias_N"])
    if "drift" in effects:
        bias = bias + E["A"] * (E["w"] * (1 - np.exp(-t / E["tau_w"]))
                                + (1 - E["w"]) * np.sin(2 * math.pi * t / E["T_w"] + E["phi"]))
    f_meas = f_sense + bias + rng.normal(0.0, P["noise_N"], n)
    x_meas = np.round(X / P["encoder_m"]) * P["encoder_m"]
    if latch:
        E["u"] = u_drawn
        scale["contact_position"] = float(np.mean(u_drawn)) if u_drawn else E["u_max"]
    contact = f_true > 0
    on = np.flatnonzero(contact[1:] & ~contact[:-1]) + 1
    onsets = []
    for tp in sc.presses:
        after = on[on * DT >= tp]
        if len(after):
            onsets.append(float(after[0] * DT))
    return MujocoRecord(t=t, x=x_meas, f=f_meas, f_true=f_true, x_block=XB, x_tool=X, in_contact=contact,
                        effects=effects, main=main, scale=scale, params=P, holds=sc.holds, onsets=onsets,
                        truth_rest_m=x_r, meta={"generator": "gen_mujoco", "seed": seed, "mujoco": mujoco.__version__})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="CSV to write (t,x,f)")
    ap.add_argument("effects", nargs="*", choices=LIBRARY + OUTSIDE, metavar="EFFECT",
                    help="effects to inject: " + ", ".join(LIBRARY + OUTSIDE))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None, help="s (default: 8–60 drawn)")
    ap.add_argument("--ratio", type=float, default=None, help="effect size in noise units (default: 3–50 drawn)")
    a = ap.parse_args(argv)
    if not available():
        ap.error("mujoco not installed (pip install -e '.[mujoco]')")
    write_csv(a.out, generate(a.effects, seed=a.seed, duration_s=a.duration, ratio=a.ratio))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
