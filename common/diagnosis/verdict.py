"""The verdict: ranking, look-alikes, where the model fails, and the recommendation (with its rule)."""

from __future__ import annotations

import math

import numpy as np

from .effects import dependence, effect_of_kind  # noqa: F401  (dependence: its old home)
from .engine import is_tied, rms_of
from .records import FREE, IMPACT, PHASE_LABELS, PHASES, Candidate, Fit, Indistinguishable, Prepared

__all__ = ["rank", "indistinguishable", "phase_spans", "phase_summary", "findings", "largest_spans", "recommend",
           "dependence", "advice"]


# ---------------------------------------------------------------------------
# dependence of a term on the state, for advice on separating look-alikes


def advice(a: str, b: str, da: set, db: set) -> str:
    pair = f"{a} from {b}"
    if "contact_position" in (a, b):
        return (f"let the object come to rest before each press, or give --contact-position, to separate {pair}: "
                "a contact point that moves from press to press looks like a force offset")
    if "force_delay" in (a, b):
        return (f"press and release at several speeds with quick reversals to separate {pair}: a sensor delay "
                "shifts the force in time by a fixed d, so its effect grows with how fast the force changes")
    if "v" in da and "v" in db and ("x" in da) != ("x" in db):
        return f"vary speed at fixed depth (slow and fast wiggles at one depth) to separate {pair}"
    if da == {"v"} and db == {"v"}:
        return f"press at both much slower and much faster speeds to separate {pair}"
    if "v" not in da and "v" not in db:
        return f"press to a wider range of depths (shallow and deep) to separate {pair}"
    if ("v" in da) != ("v" in db):
        return f"vary speed independently of depth (each depth at slow and fast speed) to separate {pair}"
    return f"vary depth and speed independently (several depths, each at slow and fast speed) to separate {pair}"



# ---------------------------------------------------------------------------
# ranking and verdict


def rank(eng, cands: list, noise: float) -> list:
    """Best first by held-out error; candidates tied with the best go by fewer extra parameters."""
    if not cands:
        return []
    order = sorted(cands, key=lambda c: c.rms_error_N)
    best = order[0]
    tied = [c for c in order if c is best or is_tied(eng, c, best, noise)]
    rest = [c for c in order if all(c is not t for t in tied)]
    tied.sort(key=lambda c: (c.n_extra, c.rms_error_N))
    return tied + rest


def indistinguishable(diag, ranked: list) -> list:
    eng = diag.eng
    meaningful = [c for c in ranked if c.significant and c.reduction >= 0.05][:6]
    out = []
    for i, a in enumerate(meaningful):
        for b in meaningful[i + 1:]:
            if not is_tied(eng, a, b, diag.prep.noise_floor_N):
                continue
            z = eng.paired_z(a.residual, b.residual)
            ca, cb = a.contribution, b.contribution
            den = float(np.std(ca) * np.std(cb))
            corr = float(np.mean((ca - ca.mean()) * (cb - cb.mean())) / den) if den > 0 else 0.0
            if abs(corr) >= 0.9:
                da = _cand_dependence(diag, a)
                db = _cand_dependence(diag, b)
                out.append(Indistinguishable(a.effect, b.effect, a.rms_error_N, b.rms_error_N, z, corr,
                                             advice(a.effect, b.effect, da, db)))
    return out


def _cand_dependence(diag, c: Candidate) -> set:
    return effect_of_kind(c.kind).dependence(diag, c)


def phase_spans(prep: Prepared, eng, fit: Fit):
    """Contiguous spans of one phase with their RMS error (free motion: the force itself)."""
    lab = prep.labels
    n = len(lab)
    r2 = np.full(n, np.nan)
    r2[prep.free_mask] = prep.f[prep.free_mask] ** 2
    r2[eng.idx] = fit.residual ** 2
    chg = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate([[0], chg])
    ends = np.concatenate([chg, [n]])
    ok = np.isfinite(r2)
    cs = np.concatenate([[0.0], np.cumsum(np.where(ok, r2, 0.0))])
    cn = np.concatenate([[0], np.cumsum(ok)])
    spans = []
    for s, e_ in zip(starts, ends):
        code = int(lab[s])
        if code < 0:
            continue
        cnt = cn[e_] - cn[s]
        if cnt == 0:
            continue
        spans.append({"name": PHASES[code], "t0": float(prep.t[s]), "t1": float(prep.t[e_ - 1]),
                      "rms_error_N": float(math.sqrt((cs[e_] - cs[s]) / cnt))})
    return spans


def phase_summary(prep: Prepared, eng, fit: Fit):
    out = []
    for code, name in enumerate(PHASES):
        if code == FREE:
            m = prep.free_mask
            n = int(m.sum())
            rms = rms_of(prep.f[m]) if n else float("nan")
        elif code == IMPACT:   # not modelled: the size of the ringing itself
            m = prep.labels == IMPACT
            n = int(m.sum())
            rms = prep.impact_rms_N
        else:
            m = eng.phase == code
            n = int(m.sum())
            rms = rms_of(fit.residual[m]) if n else float("nan")
        if n:
            out.append({"name": name, "label": PHASE_LABELS[name], "n": n, "duration_s": n * prep.dt_s,
                        "rms_error_N": rms})
    return out


