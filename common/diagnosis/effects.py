"""The candidate library: every effect the search can add, behind one protocol.

An effect object answers four questions, so the search itself names no effect:

* ``claims_name(name)`` / ``claims_spec(spec)``: is this library name, or this
  ``--add`` spec, mine?
* ``plan_library(search, st, name)`` / ``plan_add(search, st, spec)``: what to
  evaluate for it against the model state ``st`` (``None``: not offered;
  ``plan_add`` raises ``ValueError`` with a one-line reason);
* ``evaluate(search, st, current, model_terms, plans)``: the candidates
  (:class:`~common.diagnosis.records.Candidate`), their held-out errors true
  held-out errors (nonlinear parameters chosen on the training folds);
* ``retune(search, st, model, terms)``: when a model that contains the effect
  is refitted, its free nonlinear parameter searched again.

The library: :class:`Terms` (every linear term of :mod:`common.terms`, user
terms included, in one pass), :class:`HuntCrossley` (exponent n searched; also
tried replacing stiffness+damping), :class:`ForceDelay` (sensor lag d) and
:class:`ContactPosition` (one rest position for all episodes).
"""

from __future__ import annotations

import math
import re
from typing import Sequence

import numpy as np

from common import terms as T

from .engine import BatchSSE, as_episode_array, grid_search, rms_of, soft_contact
from .records import HC_N_RANGE, Candidate, ModelState

__all__ = ["EFFECTS", "Effect", "Terms", "Shaped", "HuntCrossley", "ForceDelay", "ContactPosition", "effect_for_name",
           "effect_for_spec", "special_effects", "split_specs", "parse_delay", "state_from_specs"]


# ---------------------------------------------------------------------------
# spec lists


SENSOR_LAG_SAMPLES = 2   # a force_delay shorter than this many samples is the sensor's own filter lag ...
SENSOR_LAG_MAX_S = 2e-3  # ... and than this: a decimated record (an MCAP's 100 Hz state) keeps its 3-20 ms delays


def is_sensor_lag(d_s: float, dt_s: float) -> bool:
    """Whether a force lag of ``d_s`` on samples ``dt_s`` apart is the sensor's own filter lag (not an effect)."""
    return 0.0 <= d_s < min(SENSOR_LAG_SAMPLES * dt_s, SENSOR_LAG_MAX_S)


def special_effects() -> list[str]:
    """Candidates that are not linear terms: a sensor lag, and one rest position for all episodes."""
    return ["force_delay", "contact_position"]


_DELAY_RE = re.compile(r"^\s*force_delay\s*(?:\(\s*(?:d\s*=\s*([^)]*))?\s*\))?\s*$")


