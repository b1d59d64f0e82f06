"""Accuracy of ``teleop diagnose`` on random records from independent generators, beside SysIdentPy and pysindy.

Interface (kept stable; the lead and the diagnosis's authors rerun it after changes)::

    .venv/bin/python bench/bench_diagnosis_accuracy.py [--n 300] [--seed 1] \\
        [--generators sim,csvgen,impact,holdout] [--jobs 2] [--json out.json] [--no-peers] [--max-steps 6] \\
        [--oracle]

Records: record i (0 ≤ i < n) comes from generator ``generators[i % len]`` with
seed ``seed·1_000_003 + i``; its case (which effects, how large) is drawn from
that seed, so a record is the same in every run whatever ``--jobs``:

* ``sim``: the project's simulator (``common.app.lockstep`` on the ``quick``
  scenario, 1 s delay), hidden effects coulomb, hunt_crossley,
  cubic_stiffness, quadratic_damping; random m/b/k, noise, encoder; 20–60 s.
* ``csvgen``: ``tests/helpers/csvgen.py`` (position-driven tool, block with a detent),
  random m/b/k/noise/encoder/duration; library effects except stribeck,
  outside: layered (its ``extra_force``) and drift (added to the force).
* ``impact``: ``tests/helpers/gen_impact.py`` (PD arm, stiff contact, impacts,
  bounces), every library effect and the four outside ones.
* ``holdout``: ``tests/helpers/gen_holdout.py``; a development generator since
  2026-12-22 (a hold-out before; see its docstring).
* ``mujoco`` (only when named; not in the default list): ``tests/helpers/gen_mujoco.py``,
  the MuJoCo physics engine (probe on a position actuator, block on a sprung
  slide joint, the engine's soft contact), every library effect and the four
  outside ones; a second HOLD-OUT, never tuned on. Skipped with one line when
  ``mujoco`` is not installed (``pip install -e '.[mujoco]'``).
* ``holdout2`` (only when named; not in the default list): ``tests/helpers/gen_holdout2.py``,
  a fresh HOLD-OUT written apart from the diagnosis and the other generators
  (an operator's hand impedance drives the arm, rigid inelastic contact with a
  tissue-like object, palpation motions, exponential integrator, strain gauge,
  jittered sample times), every library effect and the four outside ones; read
  only its aggregate line, never its records (see its docstring).

Cases: effect-free, one library effect, two, three (distinct, drawn uniformly
among what the generator can inject), or one outside-library effect
(relaxation, layered, drift, backlash); sizes 3–50× the force noise (RMS of
the effect's force over contact samples; estimated from the motion).

The project's answer (the recommendation chain, as ``teleop diagnose --add``
does it: ``diagnosis.diagnose(prep, add=[...])`` is what the CLI calls)::

    add = []
    repeat: dg = diagnose(prepare(t, x, f), add=add)
            stop if dg.recommendation is None (or repeats, or after --max-steps)
            add.append(dg.recommendation)

Scoring:

* **exact set**: the effects of ``add`` equal the injected library effects.
  ``contact_position`` is geometry, not an effect: issue 12 makes the rest
  position part of every fit (the diagnosis chooses one rest position or each
  contact's force step with the whole set of effects), so it is left out of the
  set on both sides, for every method; where it was injected, its accuracy is
  the rest-position error below.
* **false recommendation**: an effect-free record whose chain adds anything.
* **main parameter**: relative error of each injected effect's main parameter
  when it is in the final model: coulomb and stribeck amplitude (N), n of
  hunt_crossley, k3, c2, preload (N), force_delay d (s); contact_position:
  |rest found − rest| / displacement injected.
* **outside-library records**: ``says_not_in_library`` = the chain adds
  nothing and the last recommendation text says "not in the library";
  ``where`` = its findings/recommendation/notes text (lower case) names the
  place: relaxation → "hold", layered → "depth", drift → "drift" or "time",
  backlash → "reversal", "backlash" or "hysteresis" (sentences that say the
  model is "within the noise" there are not counted).
* **time**: CPU seconds per record (``time.process_time``, one BLAS thread
  per worker, so a loaded shared machine does not inflate it): prepare + the
  whole chain (the project), prepare + fit (peers; they share the project's
  prepare).
* ``contains_true``: the injected library effects are all among those the
  method ends with (extras allowed), on library cases; ``extra_effects_mean``:
  how many effects it names beyond the truth (contact_position not counted).
* ``exact_expressible``: exact set on library cases without force_delay and
  contact_position (the records a peer can get right), for every method.

Peers (optional extra ``peers``: ``pip install -e '.[peers]'``; one line and
skipped when absent): on the same contact samples and the same derivatives
(``prep.x_e``, ``prep.xd``, ``prep.xdd``, ``prep.f`` at ``prep.contact_idx``
of ``diagnosis.prepare``), the candidate columns are the library's own
regressors (``common.terms``): mass, damping, stiffness (base, always
allowed), coulomb, stribeck, hunt_crossley at n = 1.5 and 2.5 (two columns
each), cubic_stiffness, quadratic_damping, preload. An effect is selected
when any of its columns is. force_delay and contact_position have no column:
a peer cannot name them, records needing them fail for the peers.

* ``sysidentpy``: FROLS (``FROLS.error_reduction_ratio``) orders the columns,
  the number of terms is the minimum of BIC (N·ln MSE + p·ln N).
* ``pysindy``: STLSQ on unit-RMS columns; threshold from a grid by 5-fold
  contiguous held-out error (smallest error; within 1 % the larger threshold).

``--oracle`` (not timed): each record is also fitted with the base model
alone and with the true set of library effects (``diagnose(add=truth)``,
shapes searched as the chain does), and every library-case record the chain
got wrong is classed (``oracle_class``): *hidden* (the base model is already
within 1.15x the noise floor), *beyond* (the true set leaves > 1.5x the noise
and cuts the base error by < 30 %: dynamics the library does not hold), *not
a stop* (the true set gets a further recommendation), *equivalent* (the
chain's set leaves at most 1.05x the true set's held-out error), else
*selection* (the truth fits clearly better and the chain missed it). The
oracle fits with the diagnosis's own search, so a better search also moves
records between classes. Always printed: the share of library cases whose
final model's held-out error is within 1.2x the noise floor (how good the
model the user ends with is, whatever its effects are called).

Output: a markdown table on stdout, then one JSON line ``{"bench":
"diagnosis_accuracy", ...}`` with the summary; ``--json FILE`` writes summary
and per-record results.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):   # one core per worker: times are CPU s
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import diagnosis as D  # noqa: E402
from common import terms as T  # noqa: E402
from common.app import lockstep as SIM  # noqa: E402
from common.app import scenario as S  # noqa: E402
from tests.helpers import csvgen, gen_holdout, gen_holdout2, gen_impact, gen_mujoco  # noqa: E402

LIB = ("coulomb", "stribeck", "hunt_crossley", "cubic_stiffness", "quadratic_damping", "preload", "force_delay",
       "contact_position")
OUTSIDE = ("relaxation", "layered", "drift", "backlash")
FRICTION = {"coulomb", "stribeck"}
WHERE = {
    "relaxation": re.compile(r"\bhold"),
    "layered": re.compile(r"depth"),
    "drift": re.compile(r"drift|\btime\b"),
    "backlash": re.compile(r"reversal|backlash|hysteresis"),
}
GEN_EFFECTS = {
    "sim": (("coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping"), ()),
    "csvgen": (("coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping", "preload", "force_delay",
                "contact_position"), ("layered", "drift")),
    "impact": (LIB, OUTSIDE),
    "holdout": (LIB, OUTSIDE),
    "mujoco": (LIB, OUTSIDE),
    "holdout2": (gen_holdout2.LIBRARY, gen_holdout2.OUTSIDE),
}
ALL_GENERATORS = ("sim", "csvgen", "impact", "holdout")


# ---------------------------------------------------------------------------
# cases and records


def _logu(rng, lo, hi):
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def draw_case(rng, gen):
    lib, out = GEN_EFFECTS[gen]
    u = rng.random()
    if u < 0.15:
        return "none", ()
    if u < 0.45:
        return "single", (lib[int(rng.integers(len(lib)))],)
    if u < 0.70:
        return "pair", tuple(sorted(rng.choice(lib, 2, replace=False).tolist()))
    if u < 0.85 or not out:
        return "triple", tuple(sorted(rng.choice(lib, min(3, len(lib)), replace=False).tolist()))
    return "outside", (out[int(rng.integers(len(out)))],)


def _rms(a):
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


def make_sim(rng, seed, effects):
    noise = _logu(rng, 0.02, 0.2)
    k = _logu(rng, 250.0, 2000.0)
    m = _logu(rng, 0.1, 1.0)
    b = rng.uniform(0.1, 0.8) * 2 * math.sqrt(k * m)
    o = {"environment.hidden": list(effects), "duration_s": float(rng.uniform(20.0, 60.0)), "seed": int(seed % 2**31),
         "environment.mass_kg": m, "environment.damping_Ns_m": b, "environment.stiffness_N_m": k,
         "sensors.force_noise_N": noise, "sensors.encoder_resolution_m": _logu(rng, 1e-6, 1e-5)}
    d_typ = 7.0 / k                      # the operator's targets are 4–10 N
    main, scale = {}, {}
    for e in effects:
        s = _logu(rng, 3.0, 50.0) * noise
        if e == "coulomb":
            o["environment.coulomb_N"] = main[e] = s
        elif e == "cubic_stiffness":
            o["environment.cubic_stiffness_k3"] = main[e] = s / (0.35 * d_typ ** 3)
        elif e == "quadratic_damping":
            o["environment.quadratic_damping_c2"] = main[e] = s / (0.5 * 0.02 ** 2)
        elif e == "hunt_crossley":
            n = rng.uniform(1.3, 2.5)
            kh = k * d_typ ** (1 - n)
            o["environment.hunt_crossley_n"] = main[e] = n
            o["environment.hunt_crossley_k"] = kh
            o["environment.hunt_crossley_lambda"] = kh * rng.uniform(0.1, 1.0)
    sc = S.load("quick", o)
    r = SIM.run(sc)
    return r.slave["t"], r.slave["x"], r.slave["f"], main, scale, {"noise_N": noise}


def make_csvgen(rng, seed, effects):
    noise = _logu(rng, 0.02, 0.2)
    k = _logu(rng, 300.0, 3000.0)
    m = _logu(rng, 0.1, 1.0)
    tr = csvgen.Truth(mass_kg=m, damping_Ns_m=rng.uniform(0.1, 0.8) * 2 * math.sqrt(k * m), stiffness_N_m=k,
                      force_noise_N=noise, force_bias_N=rng.uniform(-0.5, 0.5), encoder_m=_logu(rng, 1e-6, 1e-5))
    dur = float(rng.uniform(8.0, 60.0))
    gseed = int(seed % 2**31)
    base = csvgen.generate([], seed=gseed, duration_s=dur, truth=csvgen.Truth(**{**tr.__dict__, "hidden": {}}))
    c = base.in_contact
    xr = np.empty_like(base.t)
    starts = np.flatnonzero(c[1:] & ~c[:-1]) + 1
    xr[:] = base.rest_positions_m[0]
    for j, s0 in enumerate(starts[: len(base.rest_positions_m)]):
        xr[s0:] = base.rest_positions_m[j]
    xe = (base.x_true - xr)[c]
    v = np.gradient(base.x_true, base.t)[c]
    d_typ = float(np.quantile(xe, 0.9)) if len(xe) else 0.01
    hidden, params, main, scale = [], {}, {}, {}
    for e in effects:
        s = _logu(rng, 3.0, 50.0) * noise
        if e == "coulomb":
            params[e] = {"F_c": s}
            main[e] = s
        elif e == "hunt_crossley":
            n = rng.uniform(1.3, 2.5)
            kh = k * d_typ ** (1 - n)
            params[e] = {"n": n, "k": kh, "lam": kh * rng.uniform(0.1, 1.0)}
            main[e] = n
        elif e == "cubic_stiffness":
            params[e] = {"k3": s / max(_rms(xe ** 3), 1e-15)}
            main[e] = params[e]["k3"]
        elif e == "quadratic_damping":
            params[e] = {"c2": s / max(_rms(v * np.abs(v)), 1e-10)}
            main[e] = params[e]["c2"]
        elif e == "preload":
            params[e] = {"F0": s}
            main[e] = s
        elif e == "force_delay":
            params[e] = {"d": rng.uniform(0.003, 0.02)}
            main[e] = params[e]["d"]
        elif e == "contact_position":
            u = float(np.clip(s / k, 1e-4, 1e-3))
            params["displaced_rest"] = {"u_max": u}
            main[e] = 0.05
            scale[e] = u / 2
        if e in ("coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping", "preload", "force_delay"):
            hidden.append(e)
        elif e == "contact_position":
            hidden.append("displaced_rest")
    extra = None
    drift = None
    if "layered" in effects:
        x_L = rng.uniform(0.3, 0.6) * d_typ
        k2 = rng.uniform(1.0, 3.0) * k
        extra = lambda xe_, v_, a_: k2 * np.maximum(xe_ - x_L, 0.0)  # noqa: E731
    if "drift" in effects:
        A = _logu(rng, 3.0, 50.0) * noise
        T_d, ph = rng.uniform(15.0, 80.0), rng.uniform(0, 2 * math.pi)
        drift = lambda t_: A * np.sin(2 * math.pi * t_ / T_d + ph)  # noqa: E731
    rec = csvgen.generate(hidden, seed=gseed, duration_s=dur, truth=tr, params=params, extra_force=extra)
    f = rec.f + (drift(rec.t) if drift else 0.0)
    return rec.t, rec.x, f, main, scale, {"noise_N": noise}


def make_impact(rng, seed, effects):
    r = gen_impact.generate(effects, seed=int(seed % 2**31))
    scale = {}
    if "contact_position" in effects:
        scale["contact_position"] = 0.65 * r.params["effects"]["u_max"]
    return r.t, r.x, r.f, dict(r.main), scale, {"noise_N": r.params["noise_N"]}


def make_holdout(rng, seed, effects):
    r = gen_holdout.generate(effects, seed=int(seed % 2**31))
    scale = {}
    if "contact_position" in effects:
        scale["contact_position"] = 0.75 * r.params["effects"]["u"]
    return r.t, r.x, r.f, dict(r.main), scale, {"noise_N": r.params["noise_N"]}


def _with_scale(r):
    """A record that carries its own ``scale`` (gen_mujoco, gen_holdout2)."""
    return r.t, r.x, r.f, dict(r.main), dict(r.scale), {"noise_N": r.params["noise_N"]}


def make_mujoco(rng, seed, effects):
    return _with_scale(gen_mujoco.generate(effects, seed=int(seed % 2**31)))


def make_holdout2(rng, seed, effects):
    return _with_scale(gen_holdout2.generate(effects, seed=int(seed % 2**31)))


MAKERS = {"sim": make_sim, "csvgen": make_csvgen, "impact": make_impact, "holdout": make_holdout,
          "mujoco": make_mujoco, "holdout2": make_holdout2}


# ---------------------------------------------------------------------------
# the project's chain


def _hc_n(specs):
    for s in specs:
        t = T.parse_spec(s)
        if t.name == "hunt_crossley":
            return t.args.get("n")
    return None


def final_parameters(dg) -> dict:
    """Main parameter of each effect in the final model, in the library's units."""
    fit = dg.fit
    p = dict(zip(fit.param_names, (float(v) for v in fit.theta)))
    out = {}
    for name, key in (("coulomb", "coulomb"), ("stribeck", "stribeck"), ("cubic_stiffness", "k3"),
                      ("quadratic_damping", "c2"), ("preload", "preload")):
        if key in p:
            out[name] = p[key]
    n = _hc_n(fit.state.specs)
    if n is not None:
        out["hunt_crossley"] = float(n)
    if fit.state.force_delay_s:
        out["force_delay"] = float(fit.state.force_delay_s)
    if fit.state.rest_position_m is not None:
        out["contact_position"] = float(fit.state.rest_position_m)
    return out


