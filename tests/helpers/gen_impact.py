"""Two-body impact generator for ``teleop diagnose`` (independent of the simulator and of tests/helpers/csvgen.py).

A 1-DOF press experiment with its own physics, written to check the diagnosis
on data that were not made the way its own generators make them:

* **Tool**: a PD-driven arm of mass M_t (position loop Kp, Kd plus
  acceleration feed-forward) following a scripted reference; the encoder reads
  the arm. It is not a perfect position source: at an impact it is pushed back.
* **Contact**: a stiff penalty spring-damper (k_c 5·10⁴–3·10⁵ N/m, lightly
  damped) between the tool tip and the object, unilateral (it only pushes).
  Every contact therefore starts with an impact that rings at
  √(k_c/m_red)/2π ≈ 50–300 Hz for tens of ms; a fast press kicks the light
  object ahead of the tool, which bounces and re-contacts.
* **Object**: its own mass m_o on a spring-damper to ground (k, b), rest
  position x_r. The force sensor sits in the tool tip and measures the contact
  force only.
* Integration: semi-implicit Euler at 0.2 ms (5 sub-steps per 1 kHz sample),
  friction by an exponential (exact for constant speed) update of a Dahl
  bristle state, relaxation likewise.

Effects (``LIBRARY``: names the diagnosis knows; ``OUTSIDE``: not in its library):

* ``coulomb``: Dahl friction on the object, level F_c, bristle deflection
  z0 = 10–50 µm (not the library's tanh(ẋ/v_s)). The object sticks where its
  spring cannot overcome F_c, so it is touched away from rest.
* ``stribeck``: extra static friction F_st·exp(−(v/v_s)²) (v_s 5–20 mm/s)
  in the same Dahl element (with coulomb: g(v) = F_c + F_st·exp(−(v/v_s)²)).
* ``hunt_crossley``: the suspension is k_h·δⁿ + λ·δⁿ·δ̇ (n 1.3–2.5) instead of k, b;
  the object rests on a stop at x_r.
* ``cubic_stiffness``: + k3·δ³. ``quadratic_damping``: + c2·v|v|.
* ``preload``: the spring is pre-compressed by F0 against a stop at x_r.
* ``force_delay``: the sensor's reading lags by d = 3–20 ms.
* ``contact_position``: between presses a detent holds the object 0.1–1 mm in
  from its rest (its spring loaded), released when touched.
* ``relaxation`` (outside): a Maxwell element (k_r, τ = 0.2–1.5 s) in parallel:
  the force decays during holds.
* ``layered`` (outside): the stiffness steps up by k2 = 1–3·k beyond a depth x_L.
* ``drift`` (outside): the sensor bias drifts (sine of 15–80 s period plus a slope).
* ``backlash`` (outside): a self-locking screw with play g = 50–300 µm between
  the arm (encoder) and the tip: at each reversal the arm travels g before the
  tip moves.

Sizes: each effect is drawn at ``ratio`` = 3–50× the force noise (RMS of its
force over the contact samples, estimated from the reference motion), unless
given.

Usage::

    from tests.helpers import gen_impact
    rec = gen_impact.generate(["coulomb", "cubic_stiffness"], seed=4)
    gen_impact.write_csv("press.csv", rec)         # t,x,f: what `teleop diagnose` reads
    python -m tests.helpers.gen_impact out.csv --effect coulomb --seed 3
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LIBRARY", "OUTSIDE", "ImpactRecord", "generate", "write_csv", "random_case"]

LIBRARY = ("coulomb", "stribeck", "hunt_crossley", "cubic_stiffness", "quadratic_damping", "preload",
           "force_delay", "contact_position")
OUTSIDE = ("relaxation", "layered", "drift", "backlash")
SUB = 5                     # sub-steps per sample


@dataclass
class ImpactRecord:
    t: np.ndarray            # s
    x: np.ndarray            # m, encoder (quantised) arm position
    f: np.ndarray            # N, measured contact force (bias, noise, delay, drift)
    f_true: np.ndarray       # N, contact force (no sensor effects)
    x_tip: np.ndarray        # m, exact tip position
    x_obj: np.ndarray        # m, object position
    in_contact: np.ndarray   # bool
    effects: tuple           # injected effects
    main: dict               # effect -> main parameter in the library's units (n for hunt_crossley, s for delay)
    params: dict             # everything drawn
    holds: list              # (t0, t1) of the reference's holds in contact
    onsets: list             # t of each first touch of a press
    truth_rest_m: float = 0.0
    meta: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------
# reference motion


class _Ref:
    """Reference position r, velocity, acceleration, built from trapezoid and sine pieces."""

    def __init__(self, dt, x0):
        self.dt = dt
        self.r, self.v, self.a = [], [], []
        self.cur = x0
        self.holds = []

    @property
    def n(self):
        return sum(len(p) for p in self.r)

    def trapezoid(self, x1, v_max, a_max):
        """Trapezoid velocity profile (bang-cruise-bang acceleration) from cur to x1."""
        d = x1 - self.cur
        s = math.copysign(1.0, d) if d else 1.0
        D = abs(d)
        if D < 1e-12:
            return
        ta = v_max / a_max
        if a_max * ta * ta > D:          # triangle
            ta = math.sqrt(D / a_max)
            v_max = a_max * ta
        tc = (D - a_max * ta * ta) / v_max
        T = 2 * ta + tc
        n = max(2, int(math.ceil(T / self.dt)))
        tt = np.arange(1, n + 1) * (T / n)
        p = np.where(tt < ta, 0.5 * a_max * tt ** 2,
                     np.where(tt < ta + tc, 0.5 * a_max * ta ** 2 + v_max * (tt - ta),
                              D - 0.5 * a_max * np.maximum(T - tt, 0) ** 2))
        v = np.where(tt < ta, a_max * tt, np.where(tt < ta + tc, v_max, a_max * np.maximum(T - tt, 0)))
        a = np.where(tt < ta, a_max, np.where(tt < ta + tc, 0.0, -a_max))
        self.r.append(self.cur + s * p)
        self.v.append(s * v)
        self.a.append(s * a)
        self.cur = x1

    def hold(self, T, in_contact=False):
        n = max(1, int(round(T / self.dt)))
        if in_contact:
            t0 = self.n * self.dt
            self.holds.append((t0, t0 + n * self.dt))
        self.r.append(np.full(n, self.cur))
        self.v.append(np.zeros(n))
        self.a.append(np.zeros(n))

    def sine(self, amp, freq, cycles):
        n = int(round(cycles / freq / self.dt))
        tt = np.arange(1, n + 1) * self.dt
        w = 2 * math.pi * freq
        env = np.sin(math.pi * tt / tt[-1]) ** 2          # smooth start and end
        denv = math.pi / tt[-1] * np.sin(2 * math.pi * tt / tt[-1])
        s = np.sin(w * tt)
        self.r.append(self.cur + amp * env * s)
        self.v.append(amp * (denv * s + env * w * np.cos(w * tt)))
        self.a.append(np.gradient(self.v[-1], self.dt))

    def arrays(self):
        return np.concatenate(self.r), np.concatenate(self.v), np.concatenate(self.a)


def _script(rng, dt, x_r, depth_of, duration_s):
    gap0 = rng.uniform(0.002, 0.006)
    ref = _Ref(dt, x_r - gap0)
    ref.hold(rng.uniform(0.6, 1.2))
    presses = []
    kinds = ["hold", "tap", "steps", "sine"]
    while ref.n * dt < duration_s - 2.5:
        kind = kinds[int(rng.integers(len(kinds)))] if rng.random() < 0.7 else "hold"
        d = depth_of(rng)
        fast = rng.random() < 0.45
        v_in = rng.uniform(0.04, 0.2) if fast else rng.uniform(0.004, 0.025)
        a_max = rng.uniform(1.0, 6.0)
        gap = rng.uniform(0.002, 0.006)
        ref.trapezoid(x_r - gap, 0.1, 2.0)
        ref.hold(rng.uniform(0.05, 0.3))
        presses.append(ref.n * dt)
        if kind == "steps":
            ref.trapezoid(x_r + 0.5 * d, v_in, a_max)
            ref.hold(rng.uniform(0.3, 1.5), True)
            ref.trapezoid(x_r + d, rng.uniform(0.004, 0.03), a_max)
            ref.hold(rng.uniform(0.5, 2.0), True)
        elif kind == "sine":
            ref.trapezoid(x_r + 0.6 * d, v_in, a_max)
            ref.hold(rng.uniform(0.1, 0.4), True)
            ref.sine(0.3 * d, rng.uniform(0.5, 3.0), int(rng.integers(1, 4)))
            ref.hold(rng.uniform(0.1, 0.5), True)
        elif kind == "tap":
            ref.trapezoid(x_r + d, v_in, a_max)
        else:
            ref.trapezoid(x_r + d, v_in, a_max)
            ref.hold(rng.uniform(0.5, 4.0), True)
        ref.trapezoid(x_r - rng.uniform(0.002, 0.006), rng.uniform(0.01, 0.15), rng.uniform(1.0, 6.0))
        ref.hold(rng.uniform(0.3, 1.5))
    return ref, presses


# ---------------------------------------------------------------------------
# the case


def _logu(rng, lo, hi):
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def random_case(rng: np.random.Generator) -> tuple:
    """A case as the benchmark draws it: (), one, two or three library effects, or one outside effect."""
    u = rng.random()
    lib = list(LIBRARY)
    if u < 0.15:
        return ()
    if u < 0.45:
        return (lib[int(rng.integers(len(lib)))],)
    if u < 0.70:
        return tuple(sorted(rng.choice(lib, 2, replace=False).tolist()))
    if u < 0.85:
        return tuple(sorted(rng.choice(lib, 3, replace=False).tolist()))
    return (OUTSIDE[int(rng.integers(len(OUTSIDE)))],)


def generate(effects=(), seed: int = 0, duration_s: float | None = None, ratio: float | dict | None = None,
             params: dict | None = None) -> ImpactRecord:
    """One record with the named effects (see the module docstring). ``ratio``: effect size in noise units
    (one number, or per effect); ``params``: overrides of any drawn value by name (e.g. ``{"noise_N": 0.05}``)."""
    effects = tuple(effects)
    for e in effects:
        if e not in LIBRARY + OUTSIDE:
            raise ValueError(f"unknown effect {e!r}; known: {', '.join(LIBRARY + OUTSIDE)}")
    rng = np.random.default_rng(seed)
    P = {}
    P["duration_s"] = duration_s if duration_s is not None else rng.uniform(8.0, 60.0)
    P["m_o"] = _logu(rng, 0.08, 1.0)
    P["k"] = _logu(rng, 300.0, 4000.0)
    P["b"] = 2 * rng.uniform(0.05, 0.7) * math.sqrt(P["k"] * P["m_o"])
    P["M_t"] = _logu(rng, 0.3, 2.0)
    P["Kp"] = _logu(rng, 1.0e4, 5.0e4)
    P["Kd"] = 2 * 0.7 * math.sqrt(P["Kp"] * P["M_t"])
    P["k_c"] = _logu(rng, 5.0e4, 3.0e5)
    m_red = P["m_o"] * P["M_t"] / (P["m_o"] + P["M_t"])
    P["b_c"] = 2 * rng.uniform(0.02, 0.15) * math.sqrt(P["k_c"] * m_red)
    P["noise_N"] = _logu(rng, 0.02, 0.2)
    P["encoder_m"] = _logu(rng, 1e-6, 1e-5)
    P["bias_N"] = rng.uniform(-1.0, 1.0)
    P["x_r"] = 0.03 + rng.uniform(-0.01, 0.01)
    P["F_max"] = rng.uniform(3.0, 15.0)
    if params:
        P.update({k: v for k, v in params.items() if k in P})
    dt = 1e-3
    hc = "hunt_crossley" in effects
    F_max = P["F_max"]
    k_lin = P["k"]

    def depth_of(r):
        return float(np.clip(r.uniform(0.4, 1.0) * F_max / k_lin, 0.0012, 0.015))

    ref, presses = _script(rng, dt, P["x_r"], depth_of, P["duration_s"])
    r, rv, ra = ref.arrays()
    n = len(r)
    x_r = P["x_r"]
    # regressor sizes on the reference's contact samples, to size the effects in noise units
    inside = r > x_r
    de = np.where(inside, r - x_r, 0.0)[inside]
    ve = rv[inside]
    rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if len(a) else 1.0  # noqa: E731
    d_typ = float(np.quantile(de, 0.9)) if len(de) else 0.005

    def size(e):
        if isinstance(ratio, dict):
            q = ratio.get(e)
        else:
            q = ratio
        return (q if q is not None else _logu(rng, 3.0, 50.0)) * P["noise_N"]

    main = {}
    E = {}
    for e in effects:
        s = size(e)
        if e == "coulomb":
            E["F_c"] = s
            main[e] = s
        elif e == "stribeck":
            E["v_s"] = rng.uniform(0.005, 0.02)
            E["F_st"] = s / max(rms(np.exp(-(ve / E["v_s"]) ** 2)), 0.2)
            main[e] = E["F_st"]
        elif e == "hunt_crossley":
            E["n"] = rng.uniform(1.3, 2.5)
            E["k_h"] = k_lin * d_typ ** (1 - E["n"])
            E["lam"] = E["k_h"] * rng.uniform(0.1, 1.0)
            main[e] = E["n"]
        elif e == "cubic_stiffness":
            E["k3"] = s / max(rms(de ** 3), 1e-12)
            main[e] = E["k3"]
        elif e == "quadratic_damping":
            E["c2"] = s / max(rms(ve * np.abs(ve)), 1e-9)
            main[e] = E["c2"]
        elif e == "preload":
            E["F0"] = s
            main[e] = s
        elif e == "force_delay":
            E["d"] = rng.uniform(0.003, 0.02)
            main[e] = E["d"]
        elif e == "contact_position":
            E["u_max"] = float(np.clip(s / k_lin, 1e-4, 0.3 * d_typ))
            main[e] = x_r
        elif e == "relaxation":
            E["tau"] = rng.uniform(0.2, 1.5)
            E["k_r"] = s / max(d_typ, 1e-4)
        elif e == "layered":
            E["x_L"] = rng.uniform(0.3, 0.6) * d_typ
            E["k2"] = rng.uniform(1.0, 3.0) * k_lin
        elif e == "drift":
            E["A"] = s
            E["T"] = rng.uniform(15.0, 80.0)
            E["phi"] = rng.uniform(0, 2 * math.pi)
            E["slope"] = rng.uniform(-1, 1) * s / max(P["duration_s"], 1.0)
        elif e == "backlash":
            E["g"] = rng.uniform(5e-5, 3e-4)
    P["effects"] = E
    if params:
        E.update({k: v for k, v in params.items() if k in E})
        for e, key in (("coulomb", "F_c"), ("stribeck", "F_st"), ("cubic_stiffness", "k3"),
                       ("quadratic_damping", "c2"), ("preload", "F0"), ("force_delay", "d"), ("hunt_crossley", "n")):
            if e in main and key in params:
                main[e] = params[key]

    # ----- integration
    h = dt / SUB
    m_o, k, b = P["m_o"], P["k"], P["b"]
    M_t, Kp, Kd, k_c, b_c = P["M_t"], P["Kp"], P["Kd"], P["k_c"], P["b_c"]
    F_c = E.get("F_c", 0.0)
    F_st = E.get("F_st", 0.0)
    v_s = E.get("v_s", 0.01)
    fric = F_c > 0 or F_st > 0
    z0 = rng.uniform(1e-5, 5e-5)
    sigma0 = (F_c + F_st) / z0 if fric else 0.0
    n_hc, k_h, lam = E.get("n", 1.0), E.get("k_h", 0.0), E.get("lam", 0.0)
    k3, c2, F0 = E.get("k3", 0.0), E.get("c2", 0.0), E.get("F0", 0.0)
    tau, k_r = E.get("tau", 1.0), E.get("k_r", 0.0)
    x_L, k2 = E.get("x_L", 0.0), E.get("k2", 0.0)
    g = E.get("g", 0.0)
    stop = hc or F0 > 0
    latch = "contact_position" in effects
    u_max = E.get("u_max", 0.0)
    e_r = math.exp(-h / tau)

    xt, vt = float(r[0]), 0.0          # arm (encoder side)
    tip = xt                          # tool tip (differs from xt only with backlash)
    vtip, engaged = 0.0, True
    xo, vo = x_r, 0.0                 # object
    z, Fr = 0.0, 0.0
    latched = False
    press_i = 0
    press_samples = [int(round(tp / dt)) for tp in presses]
    X = np.empty(n)
    TIP = np.empty(n)
    XO = np.empty(n)
    F = np.empty(n)
    exp, sqrt_, copysign = math.exp, math.sqrt, math.copysign
    for i in range(n):
        if latch and press_i < len(press_samples) and i == press_samples[press_i] - 30:
            latched = True                                # the detent catches the object, spring loaded
            xo, vo = x_r + rng.uniform(0.3, 1.0) * u_max, 0.0
            press_i += 1
        ri, rvi, rai = r[i], rv[i], ra[i]
        fc = 0.0
        for _ in range(SUB):
            p = tip - xo
            if p > 0:
                fc = k_c * p + b_c * ((vt if g == 0 else vtip) - vo)
                if fc < 0:
                    fc = 0.0
            else:
                fc = 0.0
            # arm
            f_motor = Kp * (ri - xt) + Kd * (rvi - vt) + M_t * rai
            load = fc if (g == 0 or engaged) else 0.0
            at = (f_motor - load) / M_t
            vt += at * h
            xt += vt * h
            if g == 0:
                tip = xt
                vtip = vt
            else:                                          # play operator: self-locking screw with play g
                if xt - tip > 0.5 * g:
                    tip = xt - 0.5 * g
                    vtip, engaged = vt, True
                elif tip - xt > 0.5 * g:
                    tip = xt + 0.5 * g
                    vtip, engaged = vt, True
                else:
                    vtip, engaged = 0.0, False
            # object
            if latched:
                if fc > 0:
                    latched = False
                else:
                    continue
            dlt = xo - x_r
            if hc:
                fs = 0.0
                if dlt > 0:
                    pw = dlt ** n_hc
                    fs = k_h * pw + lam * pw * vo
            else:
                fs = k * dlt + b * vo + (F0 if stop else 0.0)
            if k3:
                fs += k3 * dlt * dlt * dlt
            if c2:
                fs += c2 * vo * abs(vo)
            if k2 and dlt > x_L:
                fs += k2 * (dlt - x_L)
            if k_r:
                Fr = Fr * e_r + k_r * tau * (1 - e_r) * vo
                fs += Fr
            if fric:
                gv = F_c + F_st * exp(-(vo / v_s) ** 2)
                if gv > 1e-9:
                    zs = copysign(gv / sigma0, vo) if vo != 0 else z
                    z = zs + (z - zs) * exp(-sigma0 * abs(vo) * h / gv)
                else:
                    z = 0.0
                fs += sigma0 * z
            ao = (fc - fs) / m_o
            vo += ao * h
            xo += vo * h
            if stop and xo < x_r:
                xo = x_r
                if vo < 0:
                    vo = 0.0
        X[i] = xt
        TIP[i] = tip
        XO[i] = xo
        F[i] = fc
    t = np.arange(n) * dt
    f_true = F.copy()
    f_sense = f_true
    if "force_delay" in effects:
        f_sense = np.interp(t - E["d"], t, f_true, left=0.0)
    bias = np.full(n, P["bias_N"])
    if "drift" in effects:
        bias = bias + E["A"] * np.sin(2 * math.pi * t / E["T"] + E["phi"]) + E["slope"] * t
    f_meas = f_sense + bias + rng.normal(0.0, P["noise_N"], n)
    x_meas = np.round(X / P["encoder_m"]) * P["encoder_m"]
    contact = f_true > 0
    on = np.flatnonzero(contact[1:] & ~contact[:-1]) + 1
    onsets = []
    for tp in presses:
        after = on[on * dt >= tp]
        if len(after):
            onsets.append(float(after[0] * dt))
    return ImpactRecord(t=t, x=x_meas, f=f_meas, f_true=f_true, x_tip=TIP, x_obj=XO, in_contact=contact,
                        effects=effects, main=main, params=P, holds=ref.holds, onsets=onsets, truth_rest_m=x_r,
                        meta={"generator": "gen_impact", "seed": seed})


def write_csv(path, rec: ImpactRecord) -> None:
    """``t,x,f`` with a header: the form ``teleop diagnose`` reads."""
    np.savetxt(path, np.column_stack([rec.t, rec.x, rec.f]), fmt=["%.4f", "%.8f", "%.5f"], delimiter=",",
               header="t,x,f", comments="")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--effect", action="append", default=[], choices=LIBRARY + OUTSIDE)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--ratio", type=float, default=None, help="effect size in noise units (default: 3–50 drawn)")
    a = ap.parse_args(argv)
    write_csv(a.out, generate(a.effect, seed=a.seed, duration_s=a.duration, ratio=a.ratio))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
