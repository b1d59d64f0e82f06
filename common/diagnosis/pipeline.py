"""``diagnose``: fit the model, apply ``--add`` steps, evaluate the library, rank and recommend."""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from common import terms as T

from . import verdict as V
from .effects import effect_for_name, special_effects, state_from_specs
from .records import AddStep, Diagnosis, ModelState, Prepared
from .search import Search
from .where import where_findings

__all__ = ["default_library", "diagnose", "fit_base_lstsq", "follow_recommendations"]


def default_library() -> list[str]:
    return T.available_terms() + special_effects()


def diagnose(
    prep: Prepared,
    model: Sequence[str] = T.BASE_TERMS,
    library: Sequence[str] | None = None,
    add: Sequence[str] = (),
    folds: int = 5,
    progress: Callable | None = None,
    search: Search | None = None,
) -> Diagnosis:
    """Fit ``model`` (term specs, may include ``force_delay(d=...)``), apply ``add`` in turn, rank candidates.

    ``library``: names of candidate effects (default: every registered term
    plus ``force_delay`` and ``contact_position``). ``add``: specs applied in
    turn, each refitted with the nonlinear parameters searched again.
    ``progress(stage, fraction)`` is called between stages (the CLI prints it
    on stderr for long records). ``search``: the :class:`Search` of an earlier
    diagnosis of the same record with the same folds, whose fits and candidate
    sweeps are reused (the same results, computed once: see
    :func:`follow_recommendations`).
    """
    if len(prep.contact_idx) < 20:
        raise ValueError(f"only {len(prep.contact_idx)} contact samples (force above the noise floor with x_e > 0): "
                         "not enough to fit a model")
    if search is not None and (search.prep is not prep or search.folds != folds):
        raise ValueError("search: from a diagnosis of another record or with other folds")
    dg = search if search is not None else Search(prep, folds, progress)
    if progress is not None:
        dg.progress = progress
    lib = list(library) if library is not None else default_library()
    geometry = "contact_position" in lib and "contact_position" not in [a.strip() for a in add]
    lib = [n for n in lib if n != "contact_position"] if geometry else lib
    # the contact geometry is part of every fit, not an effect to recommend: each contact's force step (the
    # paper's), or one rest position for all contacts. A missing effect can pass for either, so it is decided
    # with the whole set of effects: the diagnosis with the force steps first; if one rest position fits its
    # final model (or its start model, or a top candidate) significantly and by 5 % better, the diagnosis with that
    # rest position; the lower final error wins (by 5 % if it needs more effects).
    out = _diagnose(dg, model, lib, add, None)
    if geometry:
        final = out.selected_fit or out.fit
        tries = [final] + ([out.fit] if final is not out.fit else [])
        tries += [dg.fit(c.state) for c in out.candidates[:2]
                  if c.significant and c.reduction >= 0.10 and c.effect not in out.recommended_set]
        best = None
        for f in tries:   # one rest position significantly better for this model?
            o = _flip_geometry(dg, f)
            if o is not None and o.rms_error_N < 0.95 * f.rms_error_N and dg.eng.paired_z(f.residual, o.residual) >= 2.0:
                if best is None or o.rms_error_N < best.rms_error_N:
                    best = o
        if best is not None:
            # the rest position found with the model it helps most, kept for the whole diagnosis
            try:
                alt = _diagnose(dg, model, lib, add, best.state.rest_position_m)
            except ValueError:   # an --add the other geometry cannot apply (a term its look-alike kept, say)
                alt = None
            if alt is not None:
                f_alt = alt.selected_fit or alt.fit
                # a simpler answer needs only to fit better; a longer one clearly better (5 %)
                simpler = len(alt.recommended_set) <= len(out.recommended_set)
                if f_alt.rms_error_N < (1.0 if simpler else 0.95) * final.rms_error_N:
                    out = alt
    return out