def _where_text(dg) -> str:
    parts = list(dg.findings) + [dg.recommendation_text or ""] + list(dg.prepared.notes)
    return " | ".join(p for p in parts if "within the noise" not in p).lower()


# ---------------------------------------------------------------------------
# peers


PEER_COLUMNS = [("mass", "mass"), ("damping", "damping"), ("stiffness", "stiffness"), ("coulomb", "coulomb"),
                ("stribeck", "stribeck"), ("hunt_crossley", "hunt_crossley(n=1.5)"),
                ("hunt_crossley", "hunt_crossley(n=2.5)"), ("cubic_stiffness", "cubic_stiffness"),
                ("quadratic_damping", "quadratic_damping"), ("preload", "preload")]
BASE = {"mass", "damping", "stiffness"}


def peer_matrix(prep):
    i = prep.contact_idx
    xe, xd, xdd = prep.x_e[i], prep.xd[i], prep.xdd[i]
    cols, owner, spec_of = [], [], []
    for eff, spec in PEER_COLUMNS:
        A = np.asarray(T.term(spec).regressor(xe, xd, xdd), float)
        A = A.reshape(len(xe), -1)
        for j in range(A.shape[1]):
            cols.append(A[:, j])
            owner.append(eff)
            spec_of.append((spec, j))
    return np.column_stack(cols), owner, spec_of, prep.f[i]