def split_specs(text: str) -> list[str]:
    """Split a comma-separated spec list at top level: "a,b(x=1, y=2),c" -> 3 specs."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        if ch == "," and depth == 0:
            if cur.strip():
                out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        out.append(cur.strip())
    return out


def parse_delay(spec: str):
    """None if not a force_delay spec; else (fixed d or None)."""
    m = _DELAY_RE.match(spec)
    if not m:
        return None
    if m.group(1) is None:
        return ("free", None)
    try:
        return ("fixed", float(m.group(1)))
    except ValueError:
        raise ValueError(f"bad spec {spec!r}: d must be a number of seconds") from None


def state_from_specs(specs: Sequence[str]) -> ModelState:
    st = ModelState(specs=[])
    for s in specs:
        d = parse_delay(s)
        if d is not None:
            if d[1] is None:
                raise ValueError("force_delay in --model needs a value, e.g. force_delay(d=0.01)")
            st.force_delay_s = d[1]
            continue
        term = T.parse_spec(s)
        st.specs.append(term.spec)
    T.Model(st.specs)  # validates (repeats, empty)
    return st


# ---------------------------------------------------------------------------
# the protocol


def dependence(term, x0, v0, a0) -> set:
    if term.context:   # a memory effect: depends on the history, say so
        return {"x", "v", "a"}
    base = term.columns(np.array([x0]), np.array([v0]), np.array([a0]))
    dep = set()
    for name, args in (("x", (2.3 * x0, v0, a0)), ("v", (x0, -1.7 * v0, a0)), ("a", (x0, v0, -1.9 * a0 - 1.0))):
        c = term.columns(np.array([args[0]]), np.array([args[1]]), np.array([args[2]]))
        if not np.allclose(c, base, rtol=1e-6, atol=1e-12):
            dep.add(name)
    return dep


class Effect:
    """One kind of candidate effect (see the module docstring)."""

    kind = ""
    retune_order = 0     # order of re-tuning when a model is refitted (its free parameters interact)

    def claims_name(self, name: str) -> bool:
        raise NotImplementedError

    def claims_spec(self, spec: str) -> bool:
        return self.claims_name(spec.strip())

    def plan_library(self, s, st: ModelState, name: str):
        return None

    def plan_add(self, s, st: ModelState, spec: str):
        raise NotImplementedError

    def evaluate(self, s, st, current, model_terms, plans) -> list:
        raise NotImplementedError

    def plan_items(self, plans) -> list | None:
        """The plans whose candidates ``evaluate`` makes one each, independently of the others (its result is
        their candidates in this order), or None where the plans make their candidates together."""
        return None

    def follow_up(self, s, st, model_terms, own: list, out: list) -> None:
        """After every effect of a library sweep was evaluated (``out``): optional look-ahead."""

    def retune(self, s, st: ModelState, model, terms):
        return st, model, terms

    def without(self, st: ModelState, name: str):
        """``st`` with this effect taken out again (None: cannot be)."""
        specs = [x for x in st.specs if T.parse_spec(x).name != name]
        if len(specs) == len(st.specs) or not specs:
            return None
        return ModelState(specs, st.contact_shift_m, st.force_delay_s, st.free, st.rest_position_m)

    def dependence(self, s, cand: Candidate) -> set:
        return dependence(T.parse_spec(cand.spec), s.x0, s.v0, s.a0)


class Terms(Effect):
    """Every linear term in one pass: per-fold Gram blocks [model | candidate], no big copies."""

    kind = "term"

    def claims_name(self, name):
        return name not in ("hunt_crossley", "force_delay", "contact_position") and name not in Shaped.GRIDS

    def claims_spec(self, spec):
        return (spec.strip() != "contact_position" and parse_delay(spec) is None
                and T.parse_spec(spec).name != "hunt_crossley")

    def plan_library(self, s, st, name):
        return name

    def plan_add(self, s, st, spec):
        term = T.parse_spec(spec)
        if term.name in set(T.parse_spec(x).name for x in st.specs):
            raise ValueError(f"{term.name} is already in the model")
        return term.spec

    def plan_items(self, plans):
        return list(plans)

    def evaluate(self, s, st, current, model_terms, plans):
        s.progress("linear candidates", None)
        e = s.eng
        xe, xd, xdd = e.state_arrays(st)
        Ab = e.columns(model_terms, xe, xd, xdd)
        p0 = Ab.shape[1]
        Gbb = np.stack([Ab[sl].T @ Ab[sl] for sl in e.slices])
        bb = np.stack([Ab[sl].T @ e.y[sl] for sl in e.slices])
        out = []
        for spec in plans:
            term = T.parse_spec(spec)
            C = np.ascontiguousarray(e.columns([term], xe, xd, xdd))
            q = p0 + C.shape[1]
            G = np.empty((e.K, q, q))
            b = np.empty((e.K, q))
            for k, sl in enumerate(e.slices):
                Cs = C[sl]
                G[k, :p0, :p0] = Gbb[k]
                G[k, :p0, p0:] = Ab[sl].T @ Cs
                G[k, p0:, :p0] = G[k, :p0, p0:].T
                G[k, p0:, p0:] = Cs.T @ Cs
                b[k, :p0] = bb[k]
                b[k, p0:] = Cs.T @ e.y[sl]
            Gt, bt = G.sum(0), b.sum(0)
            res = np.empty(e.n)
            for k, sl in enumerate(e.slices):
                th = e.solve(Gt - G[k], bt - b[k])
                res[sl] = e.y[sl] - Ab[sl] @ th[:p0] - C[sl] @ th[p0:]
            theta = e.solve(Gt, bt)
            pred = Ab @ theta[:p0] + C @ theta[p0:]
            model = T.Model(model_terms + [term])
            ns = ModelState(specs=st.specs + [term.spec], contact_shift_m=st.contact_shift_m,
                            force_delay_s=st.force_delay_s, free=st.free, rest_position_m=st.rest_position_m)
            out.append(s.finish(current, term.name, term.spec, self.kind, "added", [], res, theta, pred, model,
                                ns, {}, {}, term.params, term.n_params, []))
        return out


class Shaped(Effect):
    """A friction term whose shape parameters are fitted too: coulomb's v_s, stribeck's v_s and v_c.

    The smoothing speed of tanh(ẋ/v_s) decides how the friction force
    reverses; a fixed v_s that is off makes the rest of the model absorb the
    difference (the damping, mostly). Searched like hunt_crossley's n: a grid
    in log v (coarse, fine, parabolic refinement) on the training folds of the
    decimated contact samples, so the held-out error stays held out; searched
    again whenever the model is refitted. ``--add coulomb(v_s=0.001)`` fixes it.
    """

    kind = "shaped"
    retune_order = 0.5
    GRIDS = {"coulomb": {"v_s": (2.5e-4, 1.6e-2, 7)}, "stribeck": {"v_s": (2e-3, 6.4e-2, 6), "v_c": (2.5e-4, 8e-3, 6)}}
    # a shape whose column is a product of one factor per parameter (as its term computes it): on a 2-D grid
    # each factor once per value, not once per point
    FACTORS = {"stribeck": {"v_s": T.stribeck_decay, "v_c": T.smooth_sign}}

    def claims_name(self, name):
        return name in self.GRIDS

    def claims_spec(self, spec):
        return "(" not in spec and spec.strip() in self.GRIDS

    def plan_library(self, s, st, name):
        return name

    def plan_add(self, s, st, spec):
        if spec.strip() in set(T.parse_spec(x).name for x in st.specs):
            raise ValueError(f"{spec.strip()} is already in the model")
        return spec.strip()

    @staticmethod
    def _term(name, keys, pt):
        return T.parse_spec(f"{name}(" + ", ".join(f"{k}={math.exp(v):.4g}" for k, v in zip(keys, pt)) + ")")

    def search(self, s, name, kept, st):
        """Per-fold and all-data shape points (log values) for ``name`` added to ``kept``."""
        e = s.eng
        keys = list(self.GRIDS[name])
        grids = [np.log(np.geomspace(*self.GRIDS[name][k])) for k in keys]
        xe, xd, xdd = e.state_arrays(st, where=e.sub)

        A0 = e.columns(kept, xe, xd, xdd)   # the kept terms do not depend on the shape

        factors = self.FACTORS.get(name)
        kept_factors: dict = {}

        def columns_at(pt):
            term = self._term(name, keys, pt)
            if factors is None:
                return e.columns([term], xe, xd, xdd)
            col = None
            for k in keys:
                v = term.args[k]
                if (k, v) not in kept_factors:
                    kept_factors[(k, v)] = factors[k](xd, v)
                col = kept_factors[(k, v)] if col is None else col * kept_factors[(k, v)]
            return col[:, None]

        return keys, grid_search(e, BatchSSE(e, columns_at, e.y[e.sub], e.sub_slices, fixed=A0), grids)

    def plan_items(self, plans):
        return list(dict.fromkeys(plans))

    def evaluate(self, s, st, current, model_terms, plans):
        out = []
        for name in dict.fromkeys(plans):
            s.progress(f"{name}: search over its shape ({', '.join(self.GRIDS[name])})", None)
            keys, pts = self.search(s, name, model_terms, st)
            terms_k = [model_terms + [self._term(name, keys, p)] for p in pts]
            res = s.cv_per_fold(lambda k: terms_k[k], st)
            term = terms_k[-1][-1]
            model = T.Model(model_terms + [term])
            theta, pred = s.fit_all(model.terms, st)
            free = tuple(sorted(set(st.free) | {name}))
            ns = ModelState(specs=st.specs + [term.spec], contact_shift_m=st.contact_shift_m,
                            force_delay_s=st.force_delay_s, free=free, rest_position_m=st.rest_position_m)
            extra = {k: float(math.exp(v)) for k, v in zip(keys, pts[-1])}
            notes = [", ".join(f"{k} = {v * 1e3:.3g} mm/s" for k, v in extra.items()) + " fitted (shape of the "
                     "friction's reversal)"]
            out.append(s.finish(current, name, term.spec, self.kind, "added", [], res, theta, pred, model, ns,
                                extra, {k: "m/s" for k in keys}, term.params, term.n_params + len(keys), notes))
        return out

    def retune(self, s, st, model, terms):
        names = [t.name for t in terms]
        for name in self.GRIDS:
            if name in st.free and name in names:
                i = names.index(name)
                kept = terms[:i] + terms[i + 1:]
                keys, pts = self.search(s, name, kept, st)
                new = self._term(name, keys, pts[-1])
                terms = terms[:i] + [new] + terms[i + 1:]
                st = ModelState([t.spec for t in terms], st.contact_shift_m, st.force_delay_s, st.free,
                                st.rest_position_m)
        model = T.Model([t.spec for t in terms])
        return st, model, list(model.terms)


class HuntCrossley(Effect):
    """Hunt–Crossley contact, exponent n searched; added to the model and replacing stiffness+damping."""

    kind = "hunt_crossley"
    retune_order = 0

    def claims_name(self, name):
        return name == "hunt_crossley"

    def claims_spec(self, spec):
        return (spec.strip() != "contact_position" and parse_delay(spec) is None
                and T.parse_spec(spec).name == "hunt_crossley")

    def plan_library(self, s, st, name):
        return ("free", None)

    def plan_add(self, s, st, spec):
        term = T.parse_spec(spec)
        if term.name in set(T.parse_spec(x).name for x in st.specs):
            raise ValueError(f"{term.name} is already in the model")
        fixed_n = term.args.get("n") if re.search(r"\(\s*n\s*=", spec) else None
        return ("fixed", fixed_n) if fixed_n is not None else ("free", None)

    def evaluate(self, s, st, current, model_terms, plans):
        s.progress("hunt_crossley: search over n and contact point", None)
        return [self._one(s, st, current, model_terms, plans[-1])]

    def _one(self, s, st, current, model_terms, how):
        others = list(model_terms)
        rep_names = [t.name for t in others if t.name in ("stiffness", "damping")]
        variants = [("added", others, [])]
        if rep_names:
            variants.append((f"replaces {' and '.join(rep_names)}", [t for t in others if t.name not in rep_names],
                             rep_names))
        n_ep = len(s.prep.episodes)
        fixed = how[0] == "fixed"
        results = []
        rest = st.rest_position_m is not None   # one rest position chosen: it stays (searched with n if free)
        for vname, kept, reps in variants:
            soft_law = soft_contact([t.name for t in kept] + ["hunt_crossley"])
            soft = soft_law and not rest   # contact points refined per episode
            if rest and "contact_position" in st.free and soft_law:
                # the rest position was fitted to another model (a linear spring's): searched again with n
                pts, st_v, res = _rest_and_n(s, kept, st, how[1] if fixed else None)
            else:
                pts, st_v = s.hc_search(kept, st, how[1] if fixed else None, refine_shifts=soft)
                res = s.cv_per_fold(lambda k: kept + [s.hc(pts[k][0])], st_v)
            n_all = float(np.clip(pts[-1][0], 0.5, 4.0))
            term = s.hc(round(n_all, 3))
            model = T.Model(kept + [term])
            theta, pred = s.fit_all(model.terms, st_v)
            free = set(st.free) | ({"hunt_crossley"} if not fixed else set())
            if soft:
                free.discard("contact_position")
            ns = ModelState(specs=[t.spec for t in kept] + [term.spec], contact_shift_m=st_v.contact_shift_m,
                            force_delay_s=st.force_delay_s, free=tuple(sorted(free)),
                            rest_position_m=None if soft else st_v.rest_position_m)
            extra = {"n": n_all}
            extra_u = {"n": "1"}
            notes = []
            if not fixed and (n_all <= HC_N_RANGE[0] + 1e-6 or n_all >= HC_N_RANGE[1] - 1e-6):
                notes.append(f"n at the end of its search range [{HC_N_RANGE[0]:g}, {HC_N_RANGE[1]:g}]")
            n_extra = 2 + (0 if fixed else 1) - sum(T.parse_spec(r).n_params for r in reps)
            if soft and st_v is not st:   # contact points refined per episode (not one rest position)
                d = as_episode_array(st_v.contact_shift_m, n_ep) - as_episode_array(st.contact_shift_m, n_ep)
                extra["contact_shift_m"] = float(np.median(d)) if n_ep else 0.0
                extra_u["contact_shift_m"] = "m"
                if n_ep:
                    notes.append(f"contact point of each episode refined against the loading curve: moved "
                                 f"{np.min(d) * 1e3:+.3f} to {np.max(d) * 1e3:+.3f} mm (median "
                                 f"{np.median(d) * 1e3:+.3f} mm); a power-law force rises from zero slope, so its "
                                 "force step shows late")
                n_extra += n_ep      # one contact point per episode
            cand = s.finish(current, "hunt_crossley", term.spec, self.kind, vname, reps, res, theta, pred,
                            model, ns, extra, extra_u, term.params, n_extra, notes)
            if soft and not fixed and n_all <= HC_N_RANGE[0] + 0.05:
                # n at 1 with no linear spring left is a linear spring whose contact point is refitted in every
                # episode: contact geometry (or a delay) bought with one parameter per episode, not a soft contact
                cand.plausible = False
                cand.implausible = list(cand.implausible) + ["n"]
                cand.notes.append("n ≈ 1: a linear spring with each contact's position refitted — geometry, not a "
                                  "soft contact")
            results.append(cand)
        # the variant that fits best, among those that keep every parameter plausible where there is one: a spring
        # kept beside the power law can fit better with a negative stiffness and stand in the way of the variant
        # that replaces it (a 5 % margin instead, tried after a review, lost two records whose plausible variant
        # fits to 1.1x the noise: seed 2 #25, seed 5 #12)
        ok = [c for c in results if c.plausible] or results
        best = min(ok, key=lambda c: c.rms_error_N)
        for c in results:
            if c is not best:
                best.other_variant = {"variant": c.variant, "rms_error_N": c.rms_error_N, "reduction": c.reduction,
                                      "parameters": c.parameters}
        return best

    def retune(self, s, st, model, terms):
        """n (when the diagnosis found it) searched again; a soft model's contact points refined again, or its one
        rest position, when free, searched again with n (``Search.hc_rest_search`` from the last point)."""
        names = [t.name for t in terms]
        if "hunt_crossley" not in names:
            return st, model, terms
        i = names.index("hunt_crossley")
        kept = terms[:i] + terms[i + 1:]
        free_n = "hunt_crossley" in st.free
        soft = soft_contact(names)
        if soft and st.rest_position_m is not None:
            # one rest position: with contact_position free, X and n searched together; else n at that X
            if "contact_position" in st.free:
                pts, shifts = s.hc_rest_search(kept, st, None if free_n else terms[i].args["n"],
                                               around=(terms[i].args["n"], st.rest_position_m))
                n_all, X = pts[-1]
                hc = s.hc(round(n_all, 3)) if free_n else terms[i]
                specs = [t.spec for t in terms[:i]] + [hc.spec] + [t.spec for t in terms[i + 1:]]
                st = ModelState(specs, shifts(X), st.force_delay_s, st.free, X)
                model = T.Model(specs)
                return st, model, list(model.terms)
            soft = False
        if not (free_n or soft):
            return st, model, terms
        pts, st2 = s.hc_search(kept, st, None if free_n else terms[i].args["n"], refine_shifts=soft)
        hc = s.hc(round(float(np.clip(pts[-1][0], 0.5, 4.0)), 3))
        specs = [t.spec for t in terms[:i]] + [hc.spec] + [t.spec for t in terms[i + 1:]]
        if soft:   # per-episode contact points replace one rest position
            st = ModelState(specs, st2.contact_shift_m, st.force_delay_s,
                            tuple(f for f in st.free if f != "contact_position"), None)
        else:
            st = ModelState(specs, st.contact_shift_m, st.force_delay_s, st.free, st.rest_position_m)
        model = T.Model(specs)
        return st, model, list(model.terms)


class ForceDelay(Effect):
    """The force sensor lags the position by d: the state is shifted by d (searched) and the model refitted."""

    kind = "force_delay"
    retune_order = 2

    def claims_name(self, name):
        return name == "force_delay"

    def claims_spec(self, spec):
        return spec.strip() != "contact_position" and parse_delay(spec) is not None

    def plan_library(self, s, st, name):
        return None if st.force_delay_s else ("free", None)

    def plan_add(self, s, st, spec):
        d = parse_delay(spec)
        if st.force_delay_s:
            raise ValueError("force_delay is already in the model")
        return ("fixed", d[1]) if d[0] == "fixed" else ("free", None)

    def evaluate(self, s, st, current, model_terms, plans):
        s.progress("force_delay: search over d", None)
        how = plans[-1]
        fixed = how[0] == "fixed"
        pts = s.delay_search(model_terms, st, how[1] if fixed else None)
        delays = [p[0] for p in pts]
        res = s.cv_per_fold(lambda k: model_terms, st, delays)
        d_all = delays[-1]
        free = tuple(sorted(set(st.free) | ({"force_delay"} if not fixed else set())))
        ns = ModelState(specs=list(st.specs), contact_shift_m=st.contact_shift_m, force_delay_s=d_all, free=free,
                        rest_position_m=st.rest_position_m)
        theta, pred = s.fit_all(model_terms, ns)
        model = T.Model(model_terms)
        notes = []
        if d_all < 0:
            notes.append("d < 0: the position lags the force (a delayed encoder?), not the force sensor")
        # a lag within SENSOR_LAG_SAMPLES sample periods is what the force sensor's own anti-alias low-pass gives
        # (a 2nd-order Butterworth with its corner at 0.15 of the sample rate or above lags ≤ 1.5 samples:
        # group delay √2/(2π f_c)); it is part of the sensor, not a delay to add: not recommended. Capped at
        # SENSOR_LAG_MAX_S: on a record decimated below the sensor's rate, 2 samples are no longer the filter's
        own_lag = not fixed and is_sensor_lag(d_all, s.prep.dt_s)
        if own_lag:
            notes.append(f"d = {d_all * 1e3:.2g} ms is within {SENSOR_LAG_SAMPLES} samples: the sensor's own "
                         "low-pass lag, not recommended as an effect")
        spec = f"force_delay(d={d_all:.4g})"
        c = s.finish(current, "force_delay", spec, self.kind, "state shifted by d", [], res, theta, pred,
                     model, ns, {"force_delay_s": d_all}, {"force_delay_s": "s"}, [], 0 if fixed else 1, notes)
        if own_lag:
            c.significant = False
        return [c]

    def retune(self, s, st, model, terms):
        if "force_delay" in st.free:
            d = s.delay_search(terms, st)[-1][0]
            st = ModelState(st.specs, st.contact_shift_m, d, st.free, st.rest_position_m)
        return st, model, terms

    def without(self, st, name):
        if not st.force_delay_s:
            return None
        return ModelState(list(st.specs), st.contact_shift_m, 0.0, tuple(f for f in st.free if f != "force_delay"),
                          st.rest_position_m)

    def dependence(self, s, cand):
        return {"x", "v", "a"}


def _rest_and_n(s, kept, st, fixed_n):
    """hunt_crossley's n (or ``fixed_n``) and one rest position searched together (``Search.hc_rest_search``):
    (points per fold and all data, the state at the all-data rest position, held-out residuals with each fold's
    own n and rest position)."""
    pts, shifts = s.hc_rest_search(kept, st, fixed_n)   # a fixed n comes back in every point
    st0 = ModelState(list(st.specs), 0.0, st.force_delay_s, st.free, None)
    res = s.cv_per_fold(lambda k: kept + [s.hc(round(pts[k][0], 4))], st0, shifts=[shifts(p[1]) for p in pts[:-1]],
                        rest=True)
    X = pts[-1][1]
    return pts, ModelState(list(st.specs), shifts(X), st.force_delay_s, st.free, X), res


class ContactPosition(Effect):
    """One rest position for all episodes (the force step assumes the object is at rest when touched)."""

    kind = "contact_position"
    retune_order = 1

    def claims_name(self, name):
        return name == "contact_position"

    def offered(self, s, st) -> bool:
        p = s.prep
        return len(p.episodes) >= 2 and not p.contact_position_given and st.rest_position_m is None

    def plan_library(self, s, st, name):
        return True if self.offered(s, st) else None

    def plan_add(self, s, st, spec):
        if not self.offered(s, st):
            raise ValueError("contact_position: needs two or more contact episodes and no --contact-position")
        return True

    def evaluate(self, s, st, current, model_terms, plans):
        s.progress("contact_position: search over one rest position", None)
        names = [t.name for t in model_terms]
        if soft_contact(names):
            return [self._soft(s, st, current, model_terms)]
        pts, shifts = s.contact_search(model_terms, st)
        sh = [shifts(p[0]) for p in pts]
        res = s.cv_per_fold(lambda k: model_terms, st, shifts=sh[:-1], rest=True)
        X = pts[-1][0]
        free = tuple(sorted(set(st.free) | {"contact_position"}))
        ns = ModelState(specs=list(st.specs), contact_shift_m=sh[-1], force_delay_s=st.force_delay_s, free=free,
                        rest_position_m=X)
        theta, pred = s.fit_all(model_terms, ns)
        model = T.Model(model_terms)
        xc = np.array([ep.contact_position_m for ep in s.prep.episodes])
        notes = [f"one rest position {X * 1e3:.3f} mm for all episodes; the force steps came at "
                 f"{xc.min() * 1e3:.3f} to {xc.max() * 1e3:.3f} mm (was the object still moving, or stuck, when "
                 "touched? the paper's force-step contact position assumes it is at rest)"]
        return [s.finish(current, "contact_position", "contact_position", self.kind,
                         "one rest position", [], res, theta, pred, model, ns, {"contact_position_m": X},
                         {"contact_position_m": "m"}, [], 1, notes)]

    def _soft(self, s, st, current, model_terms):
        """One rest position for a soft contact model (hunt_crossley, no linear spring): n searched with it, in
        place of the contact point refined per episode (:meth:`Search.hc_rest_search`)."""
        i = [t.name for t in model_terms].index("hunt_crossley")
        kept = model_terms[:i] + model_terms[i + 1:]
        free_n = "hunt_crossley" in st.free
        pts, st_v, res = _rest_and_n(s, kept, st, None if free_n else model_terms[i].args["n"])
        n_all, X = pts[-1]
        hc = s.hc(round(n_all, 3)) if free_n else model_terms[i]
        terms = model_terms[:i] + [hc] + model_terms[i + 1:]
        free = tuple(sorted(set(st.free) | {"contact_position"}))
        ns = ModelState(specs=[t.spec for t in terms], contact_shift_m=st_v.contact_shift_m,
                        force_delay_s=st.force_delay_s, free=free, rest_position_m=X)
        theta, pred = s.fit_all(terms, ns)
        model = T.Model(terms)
        xc = np.array([ep.contact_position_m for ep in s.prep.episodes])
        notes = [f"one rest position {X * 1e3:.3f} mm for all episodes, with hunt_crossley's n {n_all:.3g} searched "
                 f"with it; the force steps came at {xc.min() * 1e3:.3f} to {xc.max() * 1e3:.3f} mm"]
        return s.finish(current, "contact_position", "contact_position", self.kind, "one rest position", [], res,
                        theta, pred, model, ns, {"contact_position_m": X}, {"contact_position_m": "m"}, [], 1, notes)

    def follow_up(self, s, st, model_terms, own, out):
        cp = own[0]
        if cp.significant and cp.reduction >= 0.05:
            # contact geometry and a force effect confound each other: look one step ahead
            s.progress("look-ahead: each term with contact_position", None)
            for c in out:
                if c.kind == "term":
                    c.with_contact = self._with_contact(s, st, model_terms, c)

    @staticmethod
    def _with_contact(s, st, model_terms, c):
        terms = model_terms + [T.parse_spec(c.spec)]
        pts, shifts = s.contact_search(terms, st)
        sh = [shifts(p[0]) for p in pts]
        res = s.cv_per_fold(lambda k: terms, st, shifts=sh[:-1], rest=True)
        st_c = ModelState(st.specs, sh[-1], st.force_delay_s, rest_position_m=float(pts[-1][0]))
        theta, _ = s.fit_all(terms, st_c)
        bad = s.implausible(T.Model(terms), theta, st_c)
        return {"rms_error_N": rms_of(res), "contact_position_m": float(pts[-1][0]), "plausible": not bad}

    def retune(self, s, st, model, terms):
        if ("contact_position" in st.free and st.rest_position_m is not None
                and not soft_contact(t.name for t in terms)):   # a soft model's X is searched with its n
            st0 = ModelState(st.specs, 0.0, st.force_delay_s, st.free, None)
            pts, shifts = s.contact_search(terms, st0)
            st = ModelState(st.specs, shifts(pts[-1][0]), st.force_delay_s, st.free, pts[-1][0])
        return st, model, terms

    def without(self, st, name):
        if st.rest_position_m is None:
            return None
        return ModelState(list(st.specs), 0.0, st.force_delay_s, tuple(f for f in st.free if f != "contact_position"),
                          None)

    def dependence(self, s, cand):
        return set()


# evaluation order (the order candidates are listed in before ranking)
EFFECTS: tuple = (Terms(), Shaped(), HuntCrossley(), ForceDelay(), ContactPosition())


def effect_for_name(name: str) -> Effect:
    for eff in EFFECTS[1:] + EFFECTS[:1]:
        if eff.claims_name(name):
            return eff
    raise ValueError(f"unknown effect {name!r}")


def effect_for_spec(spec: str) -> Effect:
    """The effect an ``--add`` spec belongs to (ValueError for an unknown term)."""
    for eff in (EFFECTS[4], EFFECTS[3], EFFECTS[1], EFFECTS[2], EFFECTS[0]):
        if eff.claims_spec(spec):
            return eff
    raise ValueError(f"unknown effect {spec!r}")


def effect_of_kind(kind: str) -> Effect:
    for eff in EFFECTS:
        if eff.kind == kind:
            return eff
    raise ValueError(f"unknown effect kind {kind!r}")
