"""Offline model diagnosis: where the environment model fails and which effect is missing.

Pure analysis (no printing, no files, no clock): arrays in, dataclasses out.
``common/diagnose_cli.py`` is the shell (``teleop diagnose``) and
``common/diagnose_report.py`` draws the HTML page.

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
     held-out error is reported. A soft-contact model (Hunt–Crossley with no
     linear spring) rises from zero force with zero slope, so its force step
     shows late by an amount that differs per episode: such a model refines the
     contact point of each episode against its loading curve
     (:meth:`_Diagnoser._episode_shifts`; counted as one parameter per episode).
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
     decimated subset of at most 30 000 contact samples), so the held-out error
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
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from common import terms as T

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
    "fit_base_lstsq",
    "special_effects",
    "split_specs",
]

# phase ids (JSON) and labels (text), in display order
PHASES = ("free_motion", "contact_onset", "loading", "hold", "unloading", "release", "velocity_reversal")
PHASE_LABELS = {
    "free_motion": "free motion",
    "contact_onset": "contact onset",
    "loading": "loading",
    "hold": "hold",
    "unloading": "unloading",
    "release": "release",
    "velocity_reversal": "velocity reversals",
}
_FREE, _ONSET, _LOAD, _HOLD, _UNLOAD, _RELEASE, _REV = range(7)
_GUARD = -1  # near contact but not modelled (guard band, x_e <= 0 in an episode)

HC_N_RANGE = (1.0, 3.0)
DELAY_RANGE_S = (-0.02, 0.10)
DELAY_PLAUSIBLE_S = (0.0, 0.10)


# ---------------------------------------------------------------------------
# data classes


@dataclass
class Episode:
    """One contact: samples [i0, i1), onset/offset times, contact position."""

    i0: int
    i1: int
    t_on_s: float
    t_off_s: float
    contact_position_m: float
    depth_m: float


@dataclass
class Prepared:
    t: np.ndarray
    dt_s: float
    x: np.ndarray          # m (smoothed where derivatives were estimated)
    xd: np.ndarray         # m/s
    xdd: np.ndarray        # m/s²
    f: np.ndarray          # N, tared (sensor bias removed), one-sample spikes replaced by the local median
    f_offset_N: float
    noise_floor_N: float
    noise_floor_source: str
    episodes: list
    x_e: np.ndarray        # m, deflection from the episode's contact position (all samples)
    contact_idx: np.ndarray  # samples used for the force model (in episode and x_e > 0)
    free_mask: np.ndarray
    labels: np.ndarray     # phase code per sample (-1: guard band)
    derivative_source: str
    notes: list = field(default_factory=list)
    contact_position_given: bool = False
    spike_idx: np.ndarray | None = None      # one-sample force spikes (left out of fit and errors)
    f_raw: np.ndarray | None = None          # N, tared, spikes kept (for plots)
    short_contacts: int = 0                  # contacts under 20 ms (bounces), left out
    _ep_of_contact: np.ndarray | None = None  # episode index per contact sample

    @property
    def n(self) -> int:
        return len(self.t)


@dataclass
class ModelState:
    """A model: terms, plus two model-level parameters that are not linear terms."""

    specs: list
    contact_shift_m: float | np.ndarray = 0.0   # δ: x_e -> x_e + δ (per episode when an array)
    force_delay_s: float = 0.0     # d: force lags position by d
    free: tuple = ()               # effects whose nonlinear parameter the diagnosis fits (re-tuned on refits)
    rest_position_m: float | None = None  # contact_position: one rest position for all episodes

    def names(self) -> list[str]:
        out = [T.parse_spec(s).name for s in self.specs]
        if self.force_delay_s:
            out.append("force_delay")
        if self.rest_position_m is not None:
            out.append("contact_position")
        return out

    def label(self) -> str:
        s = ", ".join(self.specs)
        if self.force_delay_s:
            s += f", force_delay(d={self.force_delay_s:.4g})"
        if self.rest_position_m is not None:
            s += f", contact_position(x={self.rest_position_m:.6g})"
        return s


@dataclass
class Fit:
    """The model fitted on contact samples; errors are held out (blocked CV)."""

    state: ModelState
    param_names: list
    theta: np.ndarray
    units: dict
    equation: str
    rms_error_N: float            # held out
    fit_rms_error_N: float        # in sample
    nrmse: float                  # held-out RMS / range of measured contact force
    implausible: list
    residual: np.ndarray          # held-out residual on contact samples (N)
    predicted: np.ndarray         # all-data prediction on contact samples (N)
    phase_rms: dict               # phase id -> held-out RMS (N) (free motion: f itself)


@dataclass
class Candidate:
    effect: str                  # term name, or "force_delay"
    spec: str                    # what --add would apply, e.g. "hunt_crossley(n=1.52)"
    kind: str                    # "term" | "hunt_crossley" | "force_delay"
    variant: str                 # "added" | "replaces stiffness, damping"
    replaces: list
    rms_error_N: float           # held out, with the effect
    reduction: float             # fraction of the current held-out error removed
    z: float                     # paired blocked z of the improvement (40 contiguous blocks)
    significant: bool            # lower held-out error in at least K−1 of the K folds
    parameters: dict
    units: dict
    plausible: bool
    implausible: list
    n_extra: int                 # extra parameters (nonlinear ones included)
    evidence: dict               # phase id -> [rms before, rms after]
    evidence_text: str
    notes: list
    state: ModelState            # the model with the effect applied
    residual: np.ndarray = field(repr=False, default=None)
    contribution: np.ndarray = field(repr=False, default=None)  # all-data prediction change
    theta: np.ndarray = field(repr=False, default=None)
    all_parameters: dict = field(default_factory=dict)
    equation: str = ""
    other_variant: dict | None = None
    with_contact: dict | None = None   # held-out error with contact_position added too (two-step look-ahead)


@dataclass
class Indistinguishable:
    a: str
    b: str
    rms_a_N: float
    rms_b_N: float
    z: float
    correlation: float
    advice: str


@dataclass
class AddStep:
    effect: str
    candidate: Candidate
    before: Fit
    after: Fit


@dataclass
class Diagnosis:
    prepared: Prepared
    fit: Fit
    noise_floor_N: float
    phase_spans: list            # [{"name", "t0", "t1", "rms_error_N"}]
    phase_summary: list          # [{"name", "label", "n", "duration_s", "rms_error_N"}]
    findings: list
    largest_spans: list          # [{"t0", "t1", "rms_error_N", "phase"}]
    candidates: list
    indistinguishable: list
    recommendation: str | None
    recommendation_text: str
    steps: list
    base_fit: Fit | None = None   # the model before any --add
    folds: int = 5
    timings_s: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------
# derivatives: Savitzky–Golay, zero phase


def _sg_matrix(window: int, order: int) -> np.ndarray:
    M = window // 2
    j = np.arange(-M, M + 1, dtype=float)
    V = np.vander(j, order + 1, increasing=True)
    return np.linalg.pinv(V)  # (order+1, window): coefficients of the local polynomial


def savgol(y: np.ndarray, window: int, order: int = 3, deriv: int = 0, dt: float = 1.0) -> np.ndarray:
    """Zero-phase Savitzky–Golay smoothing / derivative; edges from the edge window's polynomial."""
    y = np.asarray(y, dtype=float)
    n = len(y)
    if window % 2 == 0:
        window += 1
    if n < window:
        window = n if n % 2 == 1 else n - 1
    if window <= order:
        raise ValueError(f"savgol: {n} samples are too few for a cubic fit")
    M = window // 2
    P = _sg_matrix(window, order)
    c = P[deriv] * math.factorial(deriv)
    out = np.convolve(y, c[::-1], mode="same")
    # edges: evaluate the polynomial fitted to the first / last full window
    u = np.arange(-M, 0, dtype=float)
    for seg, pos, sl in ((y[:window], u, slice(0, M)), (y[-window:], -u[::-1], slice(n - M, n))):
        a = P @ seg
        val = np.zeros(M)
        for r in range(deriv, order + 1):
            coef = a[r] * math.factorial(r) / math.factorial(r - deriv)
            val += coef * pos ** (r - deriv)
        out[sl] = val
    return out / dt**deriv