def _peer_result(sel, coef, owner, spec_of, X):
    found = sorted({owner[j] for j in sel if owner[j] not in BASE})
    params = {}
    for j in sel:
        eff = owner[j]
        spec, col = spec_of[j]
        if eff == "hunt_crossley":
            contrib = abs(coef[j]) * _rms(X[:, j])
            if contrib > params.get("_hc_contrib", -1):
                params["_hc_contrib"] = contrib
                params[eff] = T.term(spec).args["n"]
        elif eff not in BASE:
            params[eff] = float(coef[j])
    params.pop("_hc_contrib", None)
    return found, params


def peer_frols(X, y, owner, spec_of):
    from sysidentpy.model_structure_selection import FROLS

    fr = FROLS(order_selection=False, n_terms=X.shape[1])
    fr.max_lag = 0
    _, piv, _ = fr.error_reduction_ratio(X, y.reshape(-1, 1), X.shape[1])
    piv = [int(p) for p in np.asarray(piv)]
    N = len(y)
    best = None
    for k in range(1, len(piv) + 1):
        A = X[:, piv[:k]]
        th, *_ = np.linalg.lstsq(A, y, rcond=None)
        mse = float(np.mean((y - A @ th) ** 2))
        bic = N * math.log(max(mse, 1e-300)) + k * math.log(N)
        if best is None or bic < best[0]:
            best = (bic, k, th)
    sel = piv[: best[1]]
    coef = np.zeros(X.shape[1])
    coef[sel] = best[2]
    return _peer_result(sel, coef, owner, spec_of, X)


