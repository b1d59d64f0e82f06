"""The search: fit a model with held-out errors, and evaluate candidate effects against it.

:class:`Search` (was ``_Diagnoser``) holds the engine and the nonlinear
searches the effects share (hunt_crossley's n with per-episode contact points,
the sensor delay d, one rest position); which effects exist and how each is
evaluated is in :mod:`common.diagnosis.effects`.
"""

from __future__ import annotations

import copy
import hashlib
import math
from typing import Callable, Sequence

import numpy as np

from common import terms as T

from .effects import EFFECTS, effect_for_name, effect_for_spec
from .engine import COARSE_STRIDE, BatchSSE, Engine, as_episode_array, grid_search, rms_of, soft_contact
from .records import DELAY_PLAUSIBLE_S, DELAY_RANGE_S, FREE, HC_N_RANGE, PHASE_LABELS, PHASES, Candidate, Fit, ModelState, Prepared

__all__ = ["Search", "fit_key", "state_key"]


def state_key(st: ModelState) -> tuple:
    """A model state as a dict key (its numbers bit for bit)."""
    shift = st.contact_shift_m
    shift = ("a", np.asarray(shift, float).tobytes()) if isinstance(shift, np.ndarray) else float(shift)
    return (tuple(st.specs), shift, float(st.force_delay_s), tuple(st.free), st.rest_position_m)


def fit_key(f: Fit) -> tuple:
    """What a candidate sweep reads of the current fit (its state, errors and prediction), as a dict key."""
    h = hashlib.blake2b(np.ascontiguousarray(f.residual).tobytes(), digest_size=16)
    h.update(np.ascontiguousarray(f.predicted).tobytes())
    return (state_key(f.state), float(f.rms_error_N), tuple(f.implausible), h.digest())