def _odd(nsamp: float, lo: int = 5) -> int:
    w = max(lo, int(round(nsamp)))
    return w if w % 2 == 1 else w + 1


def estimate_derivatives(x: np.ndarray, dt: float, window_s: float = 0.041):
    """(x_s, ẋ, ẍ) by a cubic Savitzky–Golay filter of ``window_s`` (see module doc)."""
    w = _odd(window_s / dt, 7)
    return savgol(x, w, 3, 0, dt), savgol(x, w, 3, 1, dt), savgol(x, w, 3, 2, dt)


# ---------------------------------------------------------------------------
# contact detection, noise floor, phases


def _runs(mask: np.ndarray):
    """Start and end (exclusive) indices of the True runs of a boolean array."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _robust_sigma(f: np.ndarray, dt: float) -> float:
    w = _odd(0.021 / dt, 7)
    c0 = _sg_matrix(w, 3)[0][w // 2]
    r = f - savgol(f, w, 3, 0)
    mad = np.median(np.abs(r - np.median(r)))
    return float(1.4826 * mad / math.sqrt(1.0 - c0))


def _detect_episodes(f_s, f0, sig_s, dt, th_on=8.0, th_low=2.0):
    d = f_s - f0
    starts, ends = _runs(d > th_low * sig_s)
    if len(starts) == 0:
        return [], []
    above = (d > th_on * sig_s).astype(np.int64)
    cs = np.concatenate([[0], np.cumsum(above)])
    touch = (cs[ends] - cs[starts]) > 0
    min_len = max(3, int(round(0.02 / dt)))
    long = touch & ((ends - starts) >= min_len)
    short = touch & ~long
    return (list(zip(starts[long].tolist(), ends[long].tolist())),
            list(zip(starts[short].tolist(), ends[short].tolist())))


_P_GRID = np.array([1.0, 1.25, 1.5, 2.0, 2.5, 3.0])


def _edge_sse(X, Y, xc):
    """For each contact point in ``xc`` and each p: SSE with a step (s ≥ 0, a > 0) and without (a > 0)."""
    D = X[None, :] - xc[:, None]                       # (grid, L)
    U = (D > 0).astype(float)
    Dp = np.maximum(D, 0.0)
    Syy = float(Y @ Y)
    Suu = U.sum(1)
    Suy = U @ Y
    step = np.full(len(xc), np.inf)
    none = np.full(len(xc), np.inf)
    for p in _P_GRID:
        W = Dp if p == 1.0 else Dp**p
        Sww = np.einsum("ij,ij->i", W, W)
        Suw = W.sum(1)
        Swy = W @ Y
        det = Suu * Sww - Suw * Suw
        with np.errstate(divide="ignore", invalid="ignore"):
            s_ = (Sww * Suy - Suw * Swy) / det
            a_ = (Suu * Swy - Suw * Suy) / det
            sse = Syy - s_ * Suy - a_ * Swy
            a0 = Swy / Sww
            sse0 = Syy - a0 * Swy
        step = np.minimum(step, np.where((s_ >= 0) & (a_ > 0) & np.isfinite(sse), sse, np.inf))
        none = np.minimum(none, np.where((a0 > 0) & np.isfinite(sse0), sse0, np.inf))
    return step, none


def _fit_edge(x, f, i_lo, i_hi, sigma, n_grid=48):
    """Where the force starts: fit f = [x > x_c]·(s + a·(x − x_c)^p) on samples [i_lo, i_hi).

    s ≥ 0 is a step at contact (damping, friction or inertia at the contact
    speed); the power law covers a linear spring (p = 1) and a soft rise
    (p > 1). Grid over x_c (coarse, then fine around the best) and p, (s, a)
    by least squares. The step is kept only when it lowers the squared error
    by more than 9 σ² (a 3 σ decision): near a soft contact the force is under
    the noise, and a spurious small step would otherwise buy a late contact
    point. Returns x_c, or None.

    For a soft (Hunt–Crossley) contact the start stays uncertain by a few
    tenths of a millimetre whatever one does with the force alone: a soft
    contact model refines the contact point of each episode against the whole
    loading curve (see ``_Diagnoser._episode_shifts``).
    """
    X = x[i_lo:i_hi]
    Y = f[i_lo:i_hi]
    if len(X) < 8:
        return None
    lo, hi = float(X.min()), float(X.max())
    if not hi > lo:
        return None
    grid = np.linspace(lo, hi, n_grid)[:-1]
    h = grid[1] - grid[0] if len(grid) > 1 else hi - lo
    best = None
    for _ in range(2):
        step, none = _edge_sse(X, Y, grid)
        ks, kn = int(np.argmin(step)), int(np.argmin(none))
        use_step = np.isfinite(step[ks]) and step[ks] < none[kn] - 9.0 * sigma * sigma
        k = ks if use_step else kn
        if not (np.isfinite(step[ks]) or np.isfinite(none[kn])):
            return None
        best = float(grid[k])
        grid = np.linspace(max(lo, best - 1.5 * h), min(hi, best + 1.5 * h), 25)[:-1]
    return best


def _dilate(mask: np.ndarray, w: int) -> np.ndarray:
    """True within w samples of a True sample."""
    if not mask.any():
        return mask.copy()
    cs = np.concatenate([[0], np.cumsum(mask.astype(np.int64))])
    n = len(mask)
    i = np.arange(n)
    return (cs[np.minimum(i + w + 1, n)] - cs[np.maximum(i - w, 0)]) > 0


def _free_mask(n, episodes, guard):
    free = np.ones(n, dtype=bool)
    for i0, i1 in episodes:
        free[max(0, i0 - guard): min(n, i1 + guard)] = False
    return free


def _pooled_segment_std(f, free):
    """std of f over free samples after removing each free segment's mean (pooled, ddof per segment)."""
    s, e = _runs(free)
    lens = e - s
    ok = lens >= 10
    s, e, lens = s[ok], e[ok], lens[ok]
    if len(s) == 0:
        return None, 0.0
    mark = np.zeros(len(f) + 1, dtype=np.int64)
    np.add.at(mark, s, 1)
    np.add.at(mark, e, -1)
    idx = np.flatnonzero(np.cumsum(mark)[:-1] > 0)
    seg = np.repeat(np.arange(len(s)), lens)
    sums = np.bincount(seg, weights=f[idx], minlength=len(s))
    dev = f[idx] - (sums / lens)[seg]
    dof = int(lens.sum() - len(s))
    return float(math.sqrt(np.dot(dev, dev) / max(dof, 1))), float(sums.sum() / lens.sum())