def peer_stlsq(X, y, owner, spec_of, folds=5):
    import warnings

    import pysindy as ps

    s = np.array([_rms(X[:, j]) or 1.0 for j in range(X.shape[1])])
    Xn = X / s
    ys = _rms(y) or 1.0
    yn = (y / ys).reshape(-1, 1)
    N = len(y)
    edges = np.linspace(0, N, folds + 1).astype(int)
    grid = np.logspace(-3.5, -0.5, 13)

    def fit(thr, A, b):
        opt = ps.STLSQ(threshold=thr, alpha=1e-8, max_iter=50)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            opt.fit(A, b)
        return np.asarray(opt.coef_).ravel()

    errs = []
    for thr in grid:
        e = 0.0
        for k in range(folds):
            te = np.zeros(N, bool)
            te[edges[k]:edges[k + 1]] = True
            c = fit(thr, Xn[~te], yn[~te])
            e += float(np.sum((yn[te, 0] - Xn[te] @ c) ** 2))
        errs.append(e / N)
    errs = np.array(errs)
    ok = np.flatnonzero(errs <= 1.01 * errs.min())
    thr = grid[int(ok.max())]
    c = fit(thr, Xn, yn)
    coef = c * ys / s
    sel = [j for j in range(X.shape[1]) if c[j] != 0]
    return _peer_result(sel, coef, owner, spec_of, X)