def _diagnose(dg: Search, model, lib, add, rest_m) -> Diagnosis:
    prep = dg.prep
    st = state_from_specs(list(model))
    prog = dg.progress
    prog("fitting the model", None)
    fit = dg.fit(st)
    notes = []
    if rest_m is not None:   # one rest position for all contacts (see diagnose)
        fit, note = _contact_geometry(dg, fit, rest_m)
        notes.append(note)
    base_fit = fit
    steps = []
    for eff in add:
        if eff.strip() in ("stiffness", "damping") and eff.strip() in fit.state.names():
            # recommended where hunt_crossley had replaced the spring and damper; in this contact geometry the
            # variant that kept them was chosen, so there is nothing to add back
            notes.append(f"{eff.strip()}: already in the model in this contact geometry (hunt_crossley was added "
                         "beside the spring and damper): nothing added")
            continue
        prog(f"adding {eff}", None)
        c = dg.candidates(fit.state, fit, [], only=eff)[0]
        new_fit = dg.fit(c.state)
        if c.kind == "term":  # the candidate as the sweep judged it: the shapes searched again (Search.reshaped)
            c = dg.reshaped(fit.state, fit, c, refit=new_fit)
        steps.append(AddStep(effect=eff, candidate=c, before=fit, after=new_fit))
        fit = new_fit
    cands = dg.candidates(fit.state, fit, lib)
    ranked = V.rank(dg.eng, cands, prep.noise_floor_N)
    prog("ranking and phases", None)
    noise = prep.noise_floor_N
    summary = V.phase_summary(prep, dg.eng, fit)
    rec, rec_text = V.recommend(ranked, fit, noise)
    pair = _implausible_pair(dg, fit, ranked, lib, noise)
    if pair is not None:
        rec, rec_text = pair
    elif rec is None:
        pair = _joint_pair(dg, fit, ranked, lib, noise)
        if pair is not None:
            rec, rec_text = pair
    chosen, chain, final = _select_set(dg, fit, ranked, rec, lib, noise) if rec else ([], [], fit)
    free_law = _free_depth_law_wins(dg, final, noise)
    if free_law is not None:
        rms_s, names = free_law
        best_rms = final.rms_error_N
        rec, chosen, chain, final = None, [], [], fit
        rec_text = (f"no effect recommended: the force depends on the deflection in a way no library effect has — a "
                    f"free depth law (a linear spline in the deflection) in place of {names} leaves {rms_s:.3g} N "
                    f"({rms_s / noise:.2g}x the noise floor) where the best set of library effects leaves "
                    f"{best_rms:.3g} N; the missing effect is "
                    "probably not in the library (a layered material, or a second contact at some depth?)")
    elif rec is None and any(n.startswith("sensor drift") for n in prep.notes):
        rec_text += ("; the free-motion force level drifts (see the notes): a sensor drift, not in the library — "
                     "tared piecewise before the fit, not an effect of the object")
    if chosen:
        if chosen[0] != rec:
            rec_text = (f"add {chosen[0]} (the set selection ends without {rec}, which a look-alike or the rest of "
                        "the set stands in for: see the whole set below); " + rec_text)
            rec = chosen[0]
        if len(chosen) > 1 or final.rms_error_N > 1.2 * noise:
            rec_text += (f"; the whole set (forward–backward selection, each step confirmed by held-out CV): "
                         f"{' + '.join(chosen)}, held-out error {fit.rms_error_N:.3g} → {final.rms_error_N:.3g} N "
                         f"({final.rms_error_N / noise:.2g}x the noise floor)" if noise > 0 else "")
    return Diagnosis(
        prepared=prep, fit=fit, noise_floor_N=noise, phase_spans=V.phase_spans(prep, dg.eng, fit),
        phase_summary=summary, findings=V.findings(summary, fit, noise) + where_findings(prep, dg.eng, fit, noise),
        largest_spans=V.largest_spans(prep, dg.eng, fit), candidates=ranked,
        indistinguishable=V.indistinguishable(dg, ranked), recommendation=rec, recommendation_text=rec_text,
        steps=steps, base_fit=base_fit, folds=dg.eng.K, recommended_set=chosen, selection=chain,
        selected_fit=final if chosen else None, notes=notes,
    )