def label_phases(xe, xd, f_s, episodes, dt, v_th):
    """Phase code per sample.

    Within each episode: *contact onset* until the (smoothed) force first
    reaches 15 % of the episode's peak, *release* from the last time it is
    above 15 % (each at least 10 ms and at most 100 ms); *velocity reversal*
    where ẋ goes from above +v_th to below −v_th (or back) within 250 ms,
    ±10 ms; otherwise *loading* (ẋ > v_th), *unloading* (ẋ < −v_th) or
    *hold*. Outside episodes: free motion (the caller marks the guard band and
    in-episode samples with x_e ≤ 0 as -1).
    """
    n = len(xe)
    lab = np.full(n, _FREE, dtype=np.int8)
    cap = max(1, int(round(0.1 / dt)))
    least = max(1, int(round(0.01 / dt)))
    pad = max(1, int(round(0.01 / dt)))
    rev_gap = max(2, int(round(0.25 / dt)))
    for ep in episodes:
        i0, i1 = ep.i0, ep.i1
        seg_v = xd[i0:i1]
        seg_f = f_s[i0:i1]
        m = len(seg_v)
        lab_e = np.full(m, _HOLD, dtype=np.int8)
        lab_e[seg_v > v_th] = _LOAD
        lab_e[seg_v < -v_th] = _UNLOAD
        # reversals: consecutive moving samples of opposite sign close in time
        sgn = np.where(seg_v > v_th, 1, np.where(seg_v < -v_th, -1, 0))
        mv = np.flatnonzero(sgn)
        if len(mv) > 1:
            flips = np.flatnonzero((sgn[mv[1:]] != sgn[mv[:-1]]) & ((mv[1:] - mv[:-1]) <= rev_gap))
            for k in flips:
                a = max(0, mv[k] - pad)
                b = min(m, mv[k + 1] + pad + 1)
                lab_e[a:b] = _REV
        if m:
            above = np.flatnonzero(seg_f >= 0.15 * float(np.max(seg_f)))
            first = int(above[0]) if len(above) else m
            last = int(above[-1]) + 1 if len(above) else 0
            lab_e[: min(max(first, least), cap)] = _ONSET
            lab_e[max(min(last, m - least), m - cap):] = _RELEASE
        lab[i0:i1] = lab_e
    return lab