def peers_available():
    out = {}
    for name, mod in (("sysidentpy", "sysidentpy"), ("pysindy", "pysindy")):
        try:
            __import__(mod)
            out[name] = True
        except Exception:
            out[name] = False
    return out


# ---------------------------------------------------------------------------
# one record


def score_set(found, truth):
    """Exact set of effects; contact_position (geometry, in every fit) is left out on both sides."""
    return set(found) - {"contact_position"} == set(truth) - {"contact_position"}


def rel_errors(params, main, scale, truth):
    out = {}
    for e in truth:
        if e in params and e in main:
            sc = scale.get(e) or abs(main[e]) or 1.0
            out[e] = abs(params[e] - main[e]) / sc
    return out


def oracle(prep, lib_truth, chain_dg) -> dict:
    """What the record allows, whatever the selection: the base model's and the true set's held-out error.

    ``base_over_noise``: held-out RMS of mass-damping-stiffness over the noise floor (near 1: the effects are
    absorbed by the base model or within the noise, and no method can tell them); ``truth_over_noise``: the
    same with the true library effects added (``diagnose(add=truth)``, shapes searched as the chain does; far
    above 1: the record holds dynamics the true set does not explain: impacts, a shape outside the library's);
    ``truth_next``: what the diagnosis recommends after the true set (not None: the chain would not stop there).
    """
    base = D.diagnose(prep, add=[])
    out = {"base_over_noise": base.fit.rms_error_N / base.noise_floor_N if base.noise_floor_N > 0 else None,
           "chain_over_noise": (chain_dg.fit.rms_error_N / chain_dg.noise_floor_N
                                if chain_dg.noise_floor_N > 0 else None)}
    if lib_truth:
        try:
            # the contact geometry is the diagnosis's to decide, as in the chain; where the truth has a rest
            # position it is also given as an --add (the rest position then searched with the model), and the
            # lower held-out error of the two is the truth's
            tr = D.diagnose(prep, add=[e for e in lib_truth if e != "contact_position"])
            if "contact_position" in lib_truth:
                try:
                    tc = D.diagnose(prep, add=list(lib_truth))
                    if tc.fit.rms_error_N < tr.fit.rms_error_N:
                        tr = tc
                except ValueError:   # one contact episode: no rest position to set apart
                    pass
            out["truth_over_noise"] = tr.fit.rms_error_N / tr.noise_floor_N if tr.noise_floor_N > 0 else None
            out["truth_next"] = tr.recommendation
            out["truth_implausible"] = list(tr.fit.implausible)
        except Exception as e:
            out["truth_error"] = f"{type(e).__name__}: {e}".splitlines()[0][:200]
    return out


def oracle_class(r) -> str | None:
    """Why a library-case record failed: 'hidden' (the base model is within 1.15x the noise: nothing to find),
    'beyond' (the true set leaves > 1.5x the noise and cuts the base error by < 30 %: dynamics the library does
    not hold), 'not a stop' (the true set gets a further recommendation), 'equivalent' (the chain's set
    leaves at most 1.05x the true set's held-out error: the record does not favour the truth), else
    'selection' (the truth fits clearly better and the chain missed it)."""
    p, o = r["project"], r.get("oracle")
    if o is None or p.get("exact") or r["category"] not in ("single", "pair", "triple"):
        return None
    b, tr = o.get("base_over_noise"), o.get("truth_over_noise")
    if b is None or tr is None:
        return "error"
    if b <= 1.15:
        return "hidden"
    if tr > 1.5 and tr > 0.7 * b:
        return "beyond"
    if o.get("truth_next"):
        return "not a stop"
    c = o.get("chain_over_noise")
    if c is not None and c <= 1.05 * tr:
        return "equivalent"
    return "selection"