class Search:
    """The searches of one record. A fit and a candidate sweep are functions of the model state (and, for a
    sweep, of the current fit and the library): each is computed once and kept, so the diagnoses of a
    recommendation chain (:func:`~common.diagnosis.pipeline.follow_recommendations`), which share one search,
    fit each model once instead of once per step."""

    def __init__(self, prep: Prepared, folds: int, progress: Callable | None):
        self.prep = prep
        self.folds = folds
        self.eng = Engine(prep, folds=folds)
        self.progress = progress or (lambda stage, frac=None: None)
        self._fits: dict = {}
        self._sweeps: dict = {}
        self._evaluated: dict = {}
        e = self.eng
        if e.n:
            self.x0 = float(np.median(e.xe[e.xe > 0])) if np.any(e.xe > 0) else 1e-3
            self.v0 = float(np.quantile(np.abs(e.xd), 0.75)) or 1e-3
            self.a0 = float(np.quantile(np.abs(e.xdd), 0.75)) or 1e-3

    # a fitted model --------------------------------------------------------
    def fit(self, st: ModelState) -> Fit:
        """Fit (and cross-validate) a model; re-tune its free nonlinear parameters first.

        ``hunt_crossley``'s n and ``force_delay``'s d, when they were found by
        the diagnosis (not given), are searched again on all contact data
        whenever the model changes (an effect added later changes them), and a
        soft-contact model gets its per-episode contact points refined, or, with
        one rest position, that rest position searched with n when it is free
        (each effect's ``retune``, in their ``retune_order``). Kept per state (see the class).
        """
        key = state_key(st)
        if key not in self._fits:
            self._fits[key] = self._fit(st)
        return self._fits[key]

    def _fit(self, st: ModelState) -> Fit:
        model = T.Model(st.specs)
        terms = list(model.terms)
        for eff in sorted(EFFECTS, key=lambda x: x.retune_order):
            st, model, terms = eff.retune(self, st, model, terms)
        e = self.eng
        xe, xd, xdd = e.state_arrays(st)
        A = e.columns(terms, xe, xd, xdd)
        res, theta, pred = e.cv(A)
        return self.make_fit(st, model, theta, res, pred)

    def implausible(self, model, theta, st) -> list:
        """Parameters outside their bounds, judged only where the data excite them.

        A parameter whose share of the force (|θ_j|·RMS of its column on the
        contact samples) is under the noise floor is not measured by this
        record: its sign flips with any model error (a mass under slow presses,
        m·ẍ ≈ 0.01 N), so it neither blocks an effect nor calls a model
        implausible. Non-finite values are always implausible.
        """
        bad = model.implausible(theta)
        if not bad:
            return bad
        e = self.eng
        xe, xd, xdd = e.state_arrays(st, where=e.sub)
        A = e.columns(list(model.terms), xe, xd, xdd)
        contrib = np.abs(np.asarray(theta, float)) * np.sqrt(np.mean(A * A, axis=0))
        names = list(model.param_names)
        noise = self.prep.noise_floor_N
        return [p for p in bad if not math.isfinite(contrib[names.index(p)]) or contrib[names.index(p)] >= noise]

    def make_fit(self, st, model, theta, res, pred):
        e = self.eng
        pr = e.phase_rms(res)
        if self.prep.free_mask.any():
            pr = {"free_motion": rms_of(self.prep.f[self.prep.free_mask]), **pr}
        units = model.units()
        if st.force_delay_s:
            units["force_delay_s"] = "s"
        if np.any(np.asarray(st.contact_shift_m) != 0):
            units["contact_shift_m"] = "m"
        rms = rms_of(res)
        return Fit(
            state=st, param_names=list(model.param_names), theta=np.asarray(theta, float), units=units,
            equation=model.equation(theta), rms_error_N=rms, fit_rms_error_N=rms_of(e.y - pred),
            nrmse=rms / e.frange if e.frange > 0 else float("nan"), implausible=self.implausible(model, theta, st),
            residual=res, predicted=pred, phase_rms=pr,
        )

    # candidates ------------------------------------------------------------
    # candidates ------------------------------------------------------------
    def candidates(self, st: ModelState, current: Fit, library: Sequence[str], only: str | None = None):
        """Evaluate candidates against the current fit; ``only``: one effect spec (for --add).

        Kept per (state, current fit, what is evaluated): a new list of the same candidates on a repeat.
        """
        plans = self._plans(st, library, only)
        key = (state_key(st), fit_key(current), only is None,
               tuple((eff.kind, repr(p)) for eff, p in plans.items()))
        if key not in self._sweeps:
            self._sweeps[key] = self._candidates(st, current, plans, only)
        return list(self._sweeps[key])

    def _plans(self, st, library, only):
        plans: dict = {}
        if only is not None:
            eff = effect_for_spec(only)
            plans[eff] = [eff.plan_add(self, st, only)]
        else:
            have = set(T.parse_spec(s).name for s in st.specs)
            for name in library:
                if name in have or ("(" in name and T.parse_spec(name).name in have):
                    continue
                eff = effect_for_name(name)
                plan = eff.plan_library(self, st, name)
                if plan is None:
                    continue
                plans.setdefault(eff, []).append(plan)
        return plans

    def _candidates(self, st, current, plans, only):
        out: list[Candidate] = []
        model_terms = list(T.Model(st.specs).terms)
        own = {}
        for eff in EFFECTS:
            if eff in plans:
                own[eff] = self._evaluate(eff, st, current, model_terms, plans[eff])
                out += own[eff]
        if only is None:
            for eff in EFFECTS:
                if eff in own:
                    eff.follow_up(self, st, model_terms, own[eff], out)
            out = [self.reshaped(st, current, c) if c.kind == "term" else c for c in out]
        return out

    def _evaluate(self, eff, st, current, model_terms, plans) -> list:
        """``eff.evaluate``, each candidate evaluated once per (state, current fit) and handed out as a copy (a
        sweep's look-ahead and reshaping write to its own). Plans that ``eff`` evaluates one by one
        (``plan_items``) are kept one by one: another sweep of the same model needs only those it lacks."""
        base = (state_key(st), fit_key(current), eff.kind)
        items = eff.plan_items(plans)
        if items is None:
            key = base + (repr(plans),)
            if key not in self._evaluated:
                self._evaluated[key] = eff.evaluate(self, st, current, model_terms, plans)
            return [copy.copy(c) for c in self._evaluated[key]]
        keys = [base + (repr(p),) for p in items]
        todo = [p for p, k in zip(items, keys) if k not in self._evaluated]
        if todo:
            for k, c in zip([base + (repr(p),) for p in todo], eff.evaluate(self, st, current, model_terms, todo),
                            strict=True):
                self._evaluated[k] = c
        return [copy.copy(self._evaluated[k]) for k in keys]

    # what each fitted shape parameter of the model trades with: hunt_crossley's n with the depth laws,
    # a friction's smoothing and decay speeds with the speed laws
    SHAPE_TRADES = {"hunt_crossley": "x", "coulomb": "v", "stribeck": "v"}

    def reshaped(self, st: ModelState, current: Fit, c: Candidate, refit: Fit | None = None) -> Candidate:
        """A linear candidate judged with the model's fitted shape parameters searched again.

        A shape parameter fitted before the candidate was in the model has
        absorbed what it could of it: hunt_crossley's n bends the contact law
        towards a missing cubic spring (n 1.67 alone, 1.47 with the cubic
        term), a friction's smoothing speed towards a missing quadratic damping.
        With that shape frozen, the candidate is judged against a model that
        already stands in for it and looks useless; the model it would give,
        refitted (every free shape searched again, as :meth:`fit` does for the
        current model), is what the set selection would keep. So a candidate
        whose columns vary with what a free shape parameter trades with (depth
        for n, speed for v_s) is also evaluated refitted, and the refitted
        candidate is kept where its held-out error is lower (the current
        model's residual comes from :meth:`fit` too: both searched alike).
        ``refit``: ``self.fit(c.state)`` when the caller has it already (``--add``).
        The two-step look-ahead (``with_contact``) stays with the candidate.
        """
        dep = effect_for_name(c.effect).dependence(self, c)
        names = set(T.parse_spec(x).name for x in st.specs)
        if not any(k in st.free and k in names and v in dep for k, v in self.SHAPE_TRADES.items()):
            return c
        f = self.fit(c.state) if refit is None else refit
        if not f.rms_error_N < c.rms_error_N:
            return c
        terms = [T.parse_spec(x) for x in f.state.specs]
        hc = [t for t in terms if t.name == "hunt_crossley"]
        if hc and soft_contact(t.name for t in terms) and hc[0].args["n"] <= HC_N_RANGE[0] + 0.05:
            # n driven to 1 with no linear spring: a linear spring with each contact's position refitted (geometry,
            # not a soft contact: hunt_crossley's own candidate is implausible there too), not a better shape
            return c
        model = T.Model(f.state.specs)
        term = T.parse_spec(c.spec)
        moved = [x for x in f.state.specs if x not in c.state.specs]
        notes = list(c.notes) + ([f"the model's shape parameters searched again with {c.effect} in: "
                                  + ", ".join(moved)] if moved else [])
        new = self.finish(current, c.effect, c.spec, c.kind, c.variant, c.replaces, f.residual, f.theta,
                          f.predicted, model, f.state, {}, {}, term.params, term.n_params, notes)
        new.with_contact = c.with_contact
        return new

    def contact_search(self, terms, st):
        """One rest position X for all episodes (x_e = x − X), per fold and for all data."""
        e = self.eng
        xc = np.array([ep.contact_position_m for ep in self.prep.episodes])
        base = as_episode_array(st.contact_shift_m, len(xc)) if isinstance(st.contact_shift_m, np.ndarray) \
            else np.full(len(xc), float(st.contact_shift_m))
        sub = e.sub

        def shifts(X):
            return base + (xc - X)

        _, xd, xdd = e.state_arrays(st, where=sub)
        A0 = e.columns(terms, *e.state_arrays(st, where=sub, shift=shifts(0.0), rest=True))

        def columns_at(pt):
            xe = e.state_arrays(st, where=sub, shift=shifts(pt[0]), rest=True)[0]   # ẋ, ẍ do not move with X
            return e.columns_at_depth(terms, A0.copy(), xe, xd, xdd)

        span = 0.1 * e.depth_scale
        grid = np.linspace(float(xc.min()) - span, float(xc.max()) + 0.5 * span, 41)
        return grid_search(e, BatchSSE(e, columns_at, e.y[sub], e.sub_slices), [grid]), shifts

    def finish(self, current: Fit, effect, spec, kind, variant, replaces, res, theta, pred, model: T.Model,
                new_state: ModelState, extra_params: dict, extra_units: dict, own_params, n_extra, notes):
        e = self.eng
        rms = rms_of(res)
        z = e.paired_z(current.residual, res)
        r2 = res * res
        c2 = current.residual * current.residual
        folds_better = int(np.sum(np.bincount(e.fold, weights=r2, minlength=e.K)
                                  < np.bincount(e.fold, weights=c2, minlength=e.K)))
        red = 1.0 - rms / current.rms_error_N if current.rms_error_N > 0 else 0.0
        allp = model.by_name(theta)
        units = model.units()
        params = {p: allp[p] for p in own_params}
        params.update(extra_params)
        u = {p: units[p] for p in own_params}
        u.update(extra_units)
        # a parameter already implausible in the current model (a mass flipped by a missing delay, say) is not
        # this candidate's doing: it judges the candidate only by what the candidate makes implausible
        pre = set(current.implausible)
        bad = [p for p in self.implausible(model, theta, new_state) if p not in pre]
        for k, (lo, hi) in (("force_delay_s", DELAY_PLAUSIBLE_S),):
            if k in extra_params and not (lo <= extra_params[k] <= hi):
                bad.append(k)
        # evidence: per phase before/after
        ev = {}
        gains = {}
        cnt = e.phase_count
        sb = np.bincount(e.phase_code, weights=c2, minlength=len(PHASES))
        sa = np.bincount(e.phase_code, weights=r2, minlength=len(PHASES))
        for code, name in enumerate(PHASES):
            if code == FREE or cnt[code] == 0:
                continue
            b, a = sb[code] / cnt[code], sa[code] / cnt[code]
            ev[name] = [math.sqrt(b), math.sqrt(a)]
            gains[name] = (b - a) * cnt[code]
        tot = sum(max(g, 0.0) for g in gains.values())
        if tot > 0 and red > 0:
            top = max(gains, key=gains.get)
            share = gains[top] / tot
            bb, aa = ev[top]
            etext = (f"most of the gain ({share:.0%}) is in {PHASE_LABELS[top]}, where the error falls "
                     f"{bb:.3g} → {aa:.3g} N")
        else:
            etext = "no phase gains"
        contribution = pred - current.predicted
        return Candidate(
            effect=effect, spec=spec, kind=kind, variant=variant, replaces=list(replaces), rms_error_N=rms,
            reduction=red, z=z, significant=bool(red > 0 and folds_better >= max(2, e.K - 1)), parameters=params, units=u, plausible=not bad,
            implausible=bad, n_extra=n_extra, evidence=ev, evidence_text=etext, notes=notes, state=new_state,
            residual=res, contribution=contribution, theta=np.asarray(theta, float), all_parameters=allp,
            equation=model.equation(theta),
        )

    def fit_sub(self, terms, xe, xd, xdd, y):
        """All-data least squares on (decimated) arrays; unscaled θ."""
        A = self.eng.columns(terms, xe, xd, xdd)
        return self.eng.solve(A.T @ A, A.T @ y)

    HC_ROUNDS = 4   # most alternations of hunt_crossley's n and the contact points (see hc_search)
    HC_REST_ROUNDS = 6   # most re-centred local grids of hunt_crossley's n and one rest position (hc_rest_search)

    def episode_shifts(self, terms, st, n_rounds=3):
        """Contact point of each episode refined against the whole loading curve (soft contacts).

        For a power-law contact the force stays under the noise for the first
        tenths of a millimetre, so the force step (the paper's contact detector)
        comes late by an amount that differs from episode to episode. With the
        model's parameters fixed, each episode's shift δ_i (x_e → x_e + δ_i)
        is found by a grid over ±5 % of the typical depth with parabolic
        refinement, then the parameters are refitted; three rounds. On the
        decimated contact samples, starting from the force-step contact points
        (shifts are nuisance parameters of *this* model: an earlier model's are
        discarded). Returns the per-episode shift array.
        """
        e = self.eng
        sub = e.sub
        n_ep = len(self.prep.episodes)
        ep = e.ep_of[sub]
        y = e.y[sub]
        cnt = np.bincount(ep, minlength=n_ep)
        shift = np.zeros(n_ep)   # from the force-step contact points, whatever an earlier model made of them
        half = 0.05 * e.depth_scale
        for r in range(n_rounds):
            st_r = ModelState(st.specs, shift, st.force_delay_s, st.free)
            xe, xd, xdd = e.state_arrays(st_r, where=sub)
            theta = self.fit_sub(terms, xe, xd, xdd, y)
            grid = np.linspace(-half, half, 25)
            A = e.columns(terms, xe, xd, xdd)

            def sse_at(j, rows=slice(None)):   # each episode's SSE at grid index j[i] of episode i (on rows)
                At = A if isinstance(rows, slice) else A[rows]
                pred = e.columns_at_depth(terms, At, xe[rows] + grid[j][ep[rows]], xd[rows], xdd[rows]) @ theta
                return np.bincount(ep[rows], weights=(y[rows] - pred) ** 2, minlength=n_ep)

            by_rows = not any(t.context for t in terms)   # a context term's columns need every sample
            sse = self.episode_grid(sse_at, len(grid), cnt >= 10, ep if by_rows else None)
            jb = np.argmin(sse, axis=0)
            h = grid[1] - grid[0]
            inner = (jb > 0) & (jb < len(grid) - 1)
            ii = np.clip(jb, 1, len(grid) - 2)
            cols = np.arange(n_ep)
            y0, y1, y2 = sse[ii - 1, cols], sse[ii, cols], sse[ii + 1, cols]
            den = y0 - 2 * y1 + y2
            off = np.where(inner & (den > 0), 0.5 * (y0 - y2) / np.where(den > 0, den, 1.0), 0.0)
            delta = grid[jb] + np.clip(off, -1, 1) * h * inner
            delta[cnt < 10] = 0.0
            shift = shift + delta
            half = max(2.5 * h, 1e-9)
        return shift

    @staticmethod
    def episode_grid(sse_at, n, care, ep=None, stride=COARSE_STRIDE):
        """Per-episode SSEs (n, n_ep) over a grid of n offsets, as far as each episode's argmin and its two
        neighbours need (the other entries +inf; 0 for an episode not in ``care``, whose argmin is not used):
        :func:`~common.diagnosis.engine.coarse_argmin` for every episode at once. ``sse_at(j, rows)``: every
        episode's SSE at grid index j[i] of episode i, on the samples ``rows`` (``ep``: each sample's episode;
        None: all samples always). An episode whose coarse curve has one local minimum (inside or at an end)
        gets the points between its coarse neighbours (its one neighbour at an end; one pass per offset); the
        others the whole grid (on their samples)."""
        n_ep = len(care)
        ci = np.unique(np.r_[np.arange(0, n, stride), n - 1])
        sse = np.zeros((n, n_ep))
        done = np.zeros((n, n_ep), bool)
        for j in ci:
            sse[j] = sse_at(np.full(n_ep, j))
        done[ci] = True
        if not care.any():   # no argmin is used
            return sse
        cv = sse[ci]
        ic = np.argmin(cv, axis=0)
        inner = cv[1:-1]
        local = np.sum((inner < cv[:-2]) & (inner <= cv[2:]), axis=0) + (cv[0] < cv[1]) + (cv[-1] < cv[-2])
        flat = ~(cv.max(0) - cv.min(0) > 1e-12 * np.abs(cv.max(0)))
        good = care & (local == 1) & ~flat & np.all(np.isfinite(cv), axis=0) & (len(ci) >= 3)
        lo = np.where(good & (ic > 0), ci[np.clip(ic - 1, 0, len(ci) - 1)], -1)
        hi = np.where(good, np.where(ic < len(ci) - 1, ci[np.clip(ic + 1, 0, len(ci) - 1)], n), 0)
        cols = np.arange(n_ep)
        for r in range(1, int(np.max(hi - lo, initial=0))):
            j = np.minimum(lo + r, n - 1)
            new = good & (j < hi) & ~done[j, cols]
            if new.any():
                v = sse_at(j)
                sse[j[new], cols[new]] = v[new]
                done[j[new], cols[new]] = True
        good &= np.all(np.isfinite(np.where(done, sse, 0.0)), axis=0)
        rest = care & ~good
        if rest.any():
            rows = slice(None) if ep is None or rest.all() else np.flatnonzero(rest[ep])
            for j in np.flatnonzero(~done[:, rest].all(axis=1)):
                v = sse_at(np.full(n_ep, j), rows)
                sse[j, rest] = v[rest]
                done[j, rest] = True
        sse[~done] = np.inf
        sse[:, ~care] = np.where(done[:, ~care], sse[:, ~care], 0.0)
        return sse

    @staticmethod
    def hc(n):
        return T.parse_spec(f"hunt_crossley(n={round(float(n), 3):g})")

    def hc_search(self, kept, st, fixed_n, refine_shifts):
        """Exponent n of hunt_crossley added to ``kept`` (per fold and for all data), and the state.

        Grid over n in [1, 3] (0.1, then a fine grid and parabolic refinement)
        on the training folds of the decimated contact samples. For a soft
        contact model (no linear spring left) each episode's contact point is
        then refined at the best n and n searched again around it, in turn
        until n moves less than 0.02 (at most ``HC_ROUNDS`` rounds): one round
        left n where the contact points of the first n put it (n 1.78 on a
        record made with n 1.94, 3.8× the error of the true n).
        """
        e = self.eng
        sub = e.sub

        def search(state, grid):
            if len(grid) == 1:
                return [(float(grid[0]),)] * (e.K + 1)
            xe, xd, xdd = e.state_arrays(state, where=sub)
            A0 = e.columns(kept, xe, xd, xdd)   # the kept terms do not depend on n

            def columns_at(pt):
                return e.columns([self.hc(pt[0])], xe, xd, xdd)

            return grid_search(e, BatchSSE(e, columns_at, e.y[sub], e.sub_slices, fixed=A0), [grid])

        grid = np.array([float(fixed_n)]) if fixed_n is not None else np.round(
            np.arange(HC_N_RANGE[0], HC_N_RANGE[1] + 1e-9, 0.1), 3)
        if refine_shifts:   # contact points are re-estimated for this model: start from the force steps
            st = ModelState(st.specs, 0.0, st.force_delay_s, st.free, None)
        pts = search(st, grid)
        st_v = st
        if refine_shifts and len(self.prep.episodes) and not self.prep.contact_position_given:
            # n and the contact points trade with each other (a later contact point is a softer start, a larger
            # n): alternated until n settles, each round's contact points refined from the force steps at the last
            # round's n (from the last round's points instead, the seed-2 benchmark lost two singles and an
            # outside-library record)
            for _round in range(self.HC_ROUNDS):
                n0 = pts[-1][0]
                shifts = self.episode_shifts(kept + [self.hc(n0)], st)
                st_v = ModelState(st.specs, shifts, st.force_delay_s, st.free, None)
                if fixed_n is None:
                    pts = search(st_v, np.round(np.arange(max(HC_N_RANGE[0], n0 - 0.3),
                                                          min(HC_N_RANGE[1], n0 + 0.3) + 1e-9, 0.05), 4))
                if fixed_n is not None or abs(pts[-1][0] - n0) < 0.02:
                    break
        return pts, st_v

    def hc_rest_search(self, kept, st, fixed_n, around=None):
        """hunt_crossley's n and one rest position X for all contacts, searched together (per fold and all data).

        A power-law force rises from zero slope, so its force steps come late and
        n and the contact points trade with each other: refined one after the
        other they settle where the force steps put them (n 1.60 and 0.2–0.7 mm
        per contact on a record made with n 1.69 against a fixed object, where
        the joint optimum is n 1.70 and X 0.01 mm from the true rest). One rest
        position has a single unknown, so the two are searched on one grid: n in
        steps of 0.2 over its range and X at 31 points from two contact-search
        spans (0.1 of the deflection's scale each) before the first force step
        to half a span after the last, then local grids (n ± 0.1, X ± 0.02 of the
        deflection's scale, each with :func:`grid_search`'s finer grid) centred
        again on the last point until it is inside its window and stops moving:
        the valley of (n, X) runs diagonally, and one refinement of the coarse
        point stopped two X cells short of it. ``around`` = (n, X) of an earlier
        search: the local grids only, from there (a refit after the model
        changed). A fixed n is kept exactly. Returns (points, shifts): points[k]
        = (n, X) for fold k's training samples and, last, all data; shifts(X)
        the per-episode shifts that put the contacts at X.
        """
        e = self.eng
        sub = e.sub
        xc = np.array([ep.contact_position_m for ep in self.prep.episodes])
        st0 = ModelState(st.specs, 0.0, st.force_delay_s, st.free, None)

        def shifts(X):
            return xc - X

        xe0, xd, xdd = e.state_arrays(st0, where=sub, shift=shifts(0.0), rest=True)
        built: dict = {}

        def columns_at(pt):   # a fixed n is the only n of the grids
            n, X = float(pt[0]), float(pt[1])
            terms = list(kept) + [self.hc(round(n, 4))]
            xe = xe0 - X
            if n not in built:
                built[n] = e.columns(terms, xe, xd, xdd)
                return built[n].copy()
            return e.columns_at_depth(terms, built[n].copy(), xe, xd, xdd)

        batch = BatchSSE(e, columns_at, e.y[sub], e.sub_slices)
        lo, hi = HC_N_RANGE
        span = 0.1 * e.depth_scale
        if around is None:
            n_grid = (np.array([float(fixed_n)]) if fixed_n is not None
                      else np.round(np.arange(lo, hi + 1e-9, 0.2), 3))
            x_grid = np.linspace(float(xc.min()) - 2.0 * span, float(xc.max()) + 0.5 * span, 31)
            pts = grid_search(e, batch, [n_grid, x_grid])
            n0, X0 = pts[-1]
        else:
            n0, X0 = float(around[0]), float(around[1])
        half_x = 0.2 * span
        for _round in range(self.HC_REST_ROUNDS):
            n_grid = (np.array([float(fixed_n)]) if fixed_n is not None
                      else np.round(np.arange(max(lo, n0 - 0.1), min(hi, n0 + 0.1) + 1e-9, 0.025), 4))
            x_grid = np.linspace(X0 - half_x, X0 + half_x, 9)
            pts = grid_search(e, batch, [n_grid, x_grid])
            n1, X1 = pts[-1]
            inside = (x_grid[0] < X1 < x_grid[-1]
                      and (len(n_grid) == 1 or n_grid[0] < n1 < n_grid[-1] or n1 <= lo or n1 >= hi))
            settled = abs(n1 - n0) < 0.01 and abs(X1 - X0) < 0.1 * half_x
            n0, X0 = n1, X1
            if inside and settled:
                break
        if fixed_n is not None:
            pts = [(float(fixed_n), float(p[1])) for p in pts]
        return [(float(np.clip(p[0], 0.5, 4.0)), float(p[1])) for p in pts], shifts

    def cv_per_fold(self, terms_of_fold, st, delays=None, shifts=None, rest=None):
        """Held-out residuals where fold k uses ``terms_of_fold(k)`` (delay ``delays[k]``, shift ``shifts[k]``).

        One column build and one set of per-fold Gram matrices per distinct
        (terms, delay, shift), so folds that chose the same nonlinear parameters share them.
        ``rest``: the shifts put the contacts at one rest position (see :meth:`Engine.state_arrays`).
        """
        e = self.eng
        res = np.empty(e.n)
        states = {}
        built = {}
        for k, sl in enumerate(e.slices):
            d = None if delays is None else float(delays[k])
            sk = None if shifts is None else k
            if shifts is not None:
                for j in range(k):
                    if np.array_equal(shifts[j], shifts[k]):
                        sk = j
                        break
            terms = terms_of_fold(k)
            key = (tuple(t.spec for t in terms), d, sk)
            if key not in built:
                if (d, sk) not in states:
                    states[(d, sk)] = e.state_arrays(st, delay=d, shift=None if sk is None else shifts[sk],
                                                     rest=rest)
                xe, xd, xdd = states[(d, sk)]
                A = e.columns(terms, xe, xd, xdd)
                built[key] = (A,) + e.grams(A, e.y, e.slices)[:2]
            A, G, b = built[key]
            th = e.solve(G.sum(0) - G[k], b.sum(0) - b[k])
            res[sl] = e.y[sl] - A[sl] @ th
        return res

    def fit_all(self, terms, st):
        e = self.eng
        xe, xd, xdd = e.state_arrays(st)
        A = e.columns(terms, xe, xd, xdd)
        th = e.solve(A.T @ A, A.T @ e.y)
        return th, A @ th

    def delay_search(self, terms, st, fixed_d=None):
        """Sensor delay d (absolute, s) per fold and for all data: grid over [−20, 100] ms, refined."""
        e = self.eng
        if fixed_d is not None:
            return [(float(fixed_d),)] * (e.K + 1)
        sub = e.sub

        def columns_at(pt):
            xe, xd, xdd = e.state_arrays(st, where=sub, delay=pt[0])
            return e.columns(terms, xe, xd, xdd)

        step = max(self.prep.dt_s, 0.002)
        grid = np.arange(DELAY_RANGE_S[0], DELAY_RANGE_S[1] + 1e-12, step)
        return grid_search(e, BatchSSE(e, columns_at, e.y[sub], e.sub_slices), [grid])