def _implausible_pair(dg: Search, fit, ranked, lib, noise):
    """An effect that is implausible alone but plausible with a second one: the pair, chosen jointly.

    A missing effect bends the parameters of the others: a sensor delay makes
    hunt_crossley's damping λ negative (f(t − d) ≈ f − d·ḟ), a delay or an
    unmodelled spring flips the mass. When the best consistent candidate is
    implausible only in its linear parameters and clearly better (≥ 20 % less
    held-out error) than the best plausible one (or than the model, when none
    is plausible), every library effect is tried with it; a pair whose joint
    fit has every excited parameter plausible, that lowers the error
    consistently and significantly below that plausible alternative (by
    ≥ 20 %), is recommended (the first of the two; the set selection adds the
    second). None otherwise.
    """
    meaningful = [c for c in ranked if c.significant and c.reduction >= 0.10]
    if not meaningful:
        return None
    plausible = [c for c in meaningful if c.plausible]
    ref = plausible[0] if plausible else None
    ref_rms = ref.rms_error_N if ref is not None else fit.rms_error_N
    bad = [c for c in meaningful if not c.plausible and "n" not in c.implausible
           and not any(p.endswith("_s") for p in c.implausible) and c.rms_error_N < 0.8 * ref_rms]
    if not bad:
        return None
    c = min(bad, key=lambda x: x.rms_error_N)
    f_c = dg.fit(c.state)
    others = [n for n in lib if n.split("(")[0].strip() != c.effect]
    best = None
    for a in sorted(dg.candidates(f_c.state, f_c, others), key=lambda x: x.rms_error_N):
        if not (a.significant and a.reduction >= 0.10):
            continue
        f_a = dg.fit(a.state)
        if f_a.implausible or f_a.rms_error_N >= 0.8 * ref_rms:
            continue
        z = dg.eng.paired_z(ref.residual if ref is not None else fit.residual, f_a.residual)
        if z >= 2.0:
            best = (a, f_a)
            break
    if best is None:
        return None
    a, f_a = best
    alt = f"; {ref.effect} alone leaves {ref.rms_error_N:.3g} N" if ref is not None else ""
    return c.effect, (f"add {c.effect}, then {a.effect}: together they cut the held-out error to "
                      f"{f_a.rms_error_N:.3g} N ({1 - f_a.rms_error_N / fit.rms_error_N:.0%} removed) with every "
                      f"parameter plausible; {c.effect} alone makes {', '.join(c.implausible)} implausible, the "
                      f"bend that the missing {a.effect} leaves in it{alt}")