def one_record(job):
    i, gen, seed, max_steps, use_peers, with_oracle = job
    rng = np.random.default_rng(seed)
    category, effects = draw_case(rng, gen)
    lib_truth = tuple(e for e in effects if e in LIB)
    res = {"i": i, "generator": gen, "seed": seed, "category": category, "effects": list(effects)}
    try:
        t0 = time.perf_counter()
        t, x, f, main, scale, info = MAKERS[gen](rng, seed, effects)
        res["gen_s"] = time.perf_counter() - t0
        res["duration_s"] = float(t[-1] - t[0])
        res["noise_N"] = info["noise_N"]
        res["main_truth"] = main
        t0 = time.process_time()
        prep = D.prepare(t, x, f)
        t_prep = time.process_time() - t0
        t0 = time.process_time()
        add, dg = D.follow_recommendations(prep, max_steps)
        t_chain = time.process_time() - t0
    except Exception as e:  # a record the diagnosis refuses or a generator error: reported, counted as wrong
        res["error"] = f"{type(e).__name__}: {e}".splitlines()[0][:300]
        res["project"] = {"found": None, "exact": False}
        return res
    params = final_parameters(dg)
    proj = {"found": add, "exact": score_set(add, lib_truth), "params": params,
            "rel_err": rel_errors(params, main, scale, lib_truth), "time_s": t_prep + t_chain,
            "prepare_s": t_prep, "steps": len(add) + 1, "recommendation_text": dg.recommendation_text,
            "rms_over_noise": dg.fit.rms_error_N / dg.noise_floor_N if dg.noise_floor_N > 0 else None}
    if category == "outside":
        text = _where_text(dg)
        proj["says_not_in_library"] = (not add) and ("not in the library" in (dg.recommendation_text or ""))
        proj["where_named"] = bool(WHERE[effects[0]].search(text))
        proj["where_text"] = text[:600]
    res["project"] = proj
    if with_oracle:
        res["oracle"] = oracle(prep, lib_truth, dg)
    if use_peers:
        X, owner, spec_of, y = peer_matrix(prep)
        for name, fn in (("sysidentpy", peer_frols), ("pysindy", peer_stlsq)):
            if not use_peers.get(name):
                continue
            try:
                t0 = time.process_time()
                found, pp = fn(X, y, owner, spec_of)
                dt_ = time.process_time() - t0
                res[name] = {"found": found, "exact": score_set(found, lib_truth), "params": pp,
                             "rel_err": rel_errors(pp, main, scale, lib_truth), "time_s": t_prep + dt_, "fit_s": dt_}
                if category == "outside":
                    res[name]["says_not_in_library"] = not found
            except Exception as e:
                res[name] = {"found": None, "exact": False, "error": f"{type(e).__name__}: {e}"[:200]}
    return res


# ---------------------------------------------------------------------------
# summary


def _q(a, q):
    return float(np.quantile(a, q)) if len(a) else None


