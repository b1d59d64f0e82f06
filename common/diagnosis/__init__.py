"""Offline model diagnosis: where the environment model fails and which effect is missing.

Pure analysis (no printing, no files, no clock): arrays in, dataclasses out.
``common/app/diagnose_cmd.py`` is the shell (``teleop diagnose``); the package's
``summary`` makes the JSON and text, ``report_html`` draws the HTML page.

Modules (split the way pysindy splits differentiation / library / optimiser):
``records`` (dataclasses), ``derivatives``, ``episodes`` (prepare: tare,
spikes, contact episodes, noise floor, phases), ``effects`` (the candidate
library behind one protocol), ``engine`` (folds, Gram blocks, held-out CV,
grid search), ``search`` (fits and the shared nonlinear searches),
``verdict`` (ranking, look-alikes, findings, recommendation), ``pipeline``
(:func:`diagnose`), ``summary`` and ``report_html``.

Pipeline
--------
1. :func:`prepare` — derivatives, contact episodes, noise floor, phases.

   * **Derivatives** (when the data has no ``xd``/``xdd``): a zero-phase
     Savitzky–Golay filter (cubic, 41 ms window at 1 kHz). Offline the whole
     record is available, so there is no reason to accept the lag of the causal
     state-variable filter of :mod:`common.filters`; with no lag there is no need
     to pass the force through a matched filter either, so the fit's target is
     the *raw* measured force and a perfect model leaves exactly the sensor
     noise (the noise floor is then the right yardstick). A cubic SG filter
     reproduces polynomial motion up to degree 3 exactly (ramps, holds,
     minimum-jerk moves are nearly cubic over 41 ms) and has a −3 dB corner near
     30 Hz; on a 1 µm encoder at 1 kHz it leaves ~4 µm/s of velocity noise and
     ~1 mm/s² of acceleration noise. The nonlinear candidate terms (tanh(ẋ/v_s),
     xⁿ, ...) need the state itself, not a filtered copy of it, which is the
     other reason not to use matched filtering here.
   * **Contact** (the paper's way): the force step. The sensor bias is the
     free-motion force level and is tared; a contact is a stretch where the
     smoothed force rises 8 σ above it, extended to where it is within 2 σ
     (σ of the smoothed force); contacts under 20 ms (bounces) are left out.
     Both edges are then located on the raw force by fitting
     ``[x > x_c]·(s + a·(x − x_c)^p)`` (see :func:`_fit_edge`); the contact
     position of each episode is that x_c (or ``contact_position_m``).
   * **Spikes**: one-sample force spikes (> 10 σ off the 5-sample median; an
     impact at contact is a momentum exchange m·Δv within a sample) are
     reported and left out of fit and errors: no smooth model follows them.
   * **Noise floor**: the standard deviation of the force in free motion (at
     least 50 ms away from any contact or spike), after removing the mean of
     each free segment.
   * **Phases**: free motion, contact onset, loading, hold, unloading, release,
     velocity reversal (see :func:`label_phases`).

2. :func:`diagnose` — fit the model on contact samples (x_e > 0 inside an
   episode), cross-validate it (5 contiguous folds in time), then add every
   candidate effect of the library in turn and rank them by held-out error.

   * Linear candidates: per-fold Gram blocks [model | candidate] give every
     fold's fit at O(p³) each, from one pass over the data per candidate.
   * ``hunt_crossley``: the exponent n in [1, 3] is searched. It is tried added
     to the model and *replacing* stiffness+damping; the variant with the lower
     held-out error is reported, among the variants that keep every
     parameter plausible where there is one. A soft-contact model (Hunt–Crossley with no
     linear spring) rises from zero force with zero slope, so its force step
     shows late by an amount that differs per episode: such a model refines the
     contact point of each episode against its loading curve
     (:meth:`Search.episode_shifts`; counted as one parameter per episode).
     The contact geometry is decided with the model (see ``diagnose``): for a
     soft model the other geometry, one rest position for all contacts, is
     searched together with n (:meth:`Search.hc_rest_search`): n
     and the contact points trade with each other, and refined one after the
     other they stop short of the joint optimum (a spring kept beside the
     power law can fit better with a negative stiffness: hence the plausible
     variant first).
   * ``force_delay``: the force sensor lags the position by d seconds; d is
     searched, the state is shifted by d and the model refitted.
   * ``contact_position``: one rest position for all episodes, searched. The
     force-step contact position assumes the object is at rest when touched; an
     object still ringing or stuck by friction is touched elsewhere, with its
     spring already loaded. When this candidate helps, every linear candidate
     is also tried together with it (a one-step look-ahead: contact geometry
     and a force effect can stand in for each other).
   * Nonlinear parameters (n, d, the rest position) are chosen per fold on the
     training folds only (coarse grid, fine grid, parabolic refinement, on a
     decimated subset of at most 10 000 contact samples), so the held-out error
     of a candidate is a true held-out error. Per-episode contact points are
     the exception: like the force step itself they are a measurement of each
     episode, made on that episode (one number per ~10³ samples).
   * When a model is refitted (``--add``), the nonlinear parameters the
     diagnosis found (n, d, the rest position) are searched again.
   * Ties: candidates whose held-out errors are within a tenth of the noise
     floor (or 1 %) and not significantly different (paired blocked z over 40
     contiguous blocks, |z| < 2) rank by fewer extra parameters first. Tied
     candidates whose effects are also correlated (≥ 0.9) on this data are
     reported as indistinguishable, with the motion that would separate them.

Recommendation rule (and why): an effect is recommended when adding it
(a) lowers the held-out error consistently (in at least 4 of the 5 folds: a
real effect is present all through the record, a fluke of one stretch is not),
(b) removes at least 10 % of it, and (c) leaves the parameters plausible (within
their bounds). If the current error is already within 1.2× the noise floor, the
model error left is below 0.66 σ (√(1.2²−1)) — under the sensor's own noise,
imperceptible in the reflected force — and no candidate can remove more than
17 % of the error, so (b) also keeps the diagnosis from chasing noise. A
consistent candidate below 10 % while the error is still well above the noise
means the missing effect is probably not in the library: said so, nothing
recommended.

Plausibility is judged on what a candidate changes: a parameter already
implausible in the current model (a mass flipped by a missing delay) does not
block it. An effect implausible alone is recommended when a second effect
makes the pair plausible and clearly better than the best plausible single
(``pipeline._implausible_pair``: a missing delay bends hunt_crossley's λ
negative). Two effects that are consistent only together (coulomb and
quadratic_damping, each standing in for the other in some contacts and
failing in others) are recommended as a pair when nothing is recommended
alone and the error is above the noise: each passes the rule with the other
in (the second being what the selection then adds), and the pair lowers
the error by ≥ 20 % overall, lower in at least K−1 of K folds
(``pipeline._joint_pair``). The set selection is stepwise in both
directions with a swap step: an effect of the set is replaced by the
simpler effect nested in it (stribeck by coulomb) when the model with it
fits as well (the backward rule: ≤ 2 % and not significantly worse). Last, a set with a depth law has it replaced by a
free one, a linear spline in the deflection (``pipeline._free_depth_law_wins``):
when that fits clearly better on held-out data (in K−1 of K folds, the median
fold 20 % lower in RMS) the object's force law is not in the library (a
layered material) and nothing is recommended. A missing preload (a force step
at contact) is what the spline's first ramp imitates best, so the spline must
win a second time with a preload on both sides.
"""

from __future__ import annotations

from common import terms as T  # noqa: F401  (callers use D.T)

from .derivatives import estimate_derivatives, savgol
from .effects import parse_delay, special_effects, split_specs, state_from_specs
from .episodes import label_phases, prepare
from .pipeline import default_library, diagnose, fit_base_lstsq, follow_recommendations
from .records import (PHASE_LABELS, PHASES, AddStep, Candidate, Diagnosis, Episode, Fit, Indistinguishable,
                      ModelState, Prepared)
from .verdict import advice

__all__ = [
    "PHASES",
    "PHASE_LABELS",
    "Episode",
    "Prepared",
    "ModelState",
    "Fit",
    "Candidate",
    "Indistinguishable",
    "AddStep",
    "Diagnosis",
    "savgol",
    "estimate_derivatives",
    "prepare",
    "label_phases",
    "diagnose",
    "default_library",
    "fit_base_lstsq",
    "follow_recommendations",
    "special_effects",
    "split_specs",
    "parse_delay",
    "state_from_specs",
    "advice",
]
