"""Where the remaining error is, in words: by depth, by time in a hold, by time in the record.

The phase table says *in which phase* the model fails; these findings say
*how*, for the shapes no library term has:

* **depth** — the held-out residual, binned by deflection x_e (12 quantile
  bins of loading, hold and unloading samples), against a hinge
  a + b·x + c·max(0, x − x_L) and a parabola (three parameters each). A hinge
  that fits the bin means clearly better (≥ 30 % less squared error, and
  leaving the bin means within their noise) is a stiffness that changes at a
  depth — a layered material — not a smooth hardening;
* **time in a hold** — in every hold of at least 0.3 s, the mean residual of
  its first fifth minus that of its last third; a drop seen in most holds
  (mean ≥ 2 standard errors and at least the noise floor, the same sign in two thirds of the holds) is a force that
  relaxes while the position stands still — a memory effect;
* **time in the record** (``_record_time``, not in the findings: the
  residual of a missing effect varies with the motion, so on its own it
  calls too much a drift; a drifting sensor is found in free motion, see
  :func:`common.diagnosis.episodes.prepare`).

Each finding needs the error to be above 1.3× the noise floor. Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

from .records import HOLD, LOAD, UNLOAD

__all__ = ["where_findings"]


def _wls(X, y, w):
    sw = np.sqrt(w)
    th, *_ = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)
    r = y - X @ th
    return float(np.sum(w * r * r)), th


def _depth(eng, res, noise):
    m = np.isin(eng.phase, (LOAD, HOLD, UNLOAD))
    x, r = eng.xe[m], res[m]
    if len(x) < 240:
        return None
    edges = np.unique(np.quantile(x, np.linspace(0, 1, 13)))
    if len(edges) < 8:
        return None
    b = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    cnt = np.bincount(b, minlength=len(edges) - 1).astype(float)
    ok = cnt >= 10
    xm = np.bincount(b, weights=x, minlength=len(cnt))[ok] / cnt[ok]
    rm = np.bincount(b, weights=r, minlength=len(cnt))[ok] / cnt[ok]
    w = cnt[ok] / max(noise, 1e-12) ** 2
    if len(xm) < 6 or float(np.sqrt(np.mean(rm * rm))) < 0.5 * noise:
        return None
    one = np.ones_like(xm)
    sse_q, _ = _wls(np.column_stack([one, xm, xm * xm]), rm, w)
    best = None
    for xl in xm[1:-2]:
        sse, th = _wls(np.column_stack([one, xm, np.maximum(xm - xl, 0.0)]), rm, w)
        if best is None or sse < best[0]:
            best = (sse, float(xl), float(th[2]))
    if best is None:
        return None
    sse_h, xl, c = best
    sse_0, _ = _wls(one[:, None], rm, w)
    # the hinge must explain the shape of the bin means and beat a smooth curve clearly
    if sse_h < 0.7 * sse_q and sse_h <= 0.2 * sse_0 and abs(c) > 0:
        return (f"by depth: the error bends at a deflection of {xl * 1e3:.2f} mm — the stiffness changes by "
                f"{c:+.3g} N/m there, a kink no smooth hardening (cubic_stiffness, hunt_crossley) has: a layered "
                "material or a second contact?")
    return None


def _holds(eng, res, noise, dt):
    hold = eng.phase == HOLD
    idx = eng.idx
    cont = hold[1:] & hold[:-1] & (np.diff(idx) == 1)      # sample i+1 goes on the hold of sample i
    s = np.flatnonzero(hold & np.concatenate([[True], ~cont]))
    ends = np.flatnonzero(hold & np.concatenate([~cont, [True]]))
    drops = []
    for a, e in zip(s, ends):
        n = e - a + 1
        if n * dt < 0.3:
            continue
        seg = res[a:e + 1]
        drops.append(float(np.mean(seg[: max(1, n // 5)]) - np.mean(seg[-max(1, n // 3):])))
    if len(drops) < 3:
        return None
    d = np.array(drops)
    mean, se = float(np.mean(d)), float(np.std(d, ddof=1) / math.sqrt(len(d)))
    k = int(np.sum(np.sign(d) == np.sign(mean)))
    if abs(mean) >= max(2.0 * se, noise) and 3 * k >= 2 * len(d):
        how = "falls" if mean > 0 else "rises"
        return (f"by time in a hold: while the position stands still the measured force {how} against the model by "
                f"{abs(mean):.3g} N from the start to the end of a hold ({k} of {len(d)} holds) — "
                + ("relaxation (a viscoelastic object): a memory effect no library term has; write one as a user "
                   "term (docs/examples/relaxation.py)" if mean > 0 else "creep or a slow sensor: a memory effect"))
    return None


def _record_time(eng, res, noise):
    n = len(res)
    if n < 200:
        return None
    edges = np.linspace(0, n, 11).round().astype(int)
    means = np.array([np.mean(res[a:b]) for a, b in zip(edges[:-1], edges[1:])])
    # standard error of a tenth's mean from blocked means (residuals are correlated in time)
    nb = len(eng.block_edges) - 1
    se = float(np.std(eng.block_means(res), ddof=1) / math.sqrt(max(1.0, nb / 10)))   # conservative: drift inflates it
    spread = float(np.max(means) - np.min(means))
    if spread >= max(3.0 * se, noise) and float(np.std(means)) >= 0.5 * noise:
        i, j = int(np.argmin(means)), int(np.argmax(means))
        t = eng.t
        return (f"by time in the record: the mean error moves from {means[0]:+.3g} N (first tenth) to "
                f"{means[-1]:+.3g} N (last tenth), between {means[i]:+.3g} N near {t[edges[i]]:.0f} s and "
                f"{means[j]:+.3g} N near {t[edges[j]]:.0f} s — a slow change (a drifting force sensor bias, or an "
                "object that changes), not an effect of the motion")
    return None


def where_findings(prep, eng, fit, noise: float) -> list[str]:
    """Findings in words about the shape of the remaining error (see the module docstring)."""
    if not noise > 0 or fit.rms_error_N < 1.3 * noise or eng.n < 100:
        return []
    res = fit.residual
    out = []
    for f in (_holds(eng, res, noise, prep.dt_s), _depth(eng, res, noise)):
        if f:
            out.append(f)
    return out