def findings(summary, fit: Fit, noise: float) -> list:
    contact = [p for p in summary if p["name"] not in ("free_motion", "impact") and p["n"] >= 20]
    out = []
    if not contact:
        return ["no contact phase has enough samples to compare"]
    calm = min(contact, key=lambda p: p["rms_error_N"])
    worst = max(contact, key=lambda p: p["rms_error_N"])
    ratio_all = fit.rms_error_N / noise if noise > 0 else float("inf")
    out.append(f"held-out error {fit.rms_error_N:.3g} N is {ratio_all:.2g}x the force sensor's noise floor "
               f"({noise:.3g} N)")
    if calm["rms_error_N"] > 0 and worst["rms_error_N"] / calm["rms_error_N"] >= 1.5:
        high = [p for p in contact if p is not calm and p["rms_error_N"] / calm["rms_error_N"] >= 1.5
                and p["rms_error_N"] >= 0.5 * worst["rms_error_N"]]
        high.sort(key=lambda p: -p["rms_error_N"])
        n_h = sum(p["n"] for p in high)
        rms_h = math.sqrt(sum(p["rms_error_N"] ** 2 * p["n"] for p in high) / n_h)
        names = [p["label"] for p in high]
        where = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        out.append(f"error is {rms_h / calm['rms_error_N']:.2g}x larger at {where} than during {calm['label']}")
    else:
        out.append(f"error is spread evenly over the contact phases (within 1.5x of {calm['label']})")
    if calm["rms_error_N"] <= 1.2 * noise:
        out.append(f"during {calm['label']} the model is within the noise ({calm['rms_error_N']:.3g} N)")
    return out


def largest_spans(prep: Prepared, eng, fit: Fit, k=5, window_s=0.1):
    n = prep.n
    r2 = np.zeros(n)
    cnt = np.zeros(n)
    r2[eng.idx] = fit.residual ** 2
    cnt[eng.idx] = 1
    w = max(1, int(round(window_s / prep.dt_s)))
    if n < w:
        return []
    cs = np.concatenate([[0.0], np.cumsum(r2)])
    cc = np.concatenate([[0.0], np.cumsum(cnt)])
    s = cs[w:] - cs[:-w]
    c = cc[w:] - cc[:-w]
    val = np.where(c >= 0.5 * w, s / np.maximum(c, 1), -1.0)
    out = []
    for _ in range(k):
        i = int(np.argmax(val))
        if val[i] <= 0:
            break
        labs = prep.labels[i:i + w]
        labs = labs[labs >= 0]
        ph = PHASES[int(np.bincount(labs).argmax())] if len(labs) else "free_motion"
        out.append({"t0": float(prep.t[i]), "t1": float(prep.t[min(i + w - 1, n - 1)]),
                    "rms_error_N": float(math.sqrt(val[i])), "phase": ph})
        val[max(0, i - w): i + w] = -1.0
    return out


def recommend(ranked, fit: Fit, noise: float):
    if not ranked:
        return None, "no candidate effects to try"
    ratio = fit.rms_error_N / noise if noise > 0 else float("inf")
    meaningful = [c for c in ranked if c.significant and c.reduction >= 0.10]
    plausible = [c for c in meaningful if c.plausible]
    ahead = [c for c in meaningful if c.with_contact and c.with_contact["plausible"]
             and c.with_contact["rms_error_N"] <= 0.9 * c.rms_error_N]
    if plausible and ahead:
        a = min(ahead, key=lambda c: c.with_contact["rms_error_N"])
        e2 = a.with_contact["rms_error_N"]
        if e2 < 0.8 * plausible[0].rms_error_N and a is not plausible[0] and a.effect != "contact_position":
            return a.effect, (
                f"add {a.effect}, then contact_position: together they cut the held-out error to {e2:.3g} N "
                f"({1 - e2 / fit.rms_error_N:.0%} removed; {a.effect} alone {a.rms_error_N:.3g} N), better than "
                f"{plausible[0].effect} alone ({plausible[0].rms_error_N:.3g} N), which also absorbs the contact "
                "geometry")
    if plausible:
        c = plausible[0]
        text = (f"add {c.effect}: it cuts the held-out error by {c.reduction:.0%} "
                f"({fit.rms_error_N:.3g} → {c.rms_error_N:.3g} N)")
        better = [m for m in meaningful if not m.plausible and m.rms_error_N < c.rms_error_N]
        if better:
            b = better[0]
            text += (f"; {b.effect} would cut it more ({b.reduction:.0%}) but makes {', '.join(b.implausible)} "
                     "implausible (another effect is probably missing as well)")
        if c.rms_error_N > 1.2 * noise:
            text += (f"; the error is then still {c.rms_error_N / noise:.2g}x the noise floor: add it "
                     f"(--add {c.effect}) and diagnose again for the next effect")
        return c.effect, text
    best = ranked[0]
    if meaningful:
        c = meaningful[0]
        return None, (f"{c.effect} would cut the held-out error by {c.reduction:.0%} but its parameters are "
                      f"implausible ({', '.join(c.implausible)}): no effect recommended; check the setup "
                      "(sign conventions, contact position)")
    if ratio <= 1.2:
        return None, (f"no effect recommended: the error ({fit.rms_error_N:.3g} N) is already within "
                      f"{ratio:.2g}x the noise floor and the best candidate ({best.effect}) removes only "
                      f"{max(best.reduction, 0):.1%} of it")
    if best.significant and best.reduction > 0:
        return None, (f"no effect recommended: the best candidate ({best.effect}) removes only "
                      f"{best.reduction:.1%} while the error is {ratio:.2g}x the noise floor; the missing effect "
                      "is probably not in the library (try --effects-file)")
    return None, (f"no effect recommended: no candidate lowers the held-out error consistently; the error is "
                  f"{ratio:.2g}x the noise floor, so the missing effect is probably not in the library")