def _joint_pair(dg: Search, fit, ranked, lib, noise, top: int = 3):
    """Two effects that lower the held-out error consistently only together: the pair, chosen jointly.

    Two effects of the same variable (coulomb and quadratic_damping, both odd
    in the speed) can each fit one part of a record and miss another alone:
    on a record of two presses at different speeds each lowered the held-out
    error by 30–40 % overall and raised it in the other press's folds, so
    neither was consistent and the one-at-a-time rule recommended nothing,
    while with either in the model the other was better in every fold and
    the pair left the noise. So when nothing is recommended and the error is
    above the noise (> 1.2× the floor), each of the ``top`` best candidates
    (plausible or not: alone, one bends towards the other — coulomb went
    negative there) is put in the model and the rest of
    the library judged against it; a pair is recommended (the first of the
    two; the set selection adds the second) when each of its effects passes
    the recommendation rule with the other in the model (consistent over
    folds, ≥ 10 %, plausible where excited), and the pair lowers the error
    below the model's by ≥ 20 % (twice the single rule's share, for two
    effects), in at least K−1 of the K folds, significantly (paired z ≥ 2),
    with every excited parameter plausible. None otherwise.
    """
    if not noise > 0 or fit.rms_error_N <= 1.2 * noise:
        return None
    alone: dict = {}
    for c in ranked:
        if c.effect != "contact_position":
            alone.setdefault(c.effect, c)
    picks = list(alone.values())[:top]
    e = dg.eng

    def names_of(eff):
        return [n for n in lib if n.split("(")[0].strip() == eff]

    def passes(c):
        return c.significant and c.reduction >= 0.10 and c.plausible

    s_old = np.bincount(e.fold, weights=fit.residual * fit.residual, minlength=e.K)
    best = None
    for a in picks:
        f_a = dg.fit(a.state)
        # the second is what the set selection will add after the first (its _next), not just any candidate that
        # passes the thresholds: the pair recommended is the pair the chain then builds
        ranked_a, rec_a = _next(dg, f_a, [a.effect], lib, noise)
        b = next((c for c in ranked_a if c.effect == rec_a), None)
        if b is None or b.effect not in alone or not passes(b):
            continue
        f_ab = dg.fit(b.state)
        s_new = np.bincount(e.fold, weights=f_ab.residual * f_ab.residual, minlength=e.K)
        if (f_ab.implausible or f_ab.rms_error_N > 0.8 * fit.rms_error_N or int(np.sum(s_new < s_old)) < e.K - 1
                or e.paired_z(fit.residual, f_ab.residual) < 2.0):
            continue
        if best is not None and f_ab.rms_error_N >= best[2].rms_error_N:
            continue
        f_b = dg.fit(alone[b.effect].state)   # and the first judged with the second in: both are needed
        back = [x for x in dg.candidates(f_b.state, f_b, names_of(a.effect)) if x.effect == a.effect]
        if back and passes(back[0]):
            best = (a, b, f_ab)
    if best is None:
        return None
    a, b, f_ab = best
    bb = alone[b.effect]

    def alone_text(c):
        return (f"{c.effect} {max(c.reduction, 0):.0%}" + ("" if c.significant else " (not consistently)")
                + ("" if c.plausible else f" (with {', '.join(c.implausible)} implausible)"))

    return a.effect, (f"add {a.effect}, then {b.effect}: together they cut the held-out error to "
                      f"{f_ab.rms_error_N:.3g} N ({1 - f_ab.rms_error_N / fit.rms_error_N:.0%} removed overall, "
                      f"lower in {e.K - 1} or more of the {e.K} folds); alone they remove {alone_text(a)} and "
                      f"{alone_text(bb)}: each stands in for the other in some contacts and fails in others")


DEPTH_LAWS = ("hunt_crossley", "cubic_stiffness")