def prepare(
    t,
    x,
    f,
    xd=None,
    xdd=None,
    contact_position_m: float | None = None,
    derivative_window_s: float = 0.041,
) -> Prepared:
    """Derivatives, tare, contact episodes, noise floor and phases for one record."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    f = np.asarray(f, dtype=float)
    n = len(t)
    notes: list[str] = []
    if n < 50:
        raise ValueError(f"only {n} samples: need at least 50")
    dts = np.diff(t)
    dt = float(np.median(dts))
    if not dt > 0:
        raise ValueError("time does not increase")
    jitter = float(np.max(np.abs(dts - dt)) / dt)
    if jitter > 0.05:
        tu = t[0] + np.arange(int(math.floor((t[-1] - t[0]) / dt)) + 1) * dt
        notes.append(f"sampling is irregular (steps deviate up to {jitter:.0%} from {dt * 1e3:.3g} ms): "
                     f"resampled to a uniform {dt * 1e3:.3g} ms grid by linear interpolation")
        x = np.interp(tu, t, x)
        f = np.interp(tu, t, f)
        xd = None if xd is None else np.interp(tu, t, np.asarray(xd, float))
        xdd = None if xdd is None else np.interp(tu, t, np.asarray(xdd, float))
        t = tu
        n = len(t)
    w = _odd(derivative_window_s / dt, 7)
    if xd is None or xdd is None:
        xs = savgol(x, w, 3, 0, dt)
        xd_e = savgol(x, w, 3, 1, dt) if xd is None else np.asarray(xd, float)
        xdd_e = savgol(x, w, 3, 2, dt) if xdd is None else np.asarray(xdd, float)
        src = f"Savitzky–Golay, cubic, {w} samples ({w * dt * 1e3:.0f} ms), zero phase"
        if xd is not None:
            src = "ẋ from the data; ẍ by " + src
        elif xdd is not None:
            src = "ẍ from the data; ẋ by " + src
        x_use, xd, xdd = xs, xd_e, xdd_e
    else:
        x_use = x
        xd = np.asarray(xd, float)
        xdd = np.asarray(xdd, float)
        src = "ẋ and ẍ from the data"

    # --- force step detection (two passes: bias and noise from free motion refine the thresholds)
    sigma = _robust_sigma(f, dt)
    # one-sample force spikes (impacts: a momentum exchange no smooth model follows; sensor glitches) are
    # replaced by the local median for detection, and left out of fit and errors
    if n >= 5:
        med = np.median(np.lib.stride_tricks.sliding_window_view(np.pad(f, 2, mode="edge"), 5), axis=1)
        spike = np.abs(f - med) > 10.0 * sigma
    else:
        spike = np.zeros(n, dtype=bool)
    f_raw = f
    f = np.where(spike, med, f) if spike.any() else f
    wf = _odd(0.021 / dt, 7)
    h0 = float(_sg_matrix(wf, 3)[0][wf // 2])
    f_s = savgol(f, wf, 3, 0)
    q = float(np.quantile(f_s, 0.02))
    sig_s = max(sigma * math.sqrt(h0), 1e-12)
    f0 = float(np.median(f_s[f_s <= q + 6 * sig_s]))
    guard = max(1, int(round(0.05 / dt)))
    runs, short = [], []
    floor = None
    for _ in range(2):
        runs, short = _detect_episodes(f_s, f0, sig_s, dt)
        free = _free_mask(n, runs + short, guard) & ~_dilate(spike, guard)
        sd, mean = _pooled_segment_std(f, free)
        if sd is None:
            break
        floor = sd
        f0 = mean
    free = _free_mask(n, runs + short, guard) & ~_dilate(spike, guard)
    if floor is None or free.sum() < 20:
        floor = sigma
        fsrc = "high-pass residual of the force (no free-motion segment long enough)"
        notes.append("no free motion in the record: noise floor estimated from the force's high-pass residual")
    else:
        fsrc = f"free motion, {int(free.sum())} samples in {len(_runs(free)[0])} segments"
    ft = f - f0

    # --- episodes: refine both edges on the raw force, contact position at the onset
    w_pre = max(4, int(round(0.04 / dt)))
    w_post = max(8, int(round(0.06 / dt)))
    w_min = max(8, int(round(0.015 / dt)))
    refined = []
    for k, (i0, i1) in enumerate(runs):
        prev_end = runs[k - 1][1] if k else 0
        next_start = runs[k + 1][0] if k + 1 < len(runs) else n
        seg = f_s[i0:i1] - f0
        up = np.flatnonzero(seg > 0.25 * float(seg.max()))
        lo = max(prev_end, i0 - w_pre)
        hi = min(i1, i0 + w_post, i0 + (int(up[0]) + 1 if len(up) else w_post))
        hi = min(i1, max(hi, i0 + (int(up[0]) if len(up) else 0) + w_min))   # a force step: see past it
        # keep the speed near its contact value, so that velocity terms act as a constant step
        v_on = float(xd[i0])
        dev = np.flatnonzero(np.abs(xd[i0:hi] - v_on) > 0.15 * abs(v_on))
        if len(dev):
            hi = max(min(hi, i0 + int(dev[0])), i0 + w_min)
        xc = _fit_edge(x_use, ft, lo, max(hi, lo + 8), floor or sigma)
        if xc is None:
            xc = float(x_use[i0])
        # an impact: the force step is a one-sample spike at the first touch, and the contact
        # position is where the tool was just before it (the paper's force step, literally)
        a0 = max(prev_end, i0 - w_pre)
        # a bounce (a contact too short to be an episode) just before: the first touch was there
        w_bounce = int(round(0.2 / dt))
        for (b0, b1) in short:
            if max(prev_end, i0 - w_bounce) <= b0 < i0:
                a0 = min(a0, max(prev_end, b0 - w_pre))
        sp = np.flatnonzero(spike[a0:i0 + w_min] & (f_raw[a0:i0 + w_min] - f0 > 0))
        if len(sp) and a0 + int(sp[0]) > 0:
            xc = float(x[a0 + int(sp[0]) - 1])
        inside = np.flatnonzero(x_use[lo:hi] > xc)
        j0 = lo + int(inside[0]) if len(inside) else i0
        lo2 = max(i1 - w_post, i0 + (int(up[-1]) if len(up) else 0), j0 + 1)
        hi2 = min(next_start, i1 + w_pre)
        xr = _fit_edge(x_use, ft, lo2, hi2, floor or sigma) if hi2 - lo2 >= 8 else None
        if xr is not None:
            inside2 = np.flatnonzero(x_use[lo2:hi2] > xr)
            j1 = lo2 + int(inside2[-1]) + 1 if len(inside2) else i1
        else:
            j1 = i1
        if refined and (float(xd[i0]) <= 0.0 or (i0 - refined[-1][1]) * dt < 0.2):
            # a re-contact while retreating, or right after the last release (the object
            # catching up with the tool): the same object position as the episode before
            xc = refined[-1][2]
        if contact_position_m is not None:
            xc = float(contact_position_m)
        if j1 - j0 >= 3:
            refined.append((j0, j1, xc))
    episodes: list[Episode] = []
    xe = np.zeros(n)
    xc_s = np.zeros(n)
    for k, (i0, i1, xc) in enumerate(refined):
        lo = 0 if k == 0 else (refined[k - 1][1] + i0) // 2
        hi = n if k == len(refined) - 1 else (i1 + refined[k + 1][0]) // 2
        xe[lo:hi] = x_use[lo:hi] - xc
        xc_s[lo:hi] = xc
        depth = float(np.max(x_use[i0:i1]) - xc)
        episodes.append(Episode(i0, i1, float(t[i0]), float(t[i1 - 1]), xc, depth))
    if not refined:
        xc0 = float(contact_position_m) if contact_position_m is not None else 0.0
        xe[:] = x_use - xc0
        xc_s[:] = xc0
    in_ep = np.zeros(n, dtype=bool)
    ep_id = np.full(n, -1, dtype=np.int64)
    for k, ep in enumerate(episodes):
        in_ep[ep.i0:ep.i1] = True
        ep_id[ep.i0:ep.i1] = k
    contact = in_ep & (xe > 0) & ~spike
    cidx = np.flatnonzero(contact)
    spike_in = np.flatnonzero(spike & in_ep)
    if len(spike_in):
        ep_hit = len(set(ep_id[spike_in].tolist()))
        notes.append(f"{len(spike_in)} one-sample force spike{'s' if len(spike_in) > 1 else ''} in contact (up to "
                     f"{np.max(np.abs(f_raw[spike_in] - f0)):.3g} N, "
                     f"in {ep_hit} of {len(episodes)} episodes; impacts at contact?): left out of the fit and the "
                     "error, a smooth model cannot follow them")
    if short:
        notes.append(f"{len(short)} contact{'s' if len(short) > 1 else ''} shorter than 20 ms (bounces?) left out of "
                     "the fit and of the noise floor")

    # --- phases
    if len(cidx):
        v_th = max(0.05 * float(np.quantile(np.abs(xd[cidx]), 0.99)), 1e-9)
    else:
        v_th = 1e-9
    labels = label_phases(xe, xd, f_s - f0, episodes, dt, v_th)
    labels[~free & ~in_ep] = _GUARD
    labels[in_ep & ~contact] = _GUARD
    labels[spike] = _GUARD
    if contact_position_m is None and episodes:
        notes.append(f"{len(episodes)} contact episodes; contact positions from the force step, "
                     f"{min(e.contact_position_m for e in episodes) * 1e3:.3f} to "
                     f"{max(e.contact_position_m for e in episodes) * 1e3:.3f} mm")
    return Prepared(
        t=t, dt_s=dt, x=x_use, xd=xd, xdd=xdd, f=ft, f_offset_N=f0, noise_floor_N=float(floor),
        noise_floor_source=fsrc, episodes=episodes, x_e=xe, contact_idx=cidx, free_mask=free,
        labels=labels, derivative_source=src, notes=notes, contact_position_given=contact_position_m is not None,
        spike_idx=np.flatnonzero(spike), short_contacts=len(short), f_raw=f_raw - f0,
        _ep_of_contact=ep_id[cidx],
    )


# ---------------------------------------------------------------------------
# special (non-term) effects and spec lists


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


def _parse_delay(spec: str):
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
        d = _parse_delay(s)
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
# the fitting engine


class _Engine:
    """Contact samples, folds, blocked statistics and column builders."""

    def __init__(self, prep: Prepared, folds: int = 5, blocks: int = 40, max_search: int = 30000):
        self.p = prep
        idx = prep.contact_idx
        self.idx = idx
        self.n = len(idx)
        self.y = prep.f[idx]
        self.K = max(2, min(folds, self.n // 20))
        edges = np.linspace(0, self.n, self.K + 1).round().astype(int)
        self.slices = [slice(edges[k], edges[k + 1]) for k in range(self.K)]
        self.fold = np.zeros(self.n, dtype=np.int64)
        for k, s in enumerate(self.slices):
            self.fold[s] = k
        b = max(4, min(blocks, self.n // 50))
        self.block_edges = np.linspace(0, self.n, b + 1).round().astype(int)
        self.phase = prep.labels[idx]
        self.phase_code = np.clip(self.phase, 0, len(PHASES) - 1).astype(np.int64)
        self.phase_count = np.bincount(self.phase_code, minlength=len(PHASES))
        self.xe = prep.x_e[idx]
        self.xd = prep.xd[idx]
        self.xdd = prep.xdd[idx]
        self.t = prep.t[idx]
        step = max(1, int(math.ceil(self.n / max_search)))
        self.sub = np.arange(0, self.n, step)
        self.sub_fold = self.fold[self.sub]
        self.sub_slices = []
        for k in range(self.K):
            w = np.flatnonzero(self.sub_fold == k)
            self.sub_slices.append(slice(int(w[0]), int(w[-1]) + 1) if len(w) else slice(0, 0))
        # per-episode onset times and deflection zero, for force_delay shifts
        self.ep_of = prep._ep_of_contact
        self.t_on = np.array([e.t_on_s for e in prep.episodes]) if prep.episodes else np.zeros(0)
        self.xc_ep = np.array([e.contact_position_m for e in prep.episodes]) if prep.episodes else np.zeros(0)
        self.frange = float(np.max(self.y) - np.min(self.y)) if self.n else 1.0
        self.depth_scale = float(np.quantile(self.xe, 0.95)) if self.n else 1e-3

    # -- states -------------------------------------------------------------
    def state_arrays(self, st: ModelState, where: np.ndarray | None = None, delay: float | None = None,
                     shift: float | None = None):
        """(x_e, ẋ, ẍ) on contact samples (or a subset ``where`` of them) for a model state."""
        d = st.force_delay_s if delay is None else delay
        dl = st.contact_shift_m if shift is None else shift
        sel = slice(None) if where is None else where
        if isinstance(dl, np.ndarray):
            dl = dl[self.ep_of[sel]] if len(dl) else 0.0
        if d == 0.0:
            return self.xe[sel] + dl, self.xd[sel], self.xdd[sel]
        p = self.p
        tt = self.t[sel] - d
        xs = np.interp(tt, p.t, p.x)
        xds = np.interp(tt, p.t, p.xd)
        xdds = np.interp(tt, p.t, p.xdd)
        ep = self.ep_of[sel]
        if len(self.t_on) and not p.contact_position_given:
            xc = np.interp(self.t_on - d, p.t, p.x)[ep]   # position at the (shifted) force-step onset
        elif len(self.t_on):
            xc = self.xc_ep[ep]                            # a given contact position is a geometric fact
        else:
            xc = 0.0
        return xs - xc + dl, xds, xdds

    # -- columns ------------------------------------------------------------
    @staticmethod
    def columns(term_list, xe, xd, xdd):
        q = sum(t.n_params for t in term_list)
        out = np.empty((len(xe), q))
        j = 0
        for t in term_list:
            out[:, j:j + t.n_params] = t.columns(xe, xd, xdd)
            j += t.n_params
        return out

    # -- per-fold sums ------------------------------------------------------
    def grams(self, A, y, slices):
        K = len(slices)
        q = A.shape[1]
        G = np.empty((K, q, q))
        b = np.empty((K, q))
        yy = np.empty(K)
        for k, s in enumerate(slices):
            Ak = A[s]
            G[k] = Ak.T @ Ak
            b[k] = Ak.T @ y[s]
            yy[k] = y[s] @ y[s]
        return G, b, yy

    @staticmethod
    def solve(G, b):
        """Normal equations G θ = b, solved with the columns scaled to unit norm (x³ ~ 1e-6, ẍ ~ 1)."""
        q = len(b)
        if q == 0:
            return np.zeros(0)
        s = np.sqrt(np.abs(np.diag(G)))
        s[~(s > 0)] = 1.0
        Gs = G / np.outer(s, s)
        bs = b / s
        try:
            th = np.linalg.solve(Gs + 1e-12 * np.eye(q), bs)
        except np.linalg.LinAlgError:
            th = np.linalg.lstsq(Gs, bs, rcond=None)[0]
        return th / s

    def train_sse(self, G, b, yy, cols):
        """Training SSE of every fold (fit on the others) and of all data, for a column subset."""
        ix = np.ix_(cols, cols)
        Gt, bt, yt = G.sum(0), b.sum(0), yy.sum()
        out = np.empty(len(G) + 1)
        for k in range(len(G)):
            Gk = Gt[ix] - G[k][ix]
            bk = bt[cols] - b[k][cols]
            th = self.solve(Gk, bk)
            out[k] = (yt - yy[k]) - th @ bk
        th = self.solve(Gt[ix], bt[cols])
        out[-1] = yt - th @ bt[cols]
        return out

    def cv(self, A, cols=None):
        """Held-out residuals (blocked K-fold) and the all-data fit, for columns ``cols`` of A."""
        if cols is not None:
            A = A[:, cols]
        G, b, yy = self.grams(A, self.y, self.slices)
        Gt, bt = G.sum(0), b.sum(0)
        res = np.empty(self.n)
        for k, sl in enumerate(self.slices):
            th = self.solve(Gt - G[k], bt - b[k])
            res[sl] = self.y[sl] - A[sl] @ th
        th_all = self.solve(Gt, bt)
        pred = A @ th_all
        return res, th_all, pred

    # -- statistics -----------------------------------------------------------
    def block_means(self, v):
        cs = np.concatenate([[0.0], np.cumsum(v)])
        e = self.block_edges
        return (cs[e[1:]] - cs[e[:-1]]) / np.maximum(e[1:] - e[:-1], 1)

    def paired_z(self, r_ref, r_new):
        """z of mean(r_ref² − r_new²) > 0 with a blocked standard error."""
        d = r_ref * r_ref - r_new * r_new
        bm = self.block_means(d)
        se = float(np.std(bm, ddof=1) / math.sqrt(len(bm)))
        m = float(np.mean(d))
        if se <= 0:
            return math.inf if m > 0 else (0.0 if m == 0 else -math.inf)
        return m / se

    def phase_rms(self, res):
        s = np.bincount(self.phase_code, weights=res * res, minlength=len(PHASES))
        return {name: float(math.sqrt(s[code] / self.phase_count[code]))
                for code, name in enumerate(PHASES) if code != _FREE and self.phase_count[code]}


def _soft_contact(names) -> bool:
    """A model whose force rises from zero slope at contact (no linear spring): contact points need refining."""
    names = set(names)
    return "hunt_crossley" in names and "stiffness" not in names


def _tied(eng, a, b, noise: float) -> bool:
    """Held-out errors within noise of each other: not significantly different (blocked |z| < 2) and
    closer than a tenth of the noise floor (or 1 % of the error)."""
    d = abs(a.rms_error_N - b.rms_error_N)
    if d > max(0.1 * noise, 0.01 * min(a.rms_error_N, b.rms_error_N)):
        return False
    return abs(eng.paired_z(a.residual, b.residual)) < 2.0


def _as_episode_array(shift, n_ep: int) -> np.ndarray:
    if isinstance(shift, np.ndarray):
        return shift
    return np.full(n_ep, float(shift))


def _rms(v) -> float:
    return float(math.sqrt(np.mean(np.square(v)))) if len(v) else float("nan")


# ---------------------------------------------------------------------------
# nonlinear search (per fold, on training folds only)


def _grid_search(eng: _Engine, evaluate, grids, refine_steps=7):
    """Minimise training SSE over a product grid, per fold and for all data.

    ``evaluate(point) -> array(K+1)`` of training SSEs (folds, then all data).
    Coarse grid → fine grid around the all-data minimum → per-fold argmin and
    parabolic refinement along each axis. Returns a list of K+1 points.
    """
    dims = len(grids)

    def run(gs):
        shape = tuple(len(g) for g in gs)
        vals = np.empty(shape + (eng.K + 1,))
        for ii in np.ndindex(*shape):
            vals[ii] = evaluate(tuple(g[i] for g, i in zip(gs, ii)))
        return vals

    coarse = run(grids)
    best = np.unravel_index(np.argmin(coarse[..., -1]), coarse.shape[:-1])
    fine = []
    for d in range(dims):
        g = grids[d]
        i = best[d]
        lo = g[max(i - 1, 0)]
        hi = g[min(i + 1, len(g) - 1)]
        fine.append(np.linspace(lo, hi, refine_steps) if hi > lo else np.array([g[i]]))
    vals = run(fine)
    points = []
    for k in range(eng.K + 1):
        v = vals[..., k]
        ib = np.unravel_index(np.argmin(v), v.shape)
        pt = []
        for d in range(dims):
            g = fine[d]
            i = ib[d]
            if 0 < i < len(g) - 1:
                sl = list(ib)
                y = []
                for j in (i - 1, i, i + 1):
                    sl[d] = j
                    y.append(v[tuple(sl)])
                den = y[0] - 2 * y[1] + y[2]
                h = g[1] - g[0]
                off = 0.5 * (y[0] - y[2]) / den if den > 0 else 0.0
                pt.append(float(g[i] + max(-1.0, min(1.0, off)) * h))
            else:
                pt.append(float(g[i]))
        points.append(tuple(pt))
    return points


# ---------------------------------------------------------------------------
# dependence of a term on the state, for advice on separating look-alikes


def _dependence(term, x0, v0, a0) -> set:
    base = term.columns(np.array([x0]), np.array([v0]), np.array([a0]))
    dep = set()
    for name, args in (("x", (2.3 * x0, v0, a0)), ("v", (x0, -1.7 * v0, a0)), ("a", (x0, v0, -1.9 * a0 - 1.0))):
        c = term.columns(np.array([args[0]]), np.array([args[1]]), np.array([args[2]]))
        if not np.allclose(c, base, rtol=1e-6, atol=1e-12):
            dep.add(name)
    return dep


def _advice(a: str, b: str, da: set, db: set) -> str:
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
# evaluation of models and candidates


class _Diagnoser:
    def __init__(self, prep: Prepared, folds: int, progress: Callable | None):
        self.prep = prep
        self.eng = _Engine(prep, folds=folds)
        self.progress = progress or (lambda stage, frac=None: None)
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
        soft-contact model gets its per-episode contact points refined.
        """
        model = T.Model(st.specs)
        terms = list(model.terms)
        names = [t.name for t in terms]
        if "hunt_crossley" in names:
            i = names.index("hunt_crossley")
            kept = terms[:i] + terms[i + 1:]
            free_n = "hunt_crossley" in st.free
            soft = _soft_contact(names)
            if free_n or soft:
                pts, st2 = self._hc_search(kept, st, None if free_n else terms[i].args["n"], refine_shifts=soft)
                hc = self._hc(round(float(np.clip(pts[-1][0], 0.5, 4.0)), 3))
                specs = [t.spec for t in terms[:i]] + [hc.spec] + [t.spec for t in terms[i + 1:]]
                if soft:   # per-episode contact points replace one rest position
                    st = ModelState(specs, st2.contact_shift_m, st.force_delay_s,
                                    tuple(f for f in st.free if f != "contact_position"), None)
                else:
                    st = ModelState(specs, st.contact_shift_m, st.force_delay_s, st.free, st.rest_position_m)
                model = T.Model(specs)
                terms = list(model.terms)
        if "contact_position" in st.free and st.rest_position_m is not None:
            st0 = ModelState(st.specs, 0.0, st.force_delay_s, st.free, None)
            pts, shifts = self._contact_search(terms, st0)
            st = ModelState(st.specs, shifts(pts[-1][0]), st.force_delay_s, st.free, pts[-1][0])
        if "force_delay" in st.free:
            d = self._delay_search(terms, st)[-1][0]
            st = ModelState(st.specs, st.contact_shift_m, d, st.free, st.rest_position_m)
        e = self.eng
        xe, xd, xdd = e.state_arrays(st)
        A = e.columns(terms, xe, xd, xdd)
        res, theta, pred = e.cv(A)
        return self._make_fit(st, model, theta, res, pred)

    def _make_fit(self, st, model, theta, res, pred):
        e = self.eng
        pr = e.phase_rms(res)
        if self.prep.free_mask.any():
            pr = {"free_motion": _rms(self.prep.f[self.prep.free_mask]), **pr}
        units = model.units()
        if st.force_delay_s:
            units["force_delay_s"] = "s"
        if np.any(np.asarray(st.contact_shift_m) != 0):
            units["contact_shift_m"] = "m"
        rms = _rms(res)
        return Fit(
            state=st, param_names=list(model.param_names), theta=np.asarray(theta, float), units=units,
            equation=model.equation(theta), rms_error_N=rms, fit_rms_error_N=_rms(e.y - pred),
            nrmse=rms / e.frange if e.frange > 0 else float("nan"), implausible=model.implausible(theta),
            residual=res, predicted=pred, phase_rms=pr,
        )

    # candidates ------------------------------------------------------------
    def candidates(self, st: ModelState, current: Fit, library: Sequence[str], only: str | None = None):
        """Evaluate candidates against the current fit; ``only``: one effect spec (for --add)."""
        e = self.eng
        have = set(T.parse_spec(s).name for s in st.specs)
        lin_specs: list[str] = []
        do_hc = None
        do_delay = None
        do_contact = False
        if only is not None:
            d = _parse_delay(only)
            if only.strip() == "contact_position":
                if not self._contact_offered(st):
                    raise ValueError("contact_position: needs two or more contact episodes, no --contact-position, "
                                     "and a model with a linear spring (soft models refine each episode anyway)")
                do_contact = True
            elif d is not None:
                if st.force_delay_s:
                    raise ValueError("force_delay is already in the model")
                do_delay = ("fixed", d[1]) if d[0] == "fixed" else ("free", None)
            else:
                term = T.parse_spec(only)
                if term.name in have:
                    raise ValueError(f"{term.name} is already in the model")
                if term.name == "hunt_crossley":
                    fixed_n = term.args.get("n") if re.search(r"\(\s*n\s*=", only) else None
                    do_hc = ("fixed", fixed_n) if fixed_n is not None else ("free", None)
                else:
                    lin_specs = [term.spec]
        else:
            for name in library:
                if name in have:
                    continue
                if name == "hunt_crossley":
                    do_hc = ("free", None)
                elif name == "force_delay":
                    if not st.force_delay_s:
                        do_delay = ("free", None)
                elif name == "contact_position":
                    do_contact = self._contact_offered(st)
                else:
                    lin_specs.append(name)
        out: list[Candidate] = []
        model_terms = list(T.Model(st.specs).terms)
        if lin_specs:
            self.progress("linear candidates", None)
            out += self._linear(st, current, model_terms, lin_specs)
        if do_hc is not None:
            self.progress("hunt_crossley: search over n and contact point", None)
            out.append(self._hunt_crossley(st, current, model_terms, do_hc))
        if do_delay is not None:
            self.progress("force_delay: search over d", None)
            out.append(self._force_delay(st, current, model_terms, do_delay))
        if do_contact:
            self.progress("contact_position: search over one rest position", None)
            cp = self._contact_position(st, current, model_terms)
            out.append(cp)
            if only is None and cp.significant and cp.reduction >= 0.05:
                # contact geometry and a force effect confound each other: look one step ahead
                self.progress("look-ahead: each term with contact_position", None)
                for c in out:
                    if c.kind == "term":
                        c.with_contact = self._with_contact(st, model_terms, c)
        return out

    def _with_contact(self, st, model_terms, c):
        terms = model_terms + [T.parse_spec(c.spec)]
        pts, shifts = self._contact_search(terms, st)
        sh = [shifts(p[0]) for p in pts]
        res = self._cv_per_fold(lambda k: terms, st, shifts=sh[:-1])
        theta, _ = self._fit_all(terms, ModelState(st.specs, sh[-1], st.force_delay_s))
        bad = T.Model(terms).implausible(theta)
        return {"rms_error_N": _rms(res), "contact_position_m": float(pts[-1][0]), "plausible": not bad}

    def _contact_offered(self, st) -> bool:
        p = self.prep
        return (len(p.episodes) >= 2 and not p.contact_position_given and st.rest_position_m is None
                and not _soft_contact(T.parse_spec(x).name for x in st.specs))

    def _contact_search(self, terms, st):
        """One rest position X for all episodes (x_e = x − X), per fold and for all data."""
        e = self.eng
        xc = np.array([ep.contact_position_m for ep in self.prep.episodes])
        base = _as_episode_array(st.contact_shift_m, len(xc)) if isinstance(st.contact_shift_m, np.ndarray) \
            else np.full(len(xc), float(st.contact_shift_m))
        sub = e.sub
        y_s = e.y[sub]
        cols = list(range(sum(t.n_params for t in terms)))

        def shifts(X):
            return base + (xc - X)

        def evaluate(pt):
            xe, xd, xdd = e.state_arrays(st, where=sub, shift=shifts(pt[0]))
            A = e.columns(terms, xe, xd, xdd)
            G, b, yy = e.grams(A, y_s, e.sub_slices)
            return e.train_sse(G, b, yy, cols)

        span = 0.1 * e.depth_scale
        grid = np.linspace(float(xc.min()) - span, float(xc.max()) + 0.5 * span, 41)
        return _grid_search(e, evaluate, [grid]), shifts

    def _contact_position(self, st, current, model_terms):
        pts, shifts = self._contact_search(model_terms, st)
        sh = [shifts(p[0]) for p in pts]
        res = self._cv_per_fold(lambda k: model_terms, st, shifts=sh[:-1])
        X = pts[-1][0]
        free = tuple(sorted(set(st.free) | {"contact_position"}))
        ns = ModelState(specs=list(st.specs), contact_shift_m=sh[-1], force_delay_s=st.force_delay_s, free=free,
                        rest_position_m=X)
        theta, pred = self._fit_all(model_terms, ns)
        model = T.Model(model_terms)
        xc = np.array([ep.contact_position_m for ep in self.prep.episodes])
        notes = [f"one rest position {X * 1e3:.3f} mm for all episodes; the force steps came at "
                 f"{xc.min() * 1e3:.3f} to {xc.max() * 1e3:.3f} mm (was the object still moving, or stuck, when "
                 "touched? the paper's force-step contact position assumes it is at rest)"]
        return self._finish(current, "contact_position", "contact_position", "contact_position",
                            "one rest position", [], res, theta, pred, model, ns, {"contact_position_m": X},
                            {"contact_position_m": "m"}, [], 1, notes)

    def _finish(self, current: Fit, effect, spec, kind, variant, replaces, res, theta, pred, model: T.Model,
                new_state: ModelState, extra_params: dict, extra_units: dict, own_params, n_extra, notes):
        e = self.eng
        rms = _rms(res)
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
        bad = model.implausible(theta)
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
            if code == _FREE or cnt[code] == 0:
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

    def _linear(self, st, current, model_terms, lin_specs):
        """Every linear candidate in one pass: per-fold Gram blocks [model | candidate], no big copies."""
        e = self.eng
        xe, xd, xdd = e.state_arrays(st)
        Ab = e.columns(model_terms, xe, xd, xdd)
        p0 = Ab.shape[1]
        Gbb = np.stack([Ab[sl].T @ Ab[sl] for sl in e.slices])
        bb = np.stack([Ab[sl].T @ e.y[sl] for sl in e.slices])
        out = []
        for spec in lin_specs:
            term = T.parse_spec(spec)
            C = np.ascontiguousarray(term.columns(xe, xd, xdd))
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
            out.append(self._finish(current, term.name, term.spec, "term", "added", [], res, theta, pred, model,
                                    ns, {}, {}, term.params, term.n_params, []))
        return out

    def _fit_sub(self, terms, xe, xd, xdd, y):
        """All-data least squares on (decimated) arrays; unscaled θ."""
        A = self.eng.columns(terms, xe, xd, xdd)
        return self.eng.solve(A.T @ A, A.T @ y)

    def _episode_shifts(self, terms, st, n_rounds=3):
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
            theta = self._fit_sub(terms, xe, xd, xdd, y)
            grid = np.linspace(-half, half, 25)
            sse = np.empty((len(grid), n_ep))
            for j, g in enumerate(grid):
                pred = e.columns(terms, xe + g, xd, xdd) @ theta
                sse[j] = np.bincount(ep, weights=(y - pred) ** 2, minlength=n_ep)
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
    def _hc(n):
        return T.parse_spec(f"hunt_crossley(n={round(float(n), 3):g})")

    def _hc_search(self, kept, st, fixed_n, refine_shifts):
        """Exponent n of hunt_crossley added to ``kept`` (per fold and for all data), and the state.

        Grid over n in [1, 3] (0.1, then a fine grid and parabolic refinement)
        on the training folds of the decimated contact samples. For a soft
        contact model (no linear spring left) each episode's contact point is
        then refined at the best n and n searched again around it.
        """
        e = self.eng
        sub = e.sub
        y_s = e.y[sub]
        qcols = list(range(sum(t.n_params for t in kept) + 2))

        def search(state, grid):
            if len(grid) == 1:
                return [(float(grid[0]),)] * (e.K + 1)
            xe, xd, xdd = e.state_arrays(state, where=sub)

            def evaluate(pt):
                A = e.columns(kept + [self._hc(pt[0])], xe, xd, xdd)
                G, b, yy = e.grams(A, y_s, e.sub_slices)
                return e.train_sse(G, b, yy, qcols)

            return _grid_search(e, evaluate, [grid])

        grid = np.array([float(fixed_n)]) if fixed_n is not None else np.round(
            np.arange(HC_N_RANGE[0], HC_N_RANGE[1] + 1e-9, 0.1), 3)
        if refine_shifts:   # contact points are re-estimated for this model: start from the force steps
            st = ModelState(st.specs, 0.0, st.force_delay_s, st.free, None)
        pts = search(st, grid)
        st_v = st
        if refine_shifts and len(self.prep.episodes) and not self.prep.contact_position_given:
            shifts = self._episode_shifts(kept + [self._hc(pts[-1][0])], st)
            st_v = ModelState(st.specs, shifts, st.force_delay_s, st.free, None)
            if fixed_n is None:
                n0 = pts[-1][0]
                pts = search(st_v, np.round(np.arange(max(HC_N_RANGE[0], n0 - 0.3),
                                                      min(HC_N_RANGE[1], n0 + 0.3) + 1e-9, 0.05), 4))
        return pts, st_v

    def _cv_per_fold(self, terms_of_fold, st, delays=None, shifts=None):
        """Held-out residuals where fold k uses ``terms_of_fold(k)`` (delay ``delays[k]``, shift ``shifts[k]``).

        One column build and one set of per-fold Gram matrices per distinct
        (terms, delay, shift), so folds that chose the same nonlinear parameters share them.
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
                    states[(d, sk)] = e.state_arrays(st, delay=d, shift=None if sk is None else shifts[sk])
                xe, xd, xdd = states[(d, sk)]
                A = e.columns(terms, xe, xd, xdd)
                built[key] = (A,) + e.grams(A, e.y, e.slices)[:2]
            A, G, b = built[key]
            th = e.solve(G.sum(0) - G[k], b.sum(0) - b[k])
            res[sl] = e.y[sl] - A[sl] @ th
        return res

    def _fit_all(self, terms, st):
        e = self.eng
        xe, xd, xdd = e.state_arrays(st)
        A = e.columns(terms, xe, xd, xdd)
        th = e.solve(A.T @ A, A.T @ e.y)
        return th, A @ th

    def _hunt_crossley(self, st, current, model_terms, how):
        others = list(model_terms)
        rep_names = [t.name for t in others if t.name in ("stiffness", "damping")]
        variants = [("added", others, [])]
        if rep_names:
            variants.append((f"replaces {' and '.join(rep_names)}", [t for t in others if t.name not in rep_names],
                             rep_names))
        n_ep = len(self.prep.episodes)
        fixed = how[0] == "fixed"
        results = []
        for vname, kept, reps in variants:
            soft = _soft_contact([t.name for t in kept] + ["hunt_crossley"])
            pts, st_v = self._hc_search(kept, st, how[1] if fixed else None, refine_shifts=soft)
            res = self._cv_per_fold(lambda k: kept + [self._hc(pts[k][0])], st_v)
            n_all = float(np.clip(pts[-1][0], 0.5, 4.0))
            term = self._hc(round(n_all, 3))
            model = T.Model(kept + [term])
            theta, pred = self._fit_all(model.terms, st_v)
            free = set(st.free) | ({"hunt_crossley"} if not fixed else set())
            if soft:
                free.discard("contact_position")
            ns = ModelState(specs=[t.spec for t in kept] + [term.spec], contact_shift_m=st_v.contact_shift_m,
                            force_delay_s=st.force_delay_s, free=tuple(sorted(free)),
                            rest_position_m=None if soft else st.rest_position_m)
            extra = {"n": n_all}
            extra_u = {"n": "1"}
            notes = []
            if not fixed and (n_all <= HC_N_RANGE[0] + 1e-6 or n_all >= HC_N_RANGE[1] - 1e-6):
                notes.append(f"n at the end of its search range [{HC_N_RANGE[0]:g}, {HC_N_RANGE[1]:g}]")
            n_extra = 2 + (0 if fixed else 1) - sum(T.parse_spec(r).n_params for r in reps)
            if st_v is not st:
                d = _as_episode_array(st_v.contact_shift_m, n_ep) - _as_episode_array(st.contact_shift_m, n_ep)
                extra["contact_shift_m"] = float(np.median(d)) if n_ep else 0.0
                extra_u["contact_shift_m"] = "m"
                if n_ep:
                    notes.append(f"contact point of each episode refined against the loading curve: moved "
                                 f"{np.min(d) * 1e3:+.3f} to {np.max(d) * 1e3:+.3f} mm (median "
                                 f"{np.median(d) * 1e3:+.3f} mm); a power-law force rises from zero slope, so its "
                                 "force step shows late")
                n_extra += n_ep      # one contact point per episode
            cand = self._finish(current, "hunt_crossley", term.spec, "hunt_crossley", vname, reps, res, theta, pred,
                                model, ns, extra, extra_u, term.params, n_extra, notes)
            results.append(cand)
        best = min(results, key=lambda c: c.rms_error_N)
        for c in results:
            if c is not best:
                best.other_variant = {"variant": c.variant, "rms_error_N": c.rms_error_N, "reduction": c.reduction,
                                      "parameters": c.parameters}
        return best

    def _delay_search(self, terms, st, fixed_d=None):
        """Sensor delay d (absolute, s) per fold and for all data: grid over [−20, 100] ms, refined."""
        e = self.eng
        if fixed_d is not None:
            return [(float(fixed_d),)] * (e.K + 1)
        sub = e.sub
        y_s = e.y[sub]
        cols = list(range(sum(t.n_params for t in terms)))

        def evaluate(pt):
            xe, xd, xdd = e.state_arrays(st, where=sub, delay=pt[0])
            A = e.columns(terms, xe, xd, xdd)
            G, b, yy = e.grams(A, y_s, e.sub_slices)
            return e.train_sse(G, b, yy, cols)

        step = max(self.prep.dt_s, 0.002)
        grid = np.arange(DELAY_RANGE_S[0], DELAY_RANGE_S[1] + 1e-12, step)
        return _grid_search(e, evaluate, [grid])

    def _force_delay(self, st, current, model_terms, how):
        fixed = how[0] == "fixed"
        pts = self._delay_search(model_terms, st, how[1] if fixed else None)
        delays = [p[0] for p in pts]
        res = self._cv_per_fold(lambda k: model_terms, st, delays)
        d_all = delays[-1]
        free = tuple(sorted(set(st.free) | ({"force_delay"} if not fixed else set())))
        ns = ModelState(specs=list(st.specs), contact_shift_m=st.contact_shift_m, force_delay_s=d_all, free=free,
                        rest_position_m=st.rest_position_m)
        theta, pred = self._fit_all(model_terms, ns)
        model = T.Model(model_terms)
        notes = []
        if d_all < 0:
            notes.append("d < 0: the position lags the force (a delayed encoder?), not the force sensor")
        spec = f"force_delay(d={d_all:.4g})"
        return self._finish(current, "force_delay", spec, "force_delay", "state shifted by d", [], res, theta, pred,
                            model, ns, {"force_delay_s": d_all}, {"force_delay_s": "s"}, [],
                            0 if fixed else 1, notes)


def _rank(eng: _Engine, cands: list, noise: float) -> list:
    """Best first by held-out error; candidates tied with the best go by fewer extra parameters."""
    if not cands:
        return []
    order = sorted(cands, key=lambda c: c.rms_error_N)
    best = order[0]
    tied = [c for c in order if c is best or _tied(eng, c, best, noise)]
    rest = [c for c in order if all(c is not t for t in tied)]
    tied.sort(key=lambda c: (c.n_extra, c.rms_error_N))
    return tied + rest


def _indistinguishable(diag: _Diagnoser, ranked: list) -> list:
    eng = diag.eng
    meaningful = [c for c in ranked if c.significant and c.reduction >= 0.05][:6]
    out = []
    for i, a in enumerate(meaningful):
        for b in meaningful[i + 1:]:
            if not _tied(eng, a, b, diag.prep.noise_floor_N):
                continue
            z = eng.paired_z(a.residual, b.residual)
            ca, cb = a.contribution, b.contribution
            den = float(np.std(ca) * np.std(cb))
            corr = float(np.mean((ca - ca.mean()) * (cb - cb.mean())) / den) if den > 0 else 0.0
            if abs(corr) >= 0.9:
                da = _cand_dependence(diag, a)
                db = _cand_dependence(diag, b)
                out.append(Indistinguishable(a.effect, b.effect, a.rms_error_N, b.rms_error_N, z, corr,
                                             _advice(a.effect, b.effect, da, db)))
    return out


def _cand_dependence(diag: _Diagnoser, c: Candidate) -> set:
    if c.kind == "force_delay":
        return {"x", "v", "a"}
    if c.kind == "contact_position":
        return set()
    return _dependence(T.parse_spec(c.spec), diag.x0, diag.v0, diag.a0)


def _phase_spans(prep: Prepared, eng: _Engine, fit: Fit):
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


def _phase_summary(prep: Prepared, eng: _Engine, fit: Fit):
    out = []
    for code, name in enumerate(PHASES):
        if code == _FREE:
            m = prep.free_mask
            n = int(m.sum())
            rms = _rms(prep.f[m]) if n else float("nan")
        else:
            m = eng.phase == code
            n = int(m.sum())
            rms = _rms(fit.residual[m]) if n else float("nan")
        if n:
            out.append({"name": name, "label": PHASE_LABELS[name], "n": n, "duration_s": n * prep.dt_s,
                        "rms_error_N": rms})
    return out


def _findings(summary, fit: Fit, noise: float) -> list:
    contact = [p for p in summary if p["name"] != "free_motion" and p["n"] >= 20]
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


def _largest_spans(prep: Prepared, eng: _Engine, fit: Fit, k=5, window_s=0.1):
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


def _recommend(ranked, fit: Fit, noise: float):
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
    dg = _Diagnoser(prep, folds, progress)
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
    ranked = _rank(dg.eng, cands, prep.noise_floor_N)
    prog("ranking and phases", None)
    noise = prep.noise_floor_N
    summary = _phase_summary(prep, dg.eng, fit)
    rec, rec_text = _recommend(ranked, fit, noise)
    return Diagnosis(
        prepared=prep, fit=fit, noise_floor_N=noise, phase_spans=_phase_spans(prep, dg.eng, fit),
        phase_summary=summary, findings=_findings(summary, fit, noise),
        largest_spans=_largest_spans(prep, dg.eng, fit), candidates=ranked,
        indistinguishable=_indistinguishable(dg, ranked), recommendation=rec, recommendation_text=rec_text,
        steps=steps, base_fit=base_fit, folds=dg.eng.K,
    )


def fit_base_lstsq(prep: Prepared, model: Sequence[str] = T.BASE_TERMS):
    """One least-squares fit of ``model`` on the contact samples (the floor for benchmarks)."""
    m = T.Model(list(model))
    i = prep.contact_idx
    A = m.regressors(prep.x_e[i], prep.xd[i], prep.xdd[i])
    theta, *_ = np.linalg.lstsq(A, prep.f[i], rcond=None)
    return theta
