"""SECOND HOLD-OUT generator for the diagnosis accuracy benchmark. Do not tune on it.

Rule: the records this module makes must NEVER be inspected (plotted, diagnosed
one by one, their failures read) while the diagnosis (``common/diagnosis/``) or
its thresholds are being tuned. Its only use is the aggregate figure of
``bench/bench_diagnosis_accuracy.py --generators holdout2``, read after a change
is finished. A diagnosis that is right on the other generators and wrong here
was fitted to them. If this generator was looked at while tuning, say so where
the figures are reported, and write a new hold-out.

Written apart from the diagnosis and from the other generators (only their
docstrings, interface and ``random_case`` signature were read; none of their
code or draws is used), with other physics, numerics, motions and sensors:

* **Operator and arm**: a palpation session by hand. The operator's hand is an
  impedance (K_h 300–2500 N/m, damping ratio 0.4–1 on the arm) pulling the
  handle of an arm of reflected mass M_a 0.15–0.8 kg (viscous drive loss b_a)
  towards a hand target that carries a physiological tremor (two 7–12 Hz
  components of 2–15 µm). The tool's position comes out of the dynamics: it is
  not a position source. Motions: sinusoidal tap palpation at 1–3 Hz (often
  leaving the surface at the top of each cycle), multi-sine scans (3–5 sines of
  0.2–4 Hz in a taper window about a mean depth), and slow cycloidal sweeps
  with 1–3 dwells of 1–4 s; free hovering between them; 8–60 s. The hand
  target is planned as a depth into the object and pushed beyond it by the
  force the operator expects to need (k·depth + preload)/K_h.
* **Contact**: rigid and unilateral. At a touch the tool and the object merge
  in a perfectly inelastic impact (momentum kept, the touch time located inside
  the step); they then move as one body while the contact force, from the
  constraint, stays positive, and part when it would pull. The object is a
  tissue-like body of mass m on its own law (k, b and the effects below) that
  can not rise above its surface x_r (a stop there); after a release it
  returns on its own dynamics.
* **Numerics**: exponential integrator: the linear part of each mode (free
  tool, free object, the merged body) is propagated exactly with the closed-form
  2×2 matrix exponential (zero-order hold of the inputs, hand target at the
  step's midpoint); the effects' position terms are explicit inputs, and the
  velocity-only terms (friction, quadratic damping) a backward-Euler sub-step
  (Lie splitting) solved by a bracketed Newton iteration. Two steps per sample
  interval on the sensor's own clock: sample times jitter ±50 µs, so the step
  length changes every sample.
* **Sensor chain**: the contact force through a strain gauge with a first-order
  lag (corner 200–600 Hz, exact discretisation of the step-averaged force),
  white noise 0.02–0.2 N, a constant bias ±0.5 N, an ADC (14 or 16 bits over
  ±30–100 N, clipped); the position from a motor-side encoder behind the drive
  (resolution 1–10 µm at the tool).

Effects, injected as exactly the library's terms (``common.terms``) of the
object's deflection y = x − x_r and its speed, so the truth is defined:

* ``coulomb`` F_c·tanh(ẏ/v_s) (v_s 0.5–4 mm/s); ``stribeck``
  F_st·exp(−(ẏ/v_s)²)·tanh(ẏ/v_c) (v_s 4–15 mm/s, v_c 0.5–2.5 mm/s);
  ``cubic_stiffness`` k3·y³; ``quadratic_damping`` c2·ẏ|ẏ|.
* ``preload`` F0: the tissue presses on its surface stop with F0; a touch
  first loads the stop (the tool is held there), then the object moves.
* ``hunt_crossley``: a Hertz-like tissue k_h·yⁿ + λ·yⁿ·ẏ replacing the linear
  k and b (n 1.3–2.5; k_h matches k at the typical depth, λ matches b there).
* ``force_delay``: a transport delay d = 3–20 ms in the amplifier. main: d plus
  the lag the chain has anyway, which a slow signal sees as a delay (the
  gauge's time constant and half a step of the step-averaged force,
  0.5–1.05 ms).
* ``contact_position``: a slow-release surface. When the unloading force of a
  press (one that went over 2·k·u) falls under k·u, the surface is caught at
  that depth and creeps back with τ 3–20 s; the next touch finds it still in
  and releases it. main: x_r; ``scale``: the mean depth at the touches.

Outside the library: ``relaxation`` quasi-linear viscoelastic tissue (a
two-term Prony series on the deflection, τ 0.15–0.6 s and 1.5–6 s);
``layered`` a stiffer inclusion under the surface (k2·w·softplus((y − y_L)/w),
a rounded kink at depth y_L); ``drift`` the gauge's bias wanders along a
smoothed random polyline (zero at the start); ``backlash`` play g in the drive
(2·size/k, at most 0.1–0.4 mm): the motor-side encoder lags the tool by up to
g/2 at each reversal.

Sizes: each effect is drawn at ``ratio`` = 3–50× the force noise (RMS of its
force over the contact samples), unless given: estimated first from the
planned motion (the quasi-static deflection the operator aims for), then,
because the operator drives a force and an effect changes the motion it was
sized on (a stiffer object is pressed less deep), corrected on the simulated
motion with up to two reruns (factor 0.5–4 each). Friction amplitudes are
capped at 0.8·k·d_typ (the operator must still move the object); an effect
the operator can not drive to its size stays below it. ``params["effects"]``
holds the drawn ``size_N`` and the ``size_realised_N``.

Usage: ``gen_holdout2.generate(effects, seed)`` returns an object with ``t``,
``x``, ``f`` (what ``teleop diagnose`` reads), ``effects``, ``main`` (the main
parameter of each library effect in the library's units), ``scale`` and
``params``; ``random_case(rng)`` draws a case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LIBRARY", "OUTSIDE", "Holdout2Record", "generate", "random_case"]

LIBRARY = ("coulomb", "stribeck", "hunt_crossley", "cubic_stiffness", "quadratic_damping", "preload", "force_delay",
           "contact_position")
OUTSIDE = ("relaxation", "layered", "drift", "backlash")
SAMPLE_S = 1e-3          # nominal sample period (the sensor's clock jitters about it)
JITTER_S = 50e-6         # ± sample-time jitter
RESIZE_PASSES = 2         # reruns to bring the effects' RMS to their drawn size
SUBSTEPS = 2             # integration steps per sample interval
_FREE, _BONDED, _BLOCKED = 0, 1, 2
_SLOW_M_S = 5e-3         # below this the merged body coming back onto the surface stop stays on it (no chatter)


@dataclass
class Holdout2Record:
    t: np.ndarray                 # s, jittered sample times
    x: np.ndarray                 # m, encoder (motor side), into the object positive
    f: np.ndarray                 # N, force sensor reading
    effects: tuple
    main: dict                    # library effect -> main parameter (library units)
    scale: dict                   # contact_position -> displacement scale (m)
    params: dict                  # everything drawn
    x_true: np.ndarray = field(repr=False, default=None)     # m, tool position at t
    f_true: np.ndarray = field(repr=False, default=None)     # N, contact force (step average ending at t)
    in_contact: np.ndarray = field(repr=False, default=None)  # merged or on the stop at t
    y_des: np.ndarray = field(repr=False, default=None)      # m, the planned deflection at t (negative: off)


def random_case(rng: np.random.Generator) -> tuple:
    """(), one, two or three library effects, or one outside effect (the bench's shares)."""
    u = rng.random()
    if u < 0.15:
        return ()
    if u < 0.45:
        return (LIBRARY[int(rng.integers(len(LIBRARY)))],)
    if u < 0.70:
        return tuple(sorted(rng.choice(LIBRARY, 2, replace=False).tolist()))
    if u < 0.85:
        return tuple(sorted(rng.choice(LIBRARY, 3, replace=False).tolist()))
    return (OUTSIDE[int(rng.integers(len(OUTSIDE)))],)


def _logu(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _rms(a):
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


# ---------------------------------------------------------------------------
# exact propagation of  M·ÿ = −K·y − B·ẏ + u  (u held over the step)


def _exp2(K, B, M, h):
    """Φ = exp(A·h) and Γ = ∫exp(A·s)ds·(0, 1/M) of A = [[0, 1], [−K/M, −B/M]], for an array of h (K > 0)."""
    h = np.asarray(h, float)
    a, c = K / M, B / M
    sig = -0.5 * c
    disc = 0.25 * c * c - a
    e = np.exp(sig * h)
    if disc < 0:
        w = math.sqrt(-disc)
        C, S = np.cos(w * h), np.sin(w * h) / w
    elif disc > 0:
        mu = math.sqrt(disc)
        C, S = np.cosh(mu * h), np.sinh(mu * h) / mu
    else:
        C, S = np.ones_like(h), h.copy()
    p11, p12, p21, p22 = e * (C + 0.5 * c * S), e * S, -a * e * S, e * (C - 0.5 * c * S)
    g1, g2 = (1.0 - p22 - c * p12) / (a * M), p12 / M
    return p11, p12, p21, p22, g1, g2


def _exp2_one(K, B, M, h):
    """:func:`_exp2` for one step length, as 1-element lists (the loop's layout)."""
    return [[float(v[0])] for v in _exp2(K, B, M, np.array([h]))]


# ---------------------------------------------------------------------------
# the operator's plan: a planned deflection y_des(t) (m; negative: the tool is off the surface)


def _cyc(u):
    """Cycloidal motion profile 0 → 1 on u ∈ [0, 1] (zero speed and acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u - np.sin(2 * np.pi * u) / (2 * np.pi)


class _Plan:
    def __init__(self):
        self.segs = []        # (t0, t1, fn(tau) -> y)
        self.t = 0.0
        self.y = 0.0
        self.holds = []       # (t0, t1) of the dwells in contact
        self.kinds = []

    def add(self, T, fn, y_end):
        self.segs.append((self.t, self.t + T, fn))
        self.t += T
        self.y = y_end

    def move(self, y1, T):
        y0 = self.y
        self.add(T, lambda tau, y0=y0, y1=y1, T=T: y0 + (y1 - y0) * _cyc(tau / T), y1)

    def hold(self, T, wander=0.0, f_w=0.3, ph=0.0):
        y0 = self.y
        self.add(T, lambda tau, y0=y0: y0 + wander * np.sin(np.pi * np.clip(tau / T, 0, 1)) * np.sin(
            2 * np.pi * f_w * tau + ph), y0)

    def __call__(self, t):
        t = np.asarray(t, float)
        out = np.full(t.shape, self.y)
        for t0, t1, fn in self.segs:
            m = (t >= t0) & (t < t1)
            if m.any():
                out[m] = fn(t[m] - t0)
        return out


def _plan(rng, dur, d_typ):
    """The session: hover, then palpation episodes until ``dur`` (tap, multi-sine scan, sweep with dwells)."""
    P = _Plan()
    gap = rng.uniform(2e-3, 12e-3)
    P.y = -gap
    P.hold(rng.uniform(0.5, 1.5), wander=rng.uniform(0, 0.4) * gap, ph=rng.uniform(0, 6.3))
    kinds = []
    while P.t < dur:
        kinds.append(("tap", "scan", "sweep")[int(rng.choice(3, p=[0.35, 0.3, 0.35]))])
        d_ep = d_typ * rng.uniform(0.5, 1.2)
        k = kinds[-1]
        if k == "tap":
            f_p = rng.uniform(1.0, 3.0)
            n_c = int(rng.integers(3, 11))
            y_lo = rng.uniform(-1.5e-3, 0.25 * d_ep)
            y_hi = d_ep
            P.move(y_lo, rng.uniform(0.4, 1.2))
            P.add(n_c / f_p, lambda tau, lo=y_lo, hi=y_hi, f=f_p: lo + (hi - lo) * 0.5 * (1 - np.cos(2 * np.pi * f * tau)),
                  y_lo)
        elif k == "scan":
            y_m = d_ep * rng.uniform(0.45, 0.7)
            n_s = int(rng.integers(3, 6))
            fr = np.exp(rng.uniform(math.log(0.2), math.log(4.0), n_s))
            am = fr ** -0.5 * rng.uniform(0.5, 1.0, n_s)
            am *= y_m * rng.uniform(0.6, 1.05) / am.sum()
            ph = rng.uniform(0, 2 * np.pi, n_s)
            T = rng.uniform(3.0, 10.0)
            tap = 0.6

            def scan(tau, y_m=y_m, fr=fr, am=am, ph=ph, T=T, tap=tap):
                w = np.clip(np.minimum(tau, T - tau) / tap, 0, 1)
                w = 0.5 * (1 - np.cos(np.pi * w))
                s = (am[None, :] * (np.sin(2 * np.pi * fr[None, :] * tau[:, None] + ph[None, :])
                                    - np.sin(ph[None, :]))).sum(axis=1)
                return y_m + w * s

            P.move(y_m, rng.uniform(0.4, 1.5))
            P.add(T, scan, y_m)
        else:
            n_l = int(rng.integers(1, 4))
            P.move(0.0 - rng.uniform(0.2e-3, 1e-3), rng.uniform(0.3, 0.8))
            for j in range(n_l):
                y1 = d_ep * (j + 1) / n_l * rng.uniform(0.85, 1.0)
                v_r = _logu(rng, 1e-3, 8e-3)
                P.move(y1, max(0.2, 2 * abs(y1 - P.y) / v_r))      # cycloid: mean speed v_r/2 .. peak v_r
                t0 = P.t
                P.hold(rng.uniform(1.0, 4.0))
                P.holds.append((t0, P.t))
        gap = rng.uniform(2e-3, 12e-3)
        v_out = _logu(rng, 3e-3, 40e-3)
        P.move(-gap, max(0.2, 2 * abs(P.y + gap) / v_out))
        P.hold(rng.uniform(0.4, 2.5), wander=rng.uniform(0, 0.4) * gap, ph=rng.uniform(0, 6.3))
    P.kinds = kinds
    return P


# ---------------------------------------------------------------------------


def _draw_base(rng, params):
    p = {}
    p["noise_N"] = _logu(rng, 0.02, 0.2)
    p["k"] = _logu(rng, 250.0, 3000.0)
    p["m"] = _logu(rng, 0.1, 1.0)
    p["zeta"] = rng.uniform(0.1, 0.8)
    p["M_a"] = _logu(rng, 0.15, 0.8)
    p["b_a"] = rng.uniform(0.2, 2.0)
    p["K_h"] = _logu(rng, 300.0, 2500.0)
    p["zeta_h"] = rng.uniform(0.4, 1.0)
    p["F_typ"] = _logu(rng, 2.0, 8.0)
    p["x_r"] = rng.uniform(0.02, 0.12)
    p["duration_s"] = rng.uniform(8.0, 60.0)
    p["t0_s"] = rng.uniform(0.0, 2.0)
    p["gauge_hz"] = rng.uniform(200.0, 600.0)
    p["bias_N"] = rng.uniform(-0.5, 0.5)
    p["adc_fs_N"] = rng.uniform(30.0, 100.0)
    p["adc_bits"] = int(rng.choice([14, 16]))
    p["encoder_m"] = _logu(rng, 1e-6, 1e-5)
    p["tremor"] = [(rng.uniform(7.0, 12.0), _logu(rng, 2e-6, 15e-6), rng.uniform(0, 2 * np.pi)) for _ in range(2)]
    p.update(params or {})
    p["b"] = p.get("b", p["zeta"] * 2 * math.sqrt(p["k"] * p["m"]))
    p["B_h"] = p.get("B_h", p["zeta_h"] * 2 * math.sqrt(p["K_h"] * p["M_a"]))
    p["d_typ"] = float(np.clip(p["F_typ"] / p["k"], 1.5e-3, 12e-3))
    if 2 * p["adc_fs_N"] / 2 ** p["adc_bits"] > 0.5 * p["noise_N"]:
        p["adc_bits"] = 16
    return p


def _effect_rng(seed, name):
    return np.random.default_rng([int(seed), 7919, (LIBRARY + OUTSIDE).index(name)])


def _prony_states(y, v, dt, taus):
    """q_i of q̇ = ẏ − q/τ for each τ, on a sampled path (exact for piecewise-constant ẏ)."""
    out = []
    for tau in taus:
        a = math.exp(-dt / tau)
        q = np.empty_like(y)
        acc = 0.0
        for i in range(len(y)):
            acc = a * acc + tau * (1 - a) * v[i]
            q[i] = acc
        out.append(q)
    return out


def _draw_effects(seed, effects, base, ratio, y_qs, v_qs, c_qs, t_s):
    """Parameters of each effect from its own stream (adding an effect leaves the others' draws alone)."""
    k, b, noise = base["k"], base["b"], base["noise_N"]
    yc, vc = y_qs[c_qs], v_qs[c_qs]
    d_typ = float(np.quantile(yc, 0.9)) if yc.size else base["d_typ"]
    E, main, scale = {}, {}, {}
    for e in effects:
        r = _effect_rng(seed, e)
        s_ratio = _logu(r, 3.0, 50.0)
        if isinstance(ratio, dict):
            s_ratio = ratio.get(e, s_ratio)
        elif ratio is not None:
            s_ratio = float(ratio)
        s = s_ratio * noise
        p = {"ratio": s_ratio, "size_N": s}
        if e == "coulomb":
            p["v_s"] = _logu(r, 0.5e-3, 4e-3)
            p["cap"] = 0.8 * k * d_typ          # the operator (F ≈ k·d_typ) must still move the object
            p["F_c"] = main[e] = min(s / max(_rms(np.tanh(vc / p["v_s"])), 1e-3), p["cap"])
        elif e == "stribeck":
            p["v_s"] = _logu(r, 4e-3, 15e-3)
            p["v_c"] = _logu(r, 0.5e-3, 2.5e-3)
            reg = np.exp(-(vc / p["v_s"]) ** 2) * np.tanh(vc / p["v_c"])
            p["cap"] = 0.8 * k * d_typ
            p["F_st"] = main[e] = min(s / max(_rms(reg), 1e-3), p["cap"])
        elif e == "hunt_crossley":
            n = p["n"] = main[e] = r.uniform(1.3, 2.5)
            p["k_h"] = k * d_typ ** (1 - n) * r.uniform(0.8, 1.25)
            p["lam"] = b * r.uniform(0.3, 1.5) / d_typ ** n
        elif e == "cubic_stiffness":
            p["k3"] = main[e] = s / max(_rms(yc ** 3), 1e-15)
        elif e == "quadratic_damping":
            p["c2"] = main[e] = s / max(_rms(vc * np.abs(vc)), 1e-10)
        elif e == "preload":
            p["F0"] = main[e] = s
        elif e == "force_delay":
            p["d"] = r.uniform(3e-3, 20e-3)
            main[e] = p["d"] + 1.0 / (2 * math.pi * base["gauge_hz"]) + 0.5 * SAMPLE_S / SUBSTEPS
        elif e == "contact_position":
            p["u"] = float(np.clip(s / k, 1e-4, min(1.5e-3, 0.5 * d_typ)))
            p["tau_rec"] = _logu(r, 3.0, 20.0)
            main[e] = base["x_r"]
        elif e == "relaxation":
            taus = (r.uniform(0.15, 0.6), r.uniform(1.5, 6.0))
            w1 = r.uniform(0.3, 0.7)
            q1, q2 = _prony_states(np.where(c_qs, y_qs, 0.0), np.gradient(np.where(c_qs, y_qs, 0.0), t_s),
                                   float(np.median(np.diff(t_s))), taus)
            unit = w1 * q1 + (1 - w1) * q2
            K = s / max(_rms(unit[c_qs]), 1e-9)
            p.update(tau1=taus[0], tau2=taus[1], k1=K * w1, k2=K * (1 - w1))
        elif e == "layered":
            p["y_L"] = d_typ * r.uniform(0.3, 0.6)
            p["w"] = d_typ * r.uniform(0.05, 0.15)
            reg = p["w"] * np.logaddexp(0.0, (yc - p["y_L"]) / p["w"])
            p["k2"] = float(np.clip(s / max(_rms(reg), 1e-9), 0.3 * k, 4.0 * k))
        elif e == "drift":
            n_k = int(r.integers(3, 7))
            tk = np.sort(np.concatenate([[t_s[0], t_s[-1]], r.uniform(t_s[0], t_s[-1], n_k - 2)]))
            vk = np.concatenate([[0.0], np.cumsum(r.normal(0, 1, n_k - 1))])
            p["knots_t"], p["knots_v"] = tk.tolist(), vk.tolist()
        elif e == "backlash":
            p["g"] = float(np.clip(2 * s / k, 30e-6, _logu(r, 100e-6, 400e-6)))
        else:
            raise ValueError(f"unknown effect {e!r}; known: {', '.join(LIBRARY + OUTSIDE)}")
        E[e] = p
    if "contact_position" in E:
        scale["contact_position"] = E["contact_position"]["u"]
    return E, main, scale


_AMPLITUDE = {"coulomb": "F_c", "stribeck": "F_st", "cubic_stiffness": "k3", "quadratic_damping": "c2",
              "layered": "k2"}


def _effect_forces(E, y, v, qr):
    """Each sized effect's force on a path (deflection y, speed v; qr: the Prony arms' force)."""
    out = {}
    for e, p in E.items():
        if e == "coulomb":
            out[e] = p["F_c"] * np.tanh(v / p["v_s"])
        elif e == "stribeck":
            out[e] = p["F_st"] * np.exp(-(v / p["v_s"]) ** 2) * np.tanh(v / p["v_c"])
        elif e == "cubic_stiffness":
            out[e] = p["k3"] * y ** 3
        elif e == "quadratic_damping":
            out[e] = p["c2"] * v * np.abs(v)
        elif e == "layered":
            out[e] = p["k2"] * p["w"] * np.logaddexp(0.0, (y - p["y_L"]) / p["w"])
        elif e == "relaxation":
            out[e] = qr
    return out


def _settled(cont, n=20):
    """Contact samples at least n samples after a touch (the impact left out)."""
    c = cont.copy()
    for s in np.flatnonzero(cont[1:] & ~cont[:-1]) + 1:
        c[s:s + n] = False
    return c


def _resize(E, x_true, t, cont, qr, tol=0.05):
    """Rescale each sized effect once so that its RMS over the simulated contact samples is its drawn size.

    The operator drives a force, not a position: an effect changes the motion it was sized on (a stiffer object is
    pressed less deep), so the first run's sizes are off; one correction (factor clipped to 0.5–4: an effect that
    stalls the operator can not reach its size) brings them close. True when something changed.
    """
    y = x_true
    v = np.gradient(y, t)
    c = _settled(cont) & (y > 0)
    if not c.any():
        return False
    changed = False
    for e, f in _effect_forces(E, y, v, qr).items():
        p = E[e]
        r = _rms(f[c])
        fac = float(np.clip(p["size_N"] / r, 0.5, 4.0)) if r > 0 else 1.0
        if e in _AMPLITUDE and abs(fac - 1) > tol:
            new = min(p[_AMPLITUDE[e]] * fac, p.get("cap", math.inf))
            changed = changed or abs(new / p[_AMPLITUDE[e]] - 1) > tol
            p[_AMPLITUDE[e]] = new
        elif e == "relaxation" and abs(fac - 1) > tol:
            p["k1"] *= fac
            p["k2"] *= fac
            changed = True
    return changed


def _drift(t, p, size, c):
    """Smoothed polyline (moving average over 3 s), zero at the start, RMS ``size`` over the contact samples."""
    raw = np.interp(t, p["knots_t"], p["knots_v"])
    n = max(1, int(round(3.0 / SAMPLE_S)))
    pad = np.concatenate([np.full(n, raw[0]), raw, np.full(n, raw[-1])])
    cs = np.cumsum(np.concatenate([[0.0], pad]))
    sm = (cs[2 * n + 1:] - cs[:-2 * n - 1])[: len(t)] / (2 * n + 1)
    sm = sm - sm[0]
    r = _rms(sm[c]) if c.any() else _rms(sm)
    return sm * (size / r) if r > 0 else sm


def _play(x, g):
    """Backlash play operator: the motor side follows the tool only once the play g is taken up."""
    out = np.empty_like(x)
    xm = x[0]
    hg = 0.5 * g
    for i, xi in enumerate(x.tolist()):
        if xi - xm > hg:
            xm = xi - hg
        elif xm - xi > hg:
            xm = xi + hg
        out[i] = xm
    return out


def generate(effects=(), seed: int = 0, duration_s: float | None = None, ratio: float | dict | None = None,
             params: dict | None = None) -> Holdout2Record:
    """One palpation record with ``effects`` (names in LIBRARY + OUTSIDE) injected; same seed, same record."""
    effects = tuple(effects)
    for e in effects:
        if e not in LIBRARY + OUTSIDE:
            raise ValueError(f"unknown effect {e!r}; known: {', '.join(LIBRARY + OUTSIDE)}")
    seed = int(seed)
    rng_base = np.random.default_rng([seed, 1])
    base = _draw_base(rng_base, params)
    if duration_s is not None:
        base["duration_s"] = float(duration_s)
    dur = base["duration_s"]
    rng_plan = np.random.default_rng([seed, 2])
    rng_clock = np.random.default_rng([seed, 3])
    rng_noise = np.random.default_rng([seed, 4])

    N = int(round(dur / SAMPLE_S)) + 1
    t = base["t0_s"] + np.arange(N) * SAMPLE_S + rng_clock.uniform(-JITTER_S, JITTER_S, N)
    plan = _plan(rng_plan, dur, base["d_typ"])
    y_des = plan(t - t[0])
    c_qs = y_des > 0
    v_qs = np.gradient(y_des, t)
    E, main, scale = _draw_effects(seed, effects, base, ratio, np.maximum(y_des, 0.0), v_qs, c_qs, t)

    k, b, m = base["k"], base["b"], base["m"]
    M_a, b_a, K_h, B_h = base["M_a"], base["b_a"], base["K_h"], base["B_h"]
    F0 = E["preload"]["F0"] if "preload" in E else 0.0

    # hand target on the integration grid (step midpoints), relative to the surface x_r
    hs = np.diff(t) / SUBSTEPS                                    # step length per interval
    tm = (t[:-1, None] + hs[:, None] * (np.arange(SUBSTEPS)[None, :] + 0.5)).ravel()
    dtd = 1e-5

    def target(tt):
        yd = plan(tt - t[0])
        w = 0.3e-3
        z = yd + (k * w * np.logaddexp(0.0, yd / w) + F0 / (1 + np.exp(-yd / w))) / K_h
        for f_t, a_t, ph_t in base["tremor"]:
            z = z + a_t * np.sin(2 * np.pi * f_t * (tt - t[0]) + ph_t)
        return z

    z_m = target(tm)
    zd_m = (target(tm + dtd) - target(tm - dtd)) / (2 * dtd)
    U_h = (K_h * z_m + B_h * zd_m).tolist()                       # hand force input K_h·z + B_h·ż

    # exact step matrices of the three linear parts, per interval
    PT = [a.tolist() for a in _exp2(K_h, B_h + b_a, M_a, hs)]            # free tool
    PO = [a.tolist() for a in _exp2(k, b, m, hs)]                        # free object
    PB = [a.tolist() for a in _exp2(K_h + k, B_h + b_a + b, M_a + m, hs)]  # merged body
    Mb = M_a + m

    def simulate(E):
        """The session with the effects ``E``: tool path, contact force, gauge output, contact flags."""
        # effects as plain floats for the loop
        k3 = E.get("cubic_stiffness", {}).get("k3", 0.0)
        hc = E.get("hunt_crossley")
        lay = E.get("layered")
        rel = E.get("relaxation")
        Fc = E.get("coulomb", {}).get("F_c", 0.0)
        vsc = E.get("coulomb", {}).get("v_s", 1.0)
        Fst = E.get("stribeck", {}).get("F_st", 0.0)
        vss = E.get("stribeck", {}).get("v_s", 1.0)
        vcs = E.get("stribeck", {}).get("v_c", 1.0)
        c2 = E.get("quadratic_damping", {}).get("c2", 0.0)
        cp = E.get("contact_position")
        F_lock = k * cp["u"] if cp else -1.0
        tau_rec = cp["tau_rec"] if cp else 1.0
        has_G = Fc > 0 or Fst > 0 or c2 > 0
        kh_n = hc["n"] if hc else 0.0
        kh_k = hc["k_h"] if hc else 0.0
        kh_l = hc["lam"] if hc else 0.0
        k1r = rel["k1"] if rel else 0.0
        k2r = rel["k2"] if rel else 0.0
        t1r = rel["tau1"] if rel else 1.0
        t2r = rel["tau2"] if rel else 1.0
        yL = lay["y_L"] if lay else 0.0
        wL = lay["w"] if lay else 1.0
        k2L = lay["k2"] if lay else 0.0
        tanh, exp, log1p = math.tanh, math.exp, math.log1p

        def fex(y, v):
            """The object's force beyond its linear k·y + b·ẏ, position-dependent part (explicit)."""
            F = F0
            if k3:
                F += k3 * y * y * y
            if hc:
                p = y ** kh_n if y > 0 else 0.0
                F += kh_k * p + kh_l * p * v - k * y - b * v
            if lay:
                s = (y - yL) / wL
                F += k2L * wL * (s + log1p(exp(-s)) if s > 0 else log1p(exp(s)))
            return F

        def GdG(v):
            """G(v) and dG/dv."""
            g = d = 0.0
            if Fc:
                th = tanh(v / vsc)
                g, d = Fc * th, Fc * (1.0 - th * th) / vsc
            if Fst:
                ts, es = tanh(v / vcs), exp(-(v / vss) ** 2)
                g += Fst * es * ts
                d += Fst * es * ((1.0 - ts * ts) / vcs - 2.0 * v / (vss * vss) * ts)
            if c2:
                av = abs(v)
                g += c2 * v * av
                d += 2.0 * c2 * av
            return g, d

        D0 = (Fc / vsc if Fc else 0.0) + (Fst / vcs if Fst else 0.0)     # dG/dv at rest, friction part
        v_lin = 0.02 * min(vsc if Fc else math.inf, vcs if Fst else math.inf)  # tanh(x) = x to 1.3e-4 below

        def implicit(vs, hm):
            """v = vs − hm·G(v): backward Euler of the velocity-only forces, bracketed Newton."""
            # slow (the friction's linear zone, |ẏ| ≪ v_s, v_c): G ≈ D0·v + c2·v|v|, solved in closed form
            av = abs(vs) / (1.0 + hm * D0)
            if c2:
                A = hm * c2
                Bq = 1.0 + hm * D0
                av = 2.0 * abs(vs) / (Bq + math.sqrt(Bq * Bq + 4.0 * A * abs(vs)))
            if av < v_lin:
                return av if vs > 0 else -av
            g0, d0 = GdG(vs)
            if g0 == 0.0:
                return vs
            bound = hm * (Fc + Fst + c2 * vs * vs)
            lo, hi = (vs - bound, vs) if g0 > 0 else (vs, vs + bound)
            v = vs - hm * g0 / (1.0 + hm * max(d0, 0.0))
            r_old = math.inf
            for _ in range(80):
                if not lo < v < hi:
                    v = 0.5 * (lo + hi)
                g, d = GdG(v)
                r = v - vs + hm * g
                if r > 0:
                    hi = v
                else:
                    lo = v
                d = 1.0 + hm * d
                if abs(r) > 0.5 * r_old or d <= 0:   # Newton is not converging (tanh's knee): bisect
                    v = 0.5 * (lo + hi)
                else:
                    step = r / d
                    v -= step
                    if abs(step) < 1e-8:
                        return v
                if hi - lo < 1e-8:
                    return v
                r_old = abs(r)
            return v

        # state (relative to x_r)
        yt, vt = float(y_des[0]), 0.0      # tool
        latched = bool(cp)
        yo, vo = (cp["u"] if cp else 0.0), 0.0  # object (contact_position: caught in from an earlier touch)
        q1 = q2 = 0.0
        mode = _FREE
        a_s = [math.exp(-h / (1.0 / (2 * math.pi * base["gauge_hz"]))) for h in hs.tolist()]
        n_fine = (N - 1) * SUBSTEPS + 1
        sens = np.zeros(n_fine)
        fbar_all = np.zeros(n_fine)
        ys = 0.0
        x_true = np.empty(N)
        cont = np.zeros(N, bool)
        x_true[0] = yt
        touches = []
        qr = np.zeros(N)
        f_peak = 0.0                       # highest contact force since the touch (the catch needs a real press)

        def bonded(y, v, P, i, h, u_h):
            """One merged-body step; returns (y1, v1, fbar)."""
            Fe = fex(y, v) + k1r * q1 + k2r * q2
            u = u_h - Fe
            y1 = P[0][i] * y + P[1][i] * v + P[4][i] * u
            v1 = P[2][i] * y + P[3][i] * v + P[5][i] * u
            Gv = 0.0
            if has_G:
                v0 = v1
                v1 = implicit(v1, h / Mb)
                y1 += 0.5 * h * (v1 - v0)
                Gv = GdG(v1)[0]
            fbar = m * (v1 - v) / h + k * 0.5 * (y + y1) + b * (y1 - y) / h + Fe + Gv
            return y1, v1, fbar

        def object_free(y, v, i, h):
            if latched:
                y1 = y * math.exp(-h / tau_rec)
                return y1, -y1 / tau_rec
            if y <= 0.0 and v <= 0.0:
                return 0.0, 0.0
            u = -(fex(y, v) + k1r * q1 + k2r * q2)
            y1 = PO[0][i] * y + PO[1][i] * v + PO[4][i] * u
            v1 = PO[2][i] * y + PO[3][i] * v + PO[5][i] * u
            if has_G:
                v0 = v1
                v1 = implicit(v1, h / m)
                y1 += 0.5 * h * (v1 - v0)
            if y1 < 0.0:
                return 0.0, 0.0
            return y1, v1

        j = 0
        hsl = hs.tolist()
        for i in range(N - 1):
            h = hsl[i]
            a_i = a_s[i]
            for _s in range(SUBSTEPS):
                u_h = U_h[j]
                y_prev_obj = yo
                if mode == _BONDED:
                    y1, v1, fbar = bonded(yt, vt, PB, i, h, u_h)
                    if fbar > f_peak:
                        f_peak = fbar
                    if fbar < 0.0 or (cp and vt < 0.0 and y1 > 0.0 and fbar < F_lock < 0.5 * f_peak):
                        if fbar >= 0.0:            # contact_position: the surface is caught here, the tool goes on
                            latched = True
                            yt, vt, yo, vo = y1, v1, y1, 0.0
                            mode = _FREE
                        else:                      # the tool would pull: they part at the step's start
                            yo, vo = yt, vt
                            yt_n = PT[0][i] * yt + PT[1][i] * vt + PT[4][i] * u_h
                            vt = PT[2][i] * yt + PT[3][i] * vt + PT[5][i] * u_h
                            yt = yt_n
                            yo, vo = object_free(yo, vo, i, h)
                            fbar = 0.0
                            mode = _FREE
                    elif y1 < 0.0:                 # back on the surface stop
                        if u_h > 0.0 and abs(v1) < _SLOW_M_S:
                            yt, vt, yo, vo, mode = 0.0, 0.0, 0.0, 0.0, _BLOCKED
                        else:
                            yt, vt, yo, vo, mode = y1, v1, 0.0, 0.0, _FREE
                    else:
                        yt, vt, yo, vo = y1, v1, y1, v1
                elif mode == _BLOCKED:
                    fr = k1r * q1 + k2r * q2
                    if u_h <= 0.0:
                        mode = _FREE
                        yt_n = PT[0][i] * yt + PT[1][i] * vt + PT[4][i] * u_h
                        vt = PT[2][i] * yt + PT[3][i] * vt + PT[5][i] * u_h
                        yt = min(yt_n, 0.0)
                        fbar = 0.0
                    elif u_h > F0 + fr:
                        y1, v1, fbar = bonded(0.0, 0.0, PB, i, h, u_h)
                        if y1 > 0.0:
                            yt, vt, yo, vo, mode = y1, v1, y1, v1, _BONDED
                        else:
                            fbar = u_h
                    else:
                        fbar = u_h
                else:
                    yt0, vt0, yo0, vo0 = yt, vt, yo, vo
                    yt = PT[0][i] * yt0 + PT[1][i] * vt0 + PT[4][i] * u_h
                    vt = PT[2][i] * yt0 + PT[3][i] * vt0 + PT[5][i] * u_h
                    yo, vo = object_free(yo0, vo0, i, h)
                    fbar = 0.0
                    if yt >= yo:                   # touch inside this step: locate it, impact, merged for the rest
                        g0, g1 = yo0 - yt0, yo - yt
                        th = g0 / (g0 - g1) if g0 > g1 else 1.0
                        vtc = vt0 + th * (vt - vt0)
                        voc = vo0 + th * (vo - vo0)
                        yc = yo0 + th * (yo - yo0)
                        touches.append((i, yc))
                        latched = False
                        f_peak = 0.0
                        hr = (1.0 - th) * h
                        if F0 > 0.0 and yo0 <= 0.0 and vo0 == 0.0 and u_h < F0:
                            # a preloaded object on its stop: the stop takes the tool's momentum, the tool is held
                            fbar = M_a * max(vtc, 0.0) / h + u_h * hr / h
                            yt, vt, yo, vo, mode = 0.0, 0.0, 0.0, 0.0, _BLOCKED
                        else:
                            vm = (M_a * vtc + m * voc) / Mb
                            J = m * (vm - voc)
                            if hr > 1e-9:
                                y1, v1, fr_ = bonded(yc, vm, _exp2_one(K_h + k, B_h + b_a + b, Mb, hr), 0, hr, u_h)
                            else:
                                y1, v1, fr_ = yc, vm, 0.0
                            fbar = (J + max(fr_, 0.0) * hr) / h
                            if y1 < 0.0:
                                yt, vt, yo, vo, mode = y1, v1, 0.0, 0.0, _FREE
                            else:
                                yt, vt, yo, vo, mode = y1, v1, y1, v1, _BONDED
                if rel:
                    dy = (yo - y_prev_obj) / h
                    e1, e2 = math.exp(-h / t1r), math.exp(-h / t2r)
                    q1 = e1 * q1 + t1r * (1 - e1) * dy
                    q2 = e2 * q2 + t2r * (1 - e2) * dy
                ys = a_i * ys + (1.0 - a_i) * fbar
                j += 1
                sens[j] = ys
                fbar_all[j] = fbar
            x_true[i + 1] = yt
            if rel:
                qr[i + 1] = k1r * q1 + k2r * q2
            cont[i + 1] = mode != _FREE
        return x_true, fbar_all, sens, cont, touches, qr

    x_true, fbar_all, sens, cont, touches, qr = simulate(E)
    for j in range(RESIZE_PASSES):
        if not _resize(E, x_true, t, cont, qr, tol=0.05 if j == 0 else 0.2):
            break
        x_true, fbar_all, sens, cont, touches, qr = simulate(E)
    for e in E:
        if e in _AMPLITUDE and e in LIBRARY:
            main[e] = E[e][_AMPLITUDE[e]]
    c_set = _settled(cont) & (x_true > 0)
    for e, fe in _effect_forces(E, x_true, np.gradient(x_true, t), qr).items():
        E[e]["size_realised_N"] = _rms(fe[c_set])

    # sensor chain
    t_fine = np.concatenate([[t[0]], (t[:-1, None] + hs[:, None] * (np.arange(1, SUBSTEPS + 1))[None, :]).ravel()])
    if "force_delay" in E:
        fs = np.interp(t - E["force_delay"]["d"], t_fine, sens, left=0.0)
    else:
        fs = sens[::SUBSTEPS].copy()
    f = fs + base["bias_N"] + rng_noise.normal(0.0, base["noise_N"], N)
    if "drift" in E:
        f = f + _drift(t, E["drift"], E["drift"]["size_N"], cont)
    fsN = base["adc_fs_N"]
    q_f = 2 * fsN / 2 ** base["adc_bits"]
    f = q_f * np.round(np.clip(f, -fsN, fsN) / q_f)
    x_tool = base["x_r"] + x_true
    x_enc = _play(x_tool, E["backlash"]["g"]) if "backlash" in E else x_tool
    q_x = base["encoder_m"]
    x = q_x * np.round(x_enc / q_x)
    if "contact_position" in E:
        us = [u for _, u in touches]
        E["contact_position"]["u_touch"] = us
        if us:
            scale["contact_position"] = float(np.mean(us))
    prm = dict(base)
    prm["effects"] = E
    prm["episodes"] = plan.kinds
    prm["holds_s"] = [(t[0] + a, t[0] + c) for a, c in plan.holds]
    prm["touches"] = len(touches)
    return Holdout2Record(t=t, x=x, f=f, effects=effects, main=main, scale=scale, params=prm, x_true=x_tool,
                          f_true=fbar_all[::SUBSTEPS].copy(), in_contact=cont, y_des=y_des)


def write_csv(path, rec: Holdout2Record) -> None:
    """t,x,f as ``teleop diagnose`` reads it."""
    np.savetxt(path, np.column_stack([rec.t, rec.x, rec.f]), delimiter=",", header="t,x,f", comments="",
               fmt=("%.6f", "%.7e", "%.5f"))