def _free_depth_law_wins(dg: Search, fit, noise: float, knots: int = 6):
    """Is the force's dependence on the deflection outside the library? (None, or (held-out error, what it replaced))

    Asked only of a model that has a depth law. Its depth laws
    (hunt_crossley, cubic_stiffness; the linear spring where hunt_crossley
    replaced it) are replaced by a free one: the linear
    spring plus ramps max(0, x_e − κ_j) at ``knots`` quantiles of the
    deflection (a linear spline in x_e through zero, any continuous
    stiffness law to within its knots), at the force-step contact points.
    When that fits clearly better on held-out data — the model error above
    the noise (> 1.2× the floor), better in at least K−1 of the K folds and
    the median fold's squared error at most 0.64× the model's (20 % off its
    RMS) — the library's depth laws do not describe this object and none is
    recommended. A library law
    that is right leaves the spline nothing to gain (the spline is only an
    approximation of it; hunt_crossley's depth-dependent damping it lacks).
    A missing preload is the exception (the spline's first ramp imitates its
    force step): where a preload would pass the recommendation rule's bar on
    this model, the spline must also win with a preload on both sides.
    """
    if not noise > 0 or fit.rms_error_N <= 1.2 * noise:
        return None
    st = fit.state
    parsed = [T.parse_spec(x) for x in st.specs]
    had = [p.name for p in parsed if p.name in DEPTH_LAWS]
    if not had:   # the question is whether the depth law chosen is the right law; with none chosen, other
        return None   # effects still to find (a preload, the contact geometry) would pass for a depth law
    specs = [p.spec for p in parsed if p.name not in DEPTH_LAWS]
    kept = [T.parse_spec(x).name for x in specs]
    for b in ("stiffness", "damping"):      # a law that replaced the spring and damper gives them back
        if b not in kept:
            specs.append(b)
    shift = 0.0 if "hunt_crossley" in had and st.rest_position_m is None else st.contact_shift_m
    ns = ModelState(specs, shift, st.force_delay_s, (), st.rest_position_m)
    e = dg.eng
    xe, xd, xdd = e.state_arrays(ns)
    pos = xe[xe > 0]
    if len(pos) < 50:
        return None
    kn = np.unique(np.quantile(pos, np.linspace(0.1, 0.85, knots)))
    ramps = np.maximum(xe[:, None] - kn[None, :], 0.0)
    # A missing preload (a force step at contact) is what a steep first ramp imitates best: where a preload
    # would itself pass the recommendation rule's bar (≥ 10 % off the error, lower in K−1 of K folds), the spline
    # is also asked to win with a preload on both sides; a library law that then fits as well is not refuted.
    def fold_sse(r):
        return np.bincount(e.fold, weights=r * r, minlength=e.K)

    sides = [([], fold_sse(fit.residual))]
    if "preload" not in kept:
        pf = dg.fit(ModelState(list(st.specs) + ["preload"], st.contact_shift_m, st.force_delay_s, st.free,
                               st.rest_position_m))
        s_pf = fold_sse(pf.residual)
        if pf.rms_error_N <= 0.9 * fit.rms_error_N and int(np.sum(s_pf < sides[0][1])) >= e.K - 1:
            sides.append((["preload"], s_pf))
    won = None
    for extra, s_old in sides:
        A = np.hstack([e.columns(list(T.Model(specs + extra).terms), xe, xd, xdd), ramps])
        res, _, _ = e.cv(A)
        # per fold: a spline extrapolated past the depths its training folds saw can fail one fold badly, so
        # the verdict is the folds' (most of them better, the median fold's squared error ≤ 0.64× = 20 % off)
        s_new = fold_sse(res)
        folds = int(np.sum(s_new < s_old))
        ratio = float(np.median(s_new / np.maximum(s_old, 1e-300)))
        if not (ratio <= 0.64 and folds >= e.K - 1):
            return None
        if won is None:
            won = float(math.sqrt(np.median(s_new / np.bincount(e.fold, minlength=e.K))))
    return won, " + ".join(had)


def _flip_geometry(dg: Search, fit):
    """``fit`` refitted with the other contact geometry (None where it cannot be)."""
    eff = effect_for_name("contact_position")
    st = fit.state
    if st.rest_position_m is not None:
        wo = eff.without(st, "contact_position")
        return dg.fit(wo) if wo is not None else None
    if not eff.offered(dg, st):
        return None
    c = eff.evaluate(dg, st, fit, list(T.Model(st.specs).terms), [True])[0]
    return dg.fit(c.state) if _rest_possible(dg, c.state.rest_position_m, fit) else None


def _rest_possible(dg: Search, X, fit=None) -> bool:
    """A rest position beyond every contact's force step would mean force before the object is reached.

    The force step locates a contact only to within the deflection at which
    the spring's force rises out of the noise (3 σ / k, with the model's
    stiffness k): a rest position up to that far beyond the last force step
    is as possible as one before it.
    """
    xc = [ep.contact_position_m for ep in dg.prep.episodes]
    tol = 0.0
    if fit is not None and "stiffness" in fit.param_names:
        k = float(fit.theta[fit.param_names.index("stiffness")])
        if k > 0 and dg.prep.noise_floor_N > 0:
            tol = 3.0 * dg.prep.noise_floor_N / k
    return X is not None and bool(xc) and X <= max(xc) + tol


