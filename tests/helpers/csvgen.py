"""Independent test-data generator for ``teleop diagnose`` (does NOT use the simulator).

A 1-DOF contact experiment, written from scratch so that the diagnosis is
checked against a truth it did not share code with:

* A position-controlled tool (perfect tracking of a scripted, smooth
  trajectory) pushes a block that sits on a spring and a damper (mass m_e,
  damping b_e, stiffness k_e, eq. (2) of the paper), optionally with hidden
  effects: Coulomb friction, Hunt–Crossley contact (which *replaces* the
  linear spring and damper), a cubic hardening spring, quadratic damping, a
  constant preload, a force sensor that lags the position, or a block that is
  touched away from its rest position (``displaced_rest``: stuck a little way
  in, so the spring is already loaded when the tool arrives; the rest position
  stays fixed), or an impact (``impact``: the block at rest is hit at speed v,
  a momentum exchange m·v within one sample).
* The script is a sequence of contact episodes at varied depths and speeds:
  press/hold/release, press/release without a hold (a velocity reversal at
  depth) and press/wiggle/release (sinusoidal depth modulation, several
  reversals in contact at one depth), separated by free motion.
* Contact is unilateral: the block can only be pushed. While the tool is past
  the block's rest position the contact force is ``max(0, F_env)``; a
  negative F_env means the block could not follow a fast retraction and the
  tool has left it. Between episodes the block is back at its rest position
  (which drifts a little from episode to episode, so the contact position must
  be found per episode), as if returned by a detent. This is the one
  simplification against a full two-body simulation.
* Measurement: sampled at 1 kHz, position quantised to 1 µm, force with white
  Gaussian noise (σ = 0.05 N) plus a constant sensor bias.

The formulas for the effects are written out here rather than taken from
``common.terms`` on purpose.

Usage::

    from tests import csvgen  # or: import csvgen (tests/ on sys.path)
    rec = csvgen.generate(hidden=["coulomb"], seed=1)
    csvgen.write_csv(path, rec)
    python tests/helpers/csvgen.py out.csv --hidden coulomb --duration 60
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Truth", "Record", "generate", "write_csv", "HIDDEN_DEFAULTS"]

# default sizes of the hidden effects (brief of issue 5)
HIDDEN_DEFAULTS = {
    "coulomb": {"F_c": 1.5, "v_s": 0.002},            # N, m/s (tanh smoothing, as the term library)
    "hunt_crossley": {"n": 1.5, "k": 1.0e4, "lam": 2.0e4},  # N/m^n, N·s/m^(n+1); replaces k_e, b_e
    "cubic_stiffness": {"k3": 1.0e6},                  # N/m³
    "quadratic_damping": {"c2": 500.0},                # N·s²/m²
    "preload": {"F0": 0.8},                            # N
    "force_delay": {"d": 0.012},                       # s
    "displaced_rest": {"u_max": 4e-4},                 # m: the block is touched up to this far in from its rest
    "impact": {},                                      # momentum exchange m·v/dt in the first contact sample
}


@dataclass
class Truth:
    mass_kg: float = 0.5
    damping_Ns_m: float = 20.0
    stiffness_N_m: float = 1000.0
    hidden: dict = field(default_factory=dict)   # effect name -> parameter dict
    force_noise_N: float = 0.05
    force_bias_N: float = 0.2
    encoder_m: float = 1e-6
    dt_s: float = 1e-3


@dataclass
class Record:
    t: np.ndarray          # s
    x: np.ndarray          # m, measured (quantised) tool position
    f: np.ndarray          # N, measured contact force (noise + bias)
    f_true: np.ndarray     # N, noiseless contact force
    x_true: np.ndarray     # m, exact tool position
    in_contact: np.ndarray  # bool, truth
    contact_positions_m: list  # per episode: where the tool meets the block (its rest position, unless displaced)
    truth: Truth
    rest_positions_m: list = field(default_factory=list)  # per episode: the spring's zero


# ---------------------------------------------------------------------------
# trajectory script


def _minjerk(x0: float, x1: float, n: int):
    """Minimum-jerk move of n samples: position, velocity·T, accel·T² (normalised)."""
    s = np.linspace(0.0, 1.0, n)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = 30 * s**2 - 60 * s**3 + 30 * s**4
    ddp = 60 * s - 180 * s**2 + 120 * s**3
    d = x1 - x0
    return x0 + d * p, d * dp, d * ddp


class _Script:
    def __init__(self, dt: float):
        self.dt = dt
        self.x: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.a: list[np.ndarray] = []
        self.cur = 0.0

    def move(self, x1: float, T: float):
        n = max(2, int(round(T / self.dt)))
        p, dp, ddp = _minjerk(self.cur, x1, n + 1)
        Tn = n * self.dt
        self.x.append(p[1:])
        self.v.append(dp[1:] / Tn)
        self.a.append(ddp[1:] / Tn**2)
        self.cur = x1

    def cruise_press(self, x1: float, v_p: float, d_acc: float, d_dec: float):
        """Press to x1: raised-cosine speed-up over d_acc, constant v_p, raised-cosine slow-down over d_dec.

        The tool crosses the contact position in the cruise: constant speed, zero
        acceleration, so the contact starts cleanly (a damping step b·v, no inertial one).
        """
        dt = self.dt
        Ta, Td = 2 * d_acc / v_p, 2 * d_dec / v_p
        d_cru = (x1 - self.cur) - d_acc - d_dec
        if d_cru < 0:
            raise ValueError("cruise_press: distances do not fit")
        Tc = d_cru / v_p
        T = Ta + Tc + Td
        n = max(2, int(round(T / dt)))
        tt = np.arange(1, n + 1) * (T / n)
        x = np.empty(n)
        v = np.empty(n)
        a = np.empty(n)
        m1 = tt <= Ta
        m3 = tt > Ta + Tc
        m2 = ~m1 & ~m3
        u = tt[m1]
        x[m1] = 0.5 * v_p * (u - Ta / math.pi * np.sin(math.pi * u / Ta))
        v[m1] = 0.5 * v_p * (1 - np.cos(math.pi * u / Ta))
        a[m1] = 0.5 * v_p * math.pi / Ta * np.sin(math.pi * u / Ta)
        u = tt[m2] - Ta
        x[m2] = d_acc + v_p * u
        v[m2] = v_p
        a[m2] = 0.0
        u = tt[m3] - Ta - Tc
        x[m3] = d_acc + d_cru + 0.5 * v_p * (u + Td / math.pi * np.sin(math.pi * u / Td))
        v[m3] = 0.5 * v_p * (1 + np.cos(math.pi * u / Td))
        a[m3] = -0.5 * v_p * math.pi / Td * np.sin(math.pi * u / Td)
        self.x.append(self.cur + x)
        self.v.append(v)
        self.a.append(a)
        self.cur = x1

    def hold(self, T: float):
        n = max(1, int(round(T / self.dt)))
        self.x.append(np.full(n, self.cur))
        self.v.append(np.zeros(n))
        self.a.append(np.zeros(n))

    def wiggle(self, amp: float, T_half: float, cycles: int):
        """Back-and-forth min-jerk moves of ±amp about the current depth (velocity reversals)."""
        c = self.cur
        for _ in range(cycles):
            self.move(c + amp, T_half)
            self.move(c - amp, 2 * T_half)
        self.move(c, T_half)

    def arrays(self):
        return np.concatenate(self.x), np.concatenate(self.v), np.concatenate(self.a)


def _episode_script(rng: np.random.Generator, sc: _Script, x_rest: float, kind: str):
    depth = rng.uniform(0.004, 0.016)
    v_in = math.exp(rng.uniform(math.log(0.005), math.log(0.08)))   # contact speed 5–80 mm/s
    T_out = rng.uniform(0.15, 1.0)
    gap = sc.cur - x_rest                                            # negative: outside
    sc.cruise_press(x_rest + depth, v_in, 0.7 * -gap, 0.6 * depth)
    if kind == "hold":
        sc.hold(rng.uniform(0.3, 1.2))
    elif kind == "wiggle":
        sc.hold(rng.uniform(0.05, 0.2))
        amp = min(0.4 * depth, rng.uniform(0.001, 0.003))
        sc.wiggle(amp, rng.uniform(0.08, 0.35), int(rng.integers(1, 4)))
        sc.hold(rng.uniform(0.05, 0.3))
    # kind == "bounce": straight back, a velocity reversal at depth
    sc.move(x_rest - rng.uniform(0.003, 0.004), T_out)


# ---------------------------------------------------------------------------
# environment


def _env_force(xe, v, a, tr: Truth):
    """Contact force of the block when it moves with the tool (before the unilateral clip)."""
    h = tr.hidden
    f = tr.mass_kg * a
    if "hunt_crossley" in h:
        p = h["hunt_crossley"]
        xn = np.power(np.maximum(xe, 0.0), p["n"])
        f = f + p["k"] * xn + p["lam"] * xn * v
    else:
        f = f + tr.damping_Ns_m * v + tr.stiffness_N_m * xe
    if "coulomb" in h:
        p = h["coulomb"]
        f = f + p["F_c"] * np.tanh(v / p["v_s"])
    if "cubic_stiffness" in h:
        f = f + h["cubic_stiffness"]["k3"] * xe**3
    if "quadratic_damping" in h:
        f = f + h["quadratic_damping"]["c2"] * v * np.abs(v)
    if "preload" in h:
        f = f + h["preload"]["F0"]
    return f


def generate(
    hidden=(),
    seed: int = 0,
    duration_s: float = 40.0,
    truth: Truth | None = None,
    params: dict | None = None,
    kinds=("hold", "bounce", "wiggle"),
    extra_force=None,
) -> Record:
    """Scripted contact experiment with the named hidden effects.

    ``hidden``: names among HIDDEN_DEFAULTS; ``params``: overrides per effect,
    e.g. ``{"coulomb": {"F_c": 3.0}}``. ``kinds``: the episode types drawn in
    turn. ``extra_force(x_e, v, a) -> N``: one more hidden force of the
    test's own making (for user-defined effects). Returns a :class:`Record`
    (arrays at ``truth.dt_s``).
    """
    tr = truth or Truth()
    tr.hidden = {}
    for name in hidden:
        if name not in HIDDEN_DEFAULTS:
            raise ValueError(f"unknown hidden effect {name!r}; known: {', '.join(HIDDEN_DEFAULTS)}")
        p = dict(HIDDEN_DEFAULTS[name])
        p.update((params or {}).get(name, {}))
        tr.hidden[name] = p
    rng = np.random.default_rng(seed)
    dt = tr.dt_s
    sc = _Script(dt)
    rest_positions: list[float] = []
    seg_rest: list[tuple[int, float]] = []   # (start sample, rest position) per episode
    base = 0.05
    sc.cur = base - 0.0035
    sc.hold(0.8)
    k = 0
    displaced = "displaced_rest" in tr.hidden
    touch: list[float] = []
    while sum(len(a) for a in sc.x) * dt < duration_s - 3.0:
        x_rest = base if displaced else base + rng.uniform(-3e-4, 3e-4)
        touch.append(x_rest + (rng.uniform(0.0, tr.hidden["displaced_rest"]["u_max"]) if displaced else 0.0))
        start = sum(len(a) for a in sc.x)
        sc.move(x_rest - rng.uniform(0.003, 0.004), 0.2)
        _episode_script(rng, sc, x_rest, kinds[k % len(kinds)])
        sc.hold(rng.uniform(0.5, 1.0))
        rest_positions.append(x_rest)
        seg_rest.append((start, x_rest))
        k += 1
    x, v, a = sc.arrays()
    n = len(x)
    xr = np.empty(n)
    for j, (s0, r) in enumerate(seg_rest):
        s1 = seg_rest[j + 1][0] if j + 1 < len(seg_rest) else n
        xr[s0:s1] = r
    xr[: seg_rest[0][0]] = seg_rest[0][1]
    xt = np.empty(n)                     # where the tool meets the block
    for j, (s0, r) in enumerate(seg_rest):
        s1 = seg_rest[j + 1][0] if j + 1 < len(seg_rest) else n
        xt[s0:s1] = touch[j]
    xt[: seg_rest[0][0]] = touch[0]
    xe = x - xr
    fenv = _env_force(xe, v, a, tr)
    if extra_force is not None:
        fenv = fenv + extra_force(xe, v, a)
    contact = (x > xt) & (xe > 0) & (fenv > 0)
    f_true = np.where(contact, fenv, 0.0)
    if "impact" in tr.hidden:   # the block at rest is hit at speed v: impulse m·v in one sample
        on = np.flatnonzero(contact[1:] & ~contact[:-1]) + 1
        f_true[on] += tr.mass_kg * v[on] / dt
    t = np.arange(n) * dt
    if "force_delay" in tr.hidden:
        d = tr.hidden["force_delay"]["d"]
        f_true = np.interp(t - d, t, f_true, left=0.0)
        contact = np.interp(t - d, t, contact.astype(float), left=0.0) > 0.5
    x_meas = np.round(x / tr.encoder_m) * tr.encoder_m
    f_meas = f_true + tr.force_bias_N + rng.normal(0.0, tr.force_noise_N, n)
    return Record(t=t, x=x_meas, f=f_meas, f_true=f_true, x_true=x, in_contact=contact,
                  contact_positions_m=touch, truth=tr, rest_positions_m=rest_positions)


def write_csv(path, rec: Record, extra_columns: bool = True) -> None:
    """Write ``t,x,f`` (and, like the simulator's slave.csv, extra columns to be ignored)."""
    cols = [rec.t, rec.x, rec.f]
    header = "t,x,f"
    fmt = ["%.4f", "%.7f", "%.5f"]
    with open(path, "w") as fh:
        if extra_columns:
            fh.write(header + ",x_cmd,phase\n")
            xc = np.round(rec.x_true, 7)
            for i in range(len(rec.t)):
                fh.write(f"{rec.t[i]:.4f},{rec.x[i]:.7f},{rec.f[i]:.5f},{xc[i]:.7f},{'contact' if rec.in_contact[i] else 'free'}\n")
        else:
            np.savetxt(fh, np.column_stack(cols), fmt=fmt, delimiter=",", header=header, comments="")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--hidden", action="append", default=[], choices=sorted(HIDDEN_DEFAULTS))
    ap.add_argument("--duration", type=float, default=40.0, help="seconds of data")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plain", action="store_true", help="only t,x,f columns")
    a = ap.parse_args(argv)
    rec = generate(a.hidden, seed=a.seed, duration_s=a.duration)
    write_csv(a.out, rec, extra_columns=not a.plain)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
