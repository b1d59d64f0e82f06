"""The diagnosis's records: phase names, model state, fits, candidates, the result (dataclasses only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common import terms as T

# phase ids (JSON) and labels (text), in display order
PHASES = ("free_motion", "contact_onset", "loading", "hold", "unloading", "release", "velocity_reversal", "impact")
PHASE_LABELS = {
    "free_motion": "free motion",
    "contact_onset": "contact onset",
    "loading": "loading",
    "hold": "hold",
    "unloading": "unloading",
    "release": "release",
    "velocity_reversal": "velocity reversals",
    "impact": "impact transient",
}
FREE, ONSET, LOAD, HOLD, UNLOAD, RELEASE, REV, IMPACT = range(8)   # impact: not modelled
GUARD = -1  # near contact but not modelled (guard band, x_e <= 0 in an episode)

HC_N_RANGE = (1.0, 3.0)
DELAY_RANGE_S = (-0.02, 0.10)
DELAY_PLAUSIBLE_S = (0.0, 0.10)


# ---------------------------------------------------------------------------
# data classes


@dataclass
class ContactContext:
    """What a ``context`` user term gets besides (x, ẋ, ẍ), per sample: memory effects as plug-ins.

    ``t`` time (s); ``episode`` the contact's index (0, 1, ...); ``t_on`` its
    start (s); ``t_in`` the time since it started (s); ``x_c`` its contact
    position (m). A relaxation term, say, decays with ``t_in``.
    """

    t: np.ndarray
    episode: np.ndarray
    t_on: np.ndarray
    t_in: np.ndarray
    x_c: np.ndarray

    def take(self, where) -> "ContactContext":
        return ContactContext(self.t[where], self.episode[where], self.t_on[where], self.t_in[where], self.x_c[where])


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
    impact_mask: np.ndarray | None = None     # impact transients (ringing after the force step), not modelled
    impact_ms: list = field(default_factory=list)   # impact transient per episode, ms (0: none)
    impact_rms_N: float = 0.0                 # RMS of the ringing (high-pass force) over the transients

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
    recommended_set: list = field(default_factory=list)   # the effects the selection ends on (in order)
    selection: list = field(default_factory=list)         # its steps: {"step": "add"|"drop", "effect", ...}
    selected_fit: Fit | None = None                       # the model with the whole set
    notes: list = field(default_factory=list)             # what the diagnosis decided (contact geometry)