def _contact_geometry(dg: Search, fit, X: float):
    """``fit`` refitted with one rest position X for all contacts instead of each contact's force step.

    The force step gives each contact's position, which is right when the
    object is at rest when touched and wrong after a bounce or a kick (the
    object still moving) or when it is stuck; one rest position is right for
    an object that returns to the same place. X was found (by
    :func:`diagnose`) with the model it helps most and stays fixed.
    """
    xc = np.array([ep.contact_position_m for ep in dg.prep.episodes])
    st = fit.state
    ns = ModelState(list(st.specs), xc - X, st.force_delay_s, tuple(f for f in st.free if f != "contact_position"), X)
    new = dg.fit(ns)
    return new, (f"contact geometry: one rest position {X * 1e3:.3f} mm for all contacts fits better than each "
                 f"contact's force step ({xc.min() * 1e3:.3f} to {xc.max() * 1e3:.3f} mm; the object was touched "
                 "while moving or away from rest, or a soft contact's force rose too gently for its step to show "
                 "where the contact began): used in every fit")


def _select_set(dg: Search, fit, ranked, rec, lib, noise, max_steps: int = 4):
    """Forward–backward selection of the set of effects, each step confirmed by held-out CV.

    Forward: add the recommended effect (the recommendation rule of
    :func:`verdict.recommend`: consistent over folds, ≥ 10 % of the held-out
    error, plausible where excited), refit with every free nonlinear parameter
    searched again, and evaluate the rest of the library against the new
    model. Backward, after each addition: an effect chosen earlier whose
    removal raises the held-out error by less than 2 % and not significantly
    (paired z < 2) is dropped — the first pick of a greedy search can stand in
    for a pair (friction for stiffness at the contact, say) until the right
    effects are in. Stops when nothing is recommended, or after ``max_steps``.
    Returns (names, steps, final fit).
    """
    chosen: list[str] = []
    steps: list[dict] = []
    cur, cur_ranked, cur_rec = fit, ranked, rec
    for _pass in range(3):
        cur = _forward(dg, cur, cur_ranked, cur_rec, chosen, lib, noise, steps, max_steps)
        swapped = _swap_simpler(dg, cur, chosen, lib, noise, steps, max_steps)
        if swapped is None:
            break
        cur = swapped
        cur_ranked, cur_rec = _next(dg, cur, chosen, lib, noise)
    return chosen, steps, cur


def _next(dg: Search, cur, chosen, lib, noise, exclude=()):
    """The library against ``cur``: ranked candidates and the recommendation rule's pick."""
    cands = dg.candidates(cur.state, cur, [n for n in lib if n.split("(")[0].strip() not in chosen
                                           and n.split("(")[0].strip() not in exclude])
    ranked = V.rank(dg.eng, cands, noise)
    return ranked, V.recommend(ranked, cur, noise)[0]


def _forward(dg: Search, cur, cur_ranked, cur_rec, chosen, lib, noise, steps, max_steps, exclude=()):
    """Forward steps (each followed by the backward check) from ``cur`` until nothing is recommended."""
    while cur_rec and len(chosen) < max_steps:
        c = next((x for x in cur_ranked if x.effect == cur_rec), None)
        if c is None:
            break
        new = dg.fit(c.state)
        chosen.append(c.effect)
        steps.append({"step": "add", "effect": c.effect, "spec": c.spec, "rms_error_N": new.rms_error_N})
        for name in chosen[:-1]:
            st_wo = effect_for_name(name).without(new.state, name)
            if st_wo is None:
                continue
            f_wo = dg.fit(st_wo)
            if f_wo.rms_error_N <= 1.02 * new.rms_error_N and dg.eng.paired_z(f_wo.residual, new.residual) < 2.0:
                chosen.remove(name)
                steps.append({"step": "drop", "effect": name, "rms_error_N": f_wo.rms_error_N})
                new = f_wo
                break
        cur = new
        dg.progress(f"set selection: {' + '.join(chosen)}", None)
        cur_ranked, cur_rec = _next(dg, cur, chosen, lib, noise, exclude)
    return cur


