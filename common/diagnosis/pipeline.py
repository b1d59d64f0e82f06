"""``diagnose``: fit the model, apply ``--add`` steps, evaluate the library, rank and recommend."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from common import terms as T

from . import verdict as V
from .effects import special_effects, state_from_specs
from .records import AddStep, Diagnosis, Prepared
from .search import Search

__all__ = ["default_library", "diagnose", "fit_base_lstsq"]


def default_library() -> list[str]:
    return T.available_terms() + special_effects()


def diagnose(
    prep: Prepared,
    model: Sequence[str] = T.BASE_TERMS,
    library: Sequence[str] | None = None,
    add: Sequence[str] = (),
    folds: int = 5,
    progress: Callable | None = None,
) -> Diagnosis:
    """Fit ``model`` (term specs, may include ``force_delay(d=...)``), apply ``add`` in turn, rank candidates.

    ``library``: names of candidate effects (default: every registered term
    plus ``force_delay`` and ``contact_position``). ``add``: specs applied in
    turn, each refitted with the nonlinear parameters searched again.
    ``progress(stage, fraction)`` is called between stages (the CLI prints it
    on stderr for long records).
    """
    if len(prep.contact_idx) < 20:
        raise ValueError(f"only {len(prep.contact_idx)} contact samples (force above the noise floor with x_e > 0): "
                         "not enough to fit a model")
    dg = Search(prep, folds, progress)
    st = state_from_specs(list(model))
    prog = dg.progress
    prog("fitting the model", None)
    fit = dg.fit(st)
    base_fit = fit
    steps = []
    for eff in add:
        prog(f"adding {eff}", None)
        c = dg.candidates(fit.state, fit, [], only=eff)[0]
        new_fit = dg.fit(c.state)
        steps.append(AddStep(effect=eff, candidate=c, before=fit, after=new_fit))
        fit = new_fit
    lib = list(library) if library is not None else default_library()
    cands = dg.candidates(fit.state, fit, lib)
    ranked = V.rank(dg.eng, cands, prep.noise_floor_N)
    prog("ranking and phases", None)
    noise = prep.noise_floor_N
    summary = V.phase_summary(prep, dg.eng, fit)
    rec, rec_text = V.recommend(ranked, fit, noise)
    return Diagnosis(
        prepared=prep, fit=fit, noise_floor_N=noise, phase_spans=V.phase_spans(prep, dg.eng, fit),
        phase_summary=summary, findings=V.findings(summary, fit, noise),
        largest_spans=V.largest_spans(prep, dg.eng, fit), candidates=ranked,
        indistinguishable=V.indistinguishable(dg, ranked), recommendation=rec, recommendation_text=rec_text,
        steps=steps, base_fit=base_fit, folds=dg.eng.K,
    )


def fit_base_lstsq(prep: Prepared, model: Sequence[str] = T.BASE_TERMS):
    """One least-squares fit of ``model`` on the contact samples (the floor for benchmarks)."""
    m = T.Model(list(model))
    i = prep.contact_idx
    A = m.regressors(prep.x_e[i], prep.xd[i], prep.xdd[i])
    theta, *_ = np.linalg.lstsq(A, prep.f[i], rcond=None)
    return theta
