"""DEVELOPMENT generator for the diagnosis accuracy benchmark (a hold-out until 2026-12-22).

Rule (the lead's, 2026-12-22): this generator's aggregate was read while the
diagnosis was tuned and the method failed on it, so it is no longer a
hold-out: its records and failures MAY be inspected while tuning, like those
of ``sim``, ``csvgen`` and ``impact``. The hold-outs are now
``tests/helpers/gen_mujoco.py`` and ``holdout2``: never run or read the
diagnosis on their records (not even the aggregate) while tuning. Tuning
uses seeds 1 and 2 only; seed 3 is read once, after the work is done.

Until 2026-12-22 it injected no effect at all (it asked the dict of effect
parameters for effect names) and never pinned a contact_position object: every
record before that was effect-free physics whatever its label
(tests/sim/test_gen_holdout.py now checks each effect acts).

Written apart from ``tests/helpers/gen_impact.py`` and ``tests/helpers/csvgen.py`` (by the
same helper, but with other physics, other numerics and other motions; none
of their code or draws is used):

* **Tool**: a position source (perfect tracking) following an operator-like
  motion: approach at a random speed, then in contact either a constant-speed
  ramp and a hold, a chirp (a sine sweep of rising frequency), a staircase of
  small steps, or a slow triangle; free motion between contacts.
* **Contact**: a massless Kelvin–Voigt pad (k_p 1–5·10⁴ N/m, b_p) between the
  tool and the object, unilateral; the pad force acts on the object.
* **Object**: mass m on a Kelvin–Voigt support (k, b) to ground, rest x_r.
* **Numerics**: classical Runge–Kutta (RK4) at 0.5 ms, two steps per sample.
* **Sensor**: the pad force through a second-order low-pass (Butterworth,
  corner 150–500 Hz, bilinear transform) then white noise and an ADC step of
  1 mN; sensor bias constant unless ``drift``.
* Effects (the diagnosis's names): ``coulomb`` (tanh, v_s 0.2–5 mm/s, drawn),
  ``stribeck`` (exp(−|v/v_s|^δ), δ 1.5–2.5), ``hunt_crossley`` (k·δⁿ·(1 + α·δ̇)),
  ``cubic_stiffness``, ``quadratic_damping``, ``preload`` (spring pre-compressed
  against a stop), ``force_delay`` (sensor lag, fractional samples),
  ``contact_position`` (a magnet pins the object 0.1–0.8 mm in from its rest
  after each release, released when touched). Outside the library:
  ``relaxation`` (standard linear solid: a spring–dashpot arm in parallel),
  ``layered`` (a soft skin of thickness s, then a stiffer core), ``drift``
  (the bias wanders: integrated, smoothed random walk), ``backlash`` (the
  encoder sits on the drive; the tip follows through play g).

Usage: ``gen_holdout.generate(effects, seed)`` returns an object with ``t``,
``x``, ``f`` (what ``teleop diagnose`` reads), ``effects``, ``main`` (the main
parameter of each library effect in the library's units) and ``params``;
``meta["f_true"]`` is the sensor's output before noise and ADC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LIBRARY", "OUTSIDE", "HoldoutRecord", "generate", "random_case"]

LIBRARY = ("coulomb", "stribeck", "hunt_crossley", "cubic_stiffness", "quadratic_damping", "preload",
           "force_delay", "contact_position")
OUTSIDE = ("relaxation", "layered", "drift", "backlash")


@dataclass
class HoldoutRecord:
    t: np.ndarray
    x: np.ndarray
    f: np.ndarray
    effects: tuple
    main: dict
    params: dict
    truth_rest_m: float
    meta: dict = field(default_factory=dict)


def random_case(rng):
    """(), one, two or three library effects, or one outside effect (shares differ from gen_impact's)."""
    u = rng.random()
    if u < 0.2:
        return ()
    if u < 0.5:
        return (LIBRARY[int(rng.integers(len(LIBRARY)))],)
    if u < 0.7:
        return tuple(sorted(rng.choice(LIBRARY, 2, replace=False).tolist()))
    if u < 0.82:
        return tuple(sorted(rng.choice(LIBRARY, 3, replace=False).tolist()))
    return (OUTSIDE[int(rng.integers(len(OUTSIDE)))],)


def _smoothstep(n):
    s = np.linspace(0, 1, n)
    return s * s * (3 - 2 * s)


def _motion(rng, dt, x_r, dur, depth_max):
    """Tool position samples (1 kHz) and a list of contact kinds."""
    parts = [np.full(int(rng.uniform(0.8, 1.5) / dt), x_r - rng.uniform(0.003, 0.008))]
    kinds = []
    while sum(len(p) for p in parts) * dt < dur - 3.0:
        cur = parts[-1][-1]
        start = x_r - rng.uniform(0.002, 0.005)
        n = int(rng.uniform(0.2, 0.6) / dt)
        parts.append(cur + (start - cur) * _smoothstep(n))
        d = rng.uniform(0.35, 1.0) * depth_max
        v = math.exp(rng.uniform(math.log(0.003), math.log(0.15)))
        n = max(5, int((x_r + d - start) / v / dt))
        ramp = start + (x_r + d - start) * np.linspace(0, 1, n) ** 1.0
        kind = ["ramp_hold", "chirp", "stairs", "triangle"][int(rng.integers(4))]
        kinds.append(kind)
        if kind == "ramp_hold":
            parts.append(ramp)
            parts.append(np.full(int(rng.uniform(0.8, 3.0) / dt), x_r + d))
        elif kind == "chirp":
            parts.append(ramp[: max(5, int(0.6 * n))])
            c = parts[-1][-1]
            T = rng.uniform(1.0, 3.0)
            tt = np.arange(int(T / dt)) * dt
            f0, f1 = rng.uniform(0.3, 1.0), rng.uniform(2.0, 5.0)
            ph = 2 * math.pi * (f0 * tt + 0.5 * (f1 - f0) / T * tt * tt)
            amp = 0.25 * d * np.sin(math.pi * tt / T)
            parts.append(c + amp * np.sin(ph))
        elif kind == "stairs":
            parts.append(ramp[: max(5, n // 3)])
            c = parts[-1][-1]
            for _ in range(int(rng.integers(2, 5))):
                step = rng.uniform(0.1, 0.3) * d
                m = int(rng.uniform(0.08, 0.3) / dt)
                parts.append(c + step * _smoothstep(m))
                c += step
                parts.append(np.full(int(rng.uniform(0.3, 1.0) / dt), c))
        else:
            up = int(rng.uniform(0.5, 2.0) / dt)
            parts.append(ramp)
            parts.append(x_r + d - 0.5 * d * np.abs(np.sin(np.linspace(0, math.pi, up))))
        c = parts[-1][-1]
        m = int(rng.uniform(0.1, 0.8) / dt)
        back = x_r - rng.uniform(0.003, 0.008)
        parts.append(c + (back - c) * _smoothstep(m))
        parts.append(np.full(int(rng.uniform(0.4, 1.2) / dt), back))
    return np.concatenate(parts), kinds


def generate(effects=(), seed: int = 0, duration_s: float | None = None, ratio: float | None = None):
    effects = tuple(effects)
    for e in effects:
        if e not in LIBRARY + OUTSIDE:
            raise ValueError(f"unknown effect {e!r}")
    rng = np.random.default_rng(seed + 7_000_003)
    dt = 1e-3
    P = {
        "duration_s": duration_s if duration_s is not None else rng.uniform(8.0, 60.0),
        "m": math.exp(rng.uniform(math.log(0.05), math.log(1.5))),
        "k": math.exp(rng.uniform(math.log(200.0), math.log(3000.0))),
        "k_p": math.exp(rng.uniform(math.log(1e4), math.log(5e4))),
        "noise_N": math.exp(rng.uniform(math.log(0.02), math.log(0.2))),
        "enc_m": math.exp(rng.uniform(math.log(1e-6), math.log(1e-5))),
        "bias_N": rng.normal(0.0, 0.5),
        "x_r": rng.uniform(0.01, 0.08),
        "f_corner_Hz": rng.uniform(150.0, 500.0),
    }
    P["b"] = rng.uniform(0.1, 1.0) * 2 * math.sqrt(P["k"] * P["m"])
    P["b_p"] = rng.uniform(0.03, 0.3) * 2 * math.sqrt(P["k_p"] * P["m"])
    F_top = rng.uniform(2.0, 12.0)
    depth_max = float(np.clip(F_top / P["k"], 0.001, 0.02))
    x_tool, kinds = _motion(rng, dt, P["x_r"], P["duration_s"], depth_max)
    n = len(x_tool)
    v_tool = np.gradient(x_tool, dt)
    sig = P["noise_N"]
    q = (lambda: ratio) if ratio is not None else (lambda: math.exp(rng.uniform(math.log(3), math.log(50))))
    inside = x_tool > P["x_r"]
    dep = (x_tool - P["x_r"])[inside]
    vel = v_tool[inside]
    r_rms = lambda a: float(np.sqrt(np.mean(a * a))) if len(a) else 1.0  # noqa: E731
    E, main = {}, {}
    for e in effects:
        s = q() * sig
        if e == "coulomb":
            E["Fc"], E["vs_c"] = s, math.exp(rng.uniform(math.log(2e-4), math.log(5e-3)))
            main[e] = s
        elif e == "stribeck":
            E["vs"], E["delta"] = rng.uniform(0.004, 0.02), rng.uniform(1.5, 2.5)
            E["Fs"] = s / max(r_rms(np.exp(-np.abs(vel / E["vs"]) ** E["delta"])), 0.2)
            main[e] = E["Fs"]
        elif e == "hunt_crossley":
            E["n"] = rng.uniform(1.2, 2.6)
            E["khc"] = P["k"] * (0.8 * depth_max) ** (1 - E["n"])
            E["alpha"] = rng.uniform(0.05, 0.8)
            main[e] = E["n"]
        elif e == "cubic_stiffness":
            E["k3"] = s / max(r_rms(dep ** 3), 1e-15)
            main[e] = E["k3"]
        elif e == "quadratic_damping":
            E["c2"] = s / max(r_rms(vel * np.abs(vel)), 1e-10)
            main[e] = E["c2"]
        elif e == "preload":
            E["F0"] = s
            main[e] = s
        elif e == "force_delay":
            E["d"] = rng.uniform(0.002, 0.025)
            main[e] = E["d"]
        elif e == "contact_position":
            E["u"] = float(np.clip(s / P["k"], 1e-4, 8e-4))
            main[e] = P["x_r"]
        elif e == "relaxation":
            E["k1"] = s / max(depth_max, 1e-4)
            E["tau"] = rng.uniform(0.3, 2.0)
        elif e == "layered":
            E["skin"] = rng.uniform(0.25, 0.6) * depth_max
            E["k_core"] = P["k"] * rng.uniform(2.0, 5.0)
        elif e == "drift":
            E["amp"] = s
        elif e == "backlash":
            E["g"] = rng.uniform(4e-5, 2.5e-4)
    P["effects"] = E

    # backlash: the tip follows the drive through play g (the encoder reads the drive)
    x_tip = x_tool
    # which effects are on: by their names (E holds their parameters, keyed otherwise)
    has = set(effects).__contains__
    if has("backlash"):
        g = E["g"]
        x_tip = np.empty(n)
        p = x_tool[0]
        for i in range(n):
            if x_tool[i] - p > g / 2:
                p = x_tool[i] - g / 2
            elif p - x_tool[i] > g / 2:
                p = x_tool[i] + g / 2
            x_tip[i] = p
    v_tip = np.gradient(x_tip, dt)

    x_r, m, k, b, k_p, b_p = P["x_r"], P["m"], P["k"], P["b"], P["k_p"], P["b_p"]
    stop = has("preload") or has("hunt_crossley")

    def support(y, v, s_rel):
        d = y - x_r
        if has("hunt_crossley"):
            fsup = E["khc"] * d ** E["n"] * (1 + E["alpha"] * v) if d > 0 else 0.0
        else:
            fsup = k * d + b * v
        if has("preload"):
            fsup += E["F0"]
        if has("cubic_stiffness"):
            fsup += E["k3"] * d ** 3
        if has("quadratic_damping"):
            fsup += E["c2"] * v * abs(v)
        if has("coulomb"):
            fsup += E["Fc"] * math.tanh(v / E["vs_c"])
        if has("stribeck"):
            fsup += E["Fs"] * math.exp(-abs(v / E["vs"]) ** E["delta"]) * math.tanh(v / 5e-4)
        if has("layered") and d > E["skin"]:
            fsup += (E["k_core"] - k) * (d - E["skin"])
        if has("relaxation"):
            fsup += E["k1"] * (d - s_rel)
        return fsup

    def pad(xt, vt, y, v):
        pen = xt - y
        if pen <= 0:
            return 0.0
        return max(0.0, k_p * pen + b_p * (vt - v))

    def deriv(xt, vt, y, v, s_rel, pinned):
        if pinned:
            return 0.0, 0.0, 0.0
        fp = pad(xt, vt, y, v)
        a = (fp - support(y, v, s_rel)) / m
        ds = (y - x_r - s_rel) / E["tau"] if has("relaxation") else 0.0
        return v, a, ds

    h = dt / 2
    y, v, s_rel = x_r, 0.0, 0.0
    pinned = released = False
    was_touching = False
    F = np.empty(n)
    for i in range(n):
        xt0 = x_tip[i - 1] if i else x_tip[0]
        vt0 = v_tip[i - 1] if i else v_tip[0]
        xt1, vt1 = x_tip[i], v_tip[i]
        for j in range(2):
            a0 = j / 2
            a1 = (j + 1) / 2
            xa, va = xt0 + (xt1 - xt0) * a0, vt0 + (vt1 - vt0) * a0
            xm, vm = xt0 + (xt1 - xt0) * (a0 + 0.25), vt0 + (vt1 - vt0) * (a0 + 0.25)
            xb, vb = xt0 + (xt1 - xt0) * a1, vt0 + (vt1 - vt0) * a1
            k1 = deriv(xa, va, y, v, s_rel, pinned)
            k2 = deriv(xm, vm, y + h / 2 * k1[0], v + h / 2 * k1[1], s_rel + h / 2 * k1[2], pinned)
            k3 = deriv(xm, vm, y + h / 2 * k2[0], v + h / 2 * k2[1], s_rel + h / 2 * k2[2], pinned)
            k4 = deriv(xb, vb, y + h * k3[0], v + h * k3[1], s_rel + h * k3[2], pinned)
            y += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            s_rel += h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            if stop and y < x_r:
                y, v = x_r, max(v, 0.0)
        fp = pad(xt1, vt1, y, v)
        touching = fp > 0
        if has("contact_position"):
            if pinned and touching:
                pinned = False
            elif was_touching and not touching:
                released = True   # pinned once the tool is 1 mm clear (not at the release sample itself)
            if released and not touching and xt1 < y - 1e-3:
                y, v, pinned, released = x_r + E["u"] * rng.uniform(0.5, 1.0), 0.0, True, False
        was_touching = touching
        F[i] = fp
    t = np.arange(n) * dt
    # sensor: 2nd-order Butterworth low-pass (bilinear), delay, drift, noise, ADC
    wc = math.tan(math.pi * P["f_corner_Hz"] * dt)
    k_ = wc * wc
    norm = 1 / (1 + math.sqrt(2) * wc + k_)
    b0, b1, b2 = k_ * norm, 2 * k_ * norm, k_ * norm
    a1, a2 = 2 * (k_ - 1) * norm, (1 - math.sqrt(2) * wc + k_) * norm
    fs = np.empty(n)
    x1 = x2 = y1 = y2 = 0.0
    for i in range(n):
        x0 = F[i]
        y0 = b0 * x0 + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        fs[i] = y0
        x2, x1, y2, y1 = x1, x0, y1, y0
    if has("force_delay"):
        fs = np.interp(t - E["d"], t, fs, left=0.0)
    bias = np.full(n, P["bias_N"])
    if has("drift"):
        w = np.cumsum(rng.normal(0, 1, n))
        kern = np.ones(3001) / 3001
        w = np.convolve(np.pad(w, 1500, mode="edge"), kern, mode="valid")
        w = w - w.mean()
        bias = bias + E["amp"] * w / max(np.std(w), 1e-12)
    f = np.round((fs + bias + rng.normal(0, sig, n)) / 1e-3) * 1e-3
    x = np.round(x_tool / P["enc_m"]) * P["enc_m"]
    return HoldoutRecord(t=t, x=x, f=f, effects=effects, main=main, params=P, truth_rest_m=x_r,
                         meta={"generator": "holdout", "seed": seed, "kinds": kinds, "f_true": fs + bias})