def summarize(results, methods):
    S = {}
    for m in methods:
        rows = [r for r in results if m in r]
        s = {}
        for cat in ("single", "pair", "triple"):
            rr = [r for r in rows if r["category"] == cat]
            s[f"exact_{cat}"] = (sum(r[m]["exact"] for r in rr) / len(rr)) if rr else None
            s[f"n_{cat}"] = len(rr)
        rr = [r for r in rows if r["category"] in ("single", "pair", "triple")
              and not ({"force_delay", "contact_position"} & set(r["effects"]))]
        s["exact_expressible"] = (sum(r[m]["exact"] for r in rr) / len(rr)) if rr else None
        s["n_expressible"] = len(rr)
        # recall: the true library effects are all among those selected (extras allowed)
        rl = [r for r in rows if r["category"] in ("single", "pair", "triple")]
        s["contains_true"] = (sum(set(r["effects"]) <= set(r[m].get("found") or []) for r in rl) / len(rl)) if rl else None
        ex = [len(set(r[m].get("found") or []) - set(r["effects"]) - {"contact_position"}) for r in rl]
        s["extra_effects_mean"] = float(np.mean(ex)) if ex else None
        none = [r for r in rows if r["category"] == "none"]
        s["n_none"] = len(none)
        s["false_rec_none"] = (sum(bool(r[m].get("found")) or r[m].get("found") is None for r in none) / len(none)
                               if none else None)
        if m == "project":   # how good the model the user ends with is, whatever its effects are called
            ro = [r[m]["rms_over_noise"] for r in rl if r[m].get("rms_over_noise") is not None]
            s["final_within_1_2"] = (sum(v <= 1.2 for v in ro) / len(ro)) if ro else None
            s["final_over_noise_median"] = _q(ro, 0.5)
        errs = [v for r in rows for v in (r[m].get("rel_err") or {}).values()]
        s["param_err_median"] = _q(errs, 0.5)
        s["param_err_p90"] = _q(errs, 0.9)
        s["param_n"] = len(errs)
        out = [r for r in rows if r["category"] == "outside"]
        s["n_outside"] = len(out)
        s["outside_not_in_library"] = (sum(bool(r[m].get("says_not_in_library")) for r in out) / len(out)
                                       if out else None)
        if m == "project":
            s["outside_where_named"] = (sum(bool(r[m].get("where_named")) for r in out) / len(out)) if out else None
        ts = [r[m]["time_s"] for r in rows if r[m].get("time_s") is not None]
        s["time_median_s"] = _q(ts, 0.5)
        s["time_p90_s"] = _q(ts, 0.9)
        s["errors"] = sum(1 for r in rows if r[m].get("found") is None)
        # per generator (library cases) and per single effect
        per_gen = {}
        for g in sorted({r["generator"] for r in rows}):
            rr = [r for r in rows if r["generator"] == g and r["category"] in ("single", "pair", "triple")]
            per_gen[g] = {"n": len(rr), "exact": (sum(r[m]["exact"] for r in rr) / len(rr)) if rr else None}
        s["by_generator"] = per_gen
        per_eff = {}
        for r in rows:
            if r["category"] == "single":
                e = r["effects"][0]
                d = per_eff.setdefault(e, [0, 0])
                d[0] += bool(r[m]["exact"])
                d[1] += 1
        s["single_by_effect"] = {e: {"exact": a / b, "n": b} for e, (a, b) in sorted(per_eff.items())}
        if out:
            per_out = {}
            for r in out:
                d = per_out.setdefault(r["effects"][0], {"n": 0, "not_in_library": 0, "where": 0, "ended_on": {}})
                d["n"] += 1
                d["not_in_library"] += bool(r[m].get("says_not_in_library"))
                d["where"] += bool(r[m].get("where_named"))
                key = ",".join(r[m].get("found") or []) or "—"
                d["ended_on"][key] = d["ended_on"].get(key, 0) + 1
            s["outside_by_effect"] = per_out
        S[m] = s
    return S


def _fmt(v, pct=True):
    if v is None:
        return "—"
    return f"{100 * v:.0f} %" if pct else f"{v:.3g}"