# a chosen effect and the simpler library effect nested in it, which it stands in for on a record that hardly
# excites the difference (stribeck whose decay speed is above the speeds seen is a coulomb). Look-alikes that are
# not nested (hunt_crossley and cubic_stiffness) are different laws: a tie between them is no reason to swap
SIMPLER = {"stribeck": ("coulomb",)}


def _swap_simpler(dg: Search, cur, chosen: list, lib, noise, steps: list, max_steps: int):
    """Swap step of the stepwise selection: an effect of the set replaced by the simpler one nested in it.

    The simpler effect takes the place of the chosen one when the model with
    it fits about as well — held-out error at most 2 % higher and not
    significantly higher (paired z < 2), the rule the backward step uses to
    drop an effect — and leaves its parameters plausible; or when the set
    completed from it by forward steps (without the effect it replaced) does:
    a stribeck whose decay stands in for coulomb and part of a quadratic
    damping is worth less than coulomb + quadratic_damping that fit as well.
    The set is changed in place; returns the new fit, or None when nothing was
    swapped.
    """
    names = [n.split("(")[0].strip() for n in lib]
    for i, name in enumerate(list(chosen)):
        for alt in SIMPLER.get(name, ()):
            if alt in chosen or alt not in names:
                continue
            st_wo = effect_for_name(name).without(cur.state, name)
            if st_wo is None:
                continue
            f_wo = dg.fit(st_wo)
            try:
                c = dg.candidates(f_wo.state, f_wo, [], only=alt)[0]
            except ValueError:
                continue
            if not c.plausible:
                continue
            new = dg.fit(c.state)
            trial = chosen[:i] + [alt] + chosen[i + 1:]
            trial_steps = [{"step": "swap", "effect": alt, "replaces": name, "rms_error_N": new.rms_error_N}]
            if not (new.rms_error_N <= 1.02 * cur.rms_error_N and dg.eng.paired_z(new.residual, cur.residual) < 2.0):
                ranked, rec = _next(dg, new, trial, lib, noise, exclude=(name,))
                if not rec:
                    continue
                new = _forward(dg, new, ranked, rec, trial, lib, noise, trial_steps, max_steps, exclude=(name,))
                if not (new.rms_error_N <= 1.02 * cur.rms_error_N
                        and dg.eng.paired_z(new.residual, cur.residual) < 2.0):
                    continue
            chosen[:] = trial
            steps.extend(trial_steps)
            return new
    return None


def follow_recommendations(prep: Prepared, max_steps: int = 6) -> tuple[list[str], Diagnosis]:
    """The recommendation chain as a user follows it with ``teleop diagnose --add``: diagnose, add what is
    recommended, diagnose again, until nothing (or an effect already added) is recommended or ``max_steps``
    effects were added. Returns the effects added and the last diagnosis. The steps share one
    :class:`Search`: step k+1 refits the models step k fitted (its start, its ``--add`` steps, its set
    selection), which are computed once."""
    add: list[str] = []
    search = Search(prep, 5, None)
    while True:
        dg = diagnose(prep, add=add, search=search)
        rec = dg.recommendation
        if not rec or rec in add or len(add) >= max_steps:
            return add, dg
        add.append(rec)


def fit_base_lstsq(prep: Prepared, model: Sequence[str] = T.BASE_TERMS):
    """One least-squares fit of ``model`` on the contact samples (the floor for benchmarks)."""
    m = T.Model(list(model))
    i = prep.contact_idx
    A = m.regressors(prep.x_e[i], prep.xd[i], prep.xdd[i])
    theta, *_ = np.linalg.lstsq(A, prep.f[i], rcond=None)
    return theta