def table(S, methods) -> str:
    L = ["| method (CPU s) | singles exact | pairs exact | triples exact | false rec. (effect-free) | main param err median | "
         "p90 | outside: 'not in library' | outside: 'where' named | time/record median (p90) |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        s = S[m]
        L.append(f"| {m} | {_fmt(s['exact_single'])} (n={s['n_single']}) | {_fmt(s['exact_pair'])} (n={s['n_pair']}) | "
                 f"{_fmt(s['exact_triple'])} (n={s['n_triple']}) | {_fmt(s['false_rec_none'])} (n={s['n_none']}) | "
                 f"{_fmt(s['param_err_median'])} | {_fmt(s['param_err_p90'])} | "
                 f"{_fmt(s['outside_not_in_library'])} (n={s['n_outside']}) | "
                 f"{_fmt(s.get('outside_where_named'))} | "
                 f"{_fmt(s['time_median_s'], False)} s ({_fmt(s['time_p90_s'], False)} s) |")
    return "\n".join(L)


def report(S, methods, gens, results) -> str:
    """What the bench prints before its JSON line: the table, then one line per figure beside it."""
    L = [table(S, methods),
         "  exact set where no force_delay/contact_position is injected (what a peer can express): " + ", ".join(
             f"{m} {_fmt(S[m]['exact_expressible'])}" for m in methods) + f" (n={S['project']['n_expressible']})",
         "  true effects all among those named (extras allowed): " + ", ".join(
             f"{m} {_fmt(S[m]['contains_true'])} (+{S[m]['extra_effects_mean']:.2g} extra)" for m in methods),
         final_line(S)]
    for g in gens:
        L.append(f"  {g}: exact set on library cases " + ", ".join(
            f"{m} {_fmt(S[m]['by_generator'].get(g, {}).get('exact'))}" for m in methods)
            + f" (n={S['project']['by_generator'].get(g, {}).get('n', 0)})")
    return "\n".join(L + oracle_lines(results))


def final_line(S) -> str:
    p = S["project"]
    med = p.get("final_over_noise_median")
    return ("  the project's final model on library cases: held-out error within 1.2x the noise floor in "
            f"{_fmt(p.get('final_within_1_2'))}, median {'—' if med is None else f'{med:.2f}'}x the noise floor")


def oracle_lines(results) -> list[str]:
    """The failures of the project's chain by what the record allowed (``--oracle``)."""
    rows = [r for r in results if r.get("oracle") is not None and r["category"] in ("single", "pair", "triple")]
    if not rows:
        return []
    def classes(rr):
        return Counter(oracle_class(r) or "exact" for r in rr)

    L = []
    for cat in ("single", "pair", "triple", "all"):
        rr = [r for r in rows if cat == "all" or r["category"] == cat]
        if not rr:
            continue
        c = classes(rr)
        L.append(f"  oracle, {cat} (n={len(rr)}): " + ", ".join(
            f"{k} {c[k]}" for k in ("exact", "selection", "equivalent", "not a stop", "beyond", "hidden", "error")
            if c.get(k)))
    for g in sorted({r["generator"] for r in rows}):
        rr = [r for r in rows if r["generator"] == g]
        L.append(f"  oracle, {g} (n={len(rr)}): " + ", ".join(f"{k} {v}" for k, v in sorted(classes(rr).items())))
    return L


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300, help="records (default 300)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--generators", default=",".join(ALL_GENERATORS), help="comma-separated: " + ", ".join(MAKERS) + " (default: all but mujoco and holdout2)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (1 or 2; the machine is shared)")
    ap.add_argument("--json", metavar="FILE", default=None, help="write summary and per-record results here")
    ap.add_argument("--no-peers", action="store_true", help="skip SysIdentPy and pysindy")
    ap.add_argument("--max-steps", type=int, default=6, help="longest recommendation chain followed (default 6)")
    ap.add_argument("--oracle", action="store_true",
                    help="also fit the base model and the true set on each record, and class the failures "
                         "(hidden / beyond the library / truth not a stopping point / equivalent / selection); "
                         "not timed")
    ap.add_argument("--summarize", metavar="FILE", default=None,
                    help="no run: summarise the records of an earlier --json FILE (or its FILE.partial, one record "
                         "per line, left by a run that was stopped)")
    a = ap.parse_args(argv)
    if a.summarize:
        text = Path(a.summarize).read_text()
        try:
            results = json.loads(text)["records"]
        except (json.JSONDecodeError, KeyError, TypeError):
            results = [json.loads(line) for line in text.splitlines() if line.strip()]
        results.sort(key=lambda r: r["i"])
        methods = ["project"] + [k for k in ("sysidentpy", "pysindy") if any(k in r for r in results)]
        S = summarize(results, methods)
        print(report(S, methods, sorted({r["generator"] for r in results}), results))
        print(json.dumps({"bench": "diagnosis_accuracy", "meta": {"summarized": str(a.summarize),
                                                                  "n": len(results)}, "summary": S}, default=float))
        return 0
    gens = [g.strip() for g in a.generators.split(",") if g.strip()]
    for g in gens:
        if g not in MAKERS:
            ap.error(f"--generators: unknown {g!r}; known: {', '.join(MAKERS)}")
    if "mujoco" in gens and not gen_mujoco.available():
        print("mujoco not installed (pip install -e '.[mujoco]'): generator mujoco skipped", file=sys.stderr)
        gens = [g for g in gens if g != "mujoco"]
        if not gens:
            return 0
    if not 1 <= a.jobs <= 2:
        ap.error("--jobs: 1 or 2")
    peers = {} if a.no_peers else peers_available()
    for name, ok in peers.items():
        if not ok:
            print(f"{name} not installed (pip install -e '.[peers]'): skipped", file=sys.stderr)
    use_peers = {k: v for k, v in peers.items() if v}
    methods = ["project"] + [k for k in ("sysidentpy", "pysindy") if use_peers.get(k)]
    jobs = [(i, gens[i % len(gens)], a.seed * 1_000_003 + i, a.max_steps, use_peers, a.oracle) for i in range(a.n)]
    t0 = time.perf_counter()
    results = []
    partial = open(a.json + ".partial", "w") if a.json else None

    def keep(r):
        results.append(r)
        if partial:
            partial.write(json.dumps(r, default=float) + "\n")
            partial.flush()
        print(f"  {len(results)}/{a.n}", file=sys.stderr, end="\r")

    if a.jobs == 1:
        for j in jobs:
            keep(one_record(j))
    else:
        with mp.get_context("spawn").Pool(a.jobs) as pool:
            for r in pool.imap_unordered(one_record, jobs):
                keep(r)
    if partial:
        partial.close()
    wall = time.perf_counter() - t0
    results.sort(key=lambda r: r["i"])
    S = summarize(results, methods)
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip()
    except Exception:
        commit = ""
    meta = {"n": a.n, "seed": a.seed, "generators": gens, "jobs": a.jobs, "max_steps": a.max_steps,
            "wall_s": round(wall, 1), "commit": commit, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "python": platform.python_version(), "cpus": os.cpu_count(),
            "record_errors": sum(1 for r in results if "error" in r)}
    print(report(S, methods, gens, results))
    print(json.dumps({"bench": "diagnosis_accuracy", "meta": meta, "summary": S}, default=float))
    if a.json:
        Path(a.json).write_text(json.dumps({"meta": meta, "summary": S, "records": results}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
