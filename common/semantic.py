"""Semantic checks of decoded messages: well-formed is not yet plausible (issue 13).

:func:`common.wire.decode` guarantees types, finiteness and the documented
ranges of each field. It cannot know that a ``params`` message names the
terms the slave was asked to estimate, that a contact position lies inside
the arm's workspace, or that a sequence number of 2^63−1 after 41 352 is not
the next command but a number that would make every later one look old. The
cores (slave/servo.py, master/core.py, master/vision.py) call these checks
after decoding and before anything acts; a refusal is a :class:`Refusal`
with a fault code of its own (below), which the node counts in its
:class:`common.wire.RejectCounter` next to the wire faults and logs at most
once a second per key. Nothing here raises on a bad message.

Plain code: time is an argument; no clock, no I/O.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from . import wire
from .terms import Model

# fault codes of semantic refusals (wire faults are in common.wire.FAULTS)
IMPLAUSIBLE = "implausible"    # a value outside what the physics or the link allows (contact outside the workspace)
SEQ_JUMP = "seq_jump"          # a number jumps further above the last accepted one than the sender can count
MODEL_MISMATCH = "model_mismatch"  # params of terms other than those asked for, or the wrong number of parameters
BAD_TERM = "bad_term"          # a term spec the term library refuses (unknown, out of range, too long)
SEQ_RESYNC = "seq_resync"      # an older stream took over a silent sequence (StepGuard.older): counted, then taken

SEMANTIC_FAULTS = (IMPLAUSIBLE, SEQ_JUMP, MODEL_MISMATCH, BAD_TERM, SEQ_RESYNC)

#: a state sequence number may run ahead of the last accepted one by this much plus the rate below x the time since
#: (a slave sends states at most at its loop rate, 1 kHz; 2 kHz leaves room for a burst after a queue)
STATE_SEQ_MAX_STEP = 256
STATE_SEQ_MAX_RATE_HZ = 2000.0
#: the same for commands at the slave (a master commands at most at its loop rate, 1 kHz)
CMD_SEQ_MAX_STEP = 256
CMD_SEQ_MAX_RATE_HZ = 2000.0
#: takeover of a ratcheted sequence (StepGuard.older): the accepted stream silent this long, s, and this many values
#: in a row of one older, consistent stream. Commands and states come at 100 Hz (master cmd_rate_hz, slave
#: state_rate_hz): 16 of them are 0.16 s; 0.5 s of silence is 5 slave watchdogs (0.1 s) and the master's "no state"
#: alarm (0.5 s), so a live sender (accepted at least every 10 ms) is never taken over. A candidate not extended for
#: TAKEOVER_GAP_S (10 legitimate periods) makes room for another.
SEQ_TAKEOVER_S = 0.5
SEQ_TAKEOVER_N = 16
SEQ_TAKEOVER_GAP_S = 0.1
#: the same for model ids: a master re-publishes its model once a second (master/node.py), so three of its
#: announcements in a row (equal ids extend the stream) after 3 s with no id accepted take the guard over; a
#: candidate not extended for 2.5 s (two announcements missed) makes room for another
MODEL_TAKEOVER_S = 3.0
MODEL_TAKEOVER_N = 3
MODEL_TAKEOVER_GAP_S = 2.5
#: model ids: one per model change; a person or the live diagnosis changes the model a few times a minute
MODEL_ID_MAX_STEP = 16
MODEL_ID_MAX_RATE_HZ = 10.0
#: jitter of the clocks compared (master clock vs an answer time built from it), s
CLOCK_SLACK_S = 0.05
#: a contact may be reported this far outside the servo's workspace (the detector's position estimate lags), m
WORKSPACE_SLACK_M = 0.01


class Refusal(NamedTuple):
    """A decoded message refused for its content: counted like a :class:`common.wire.WireError`."""

    fault: str
    detail: str

    def __str__(self) -> str:
        return f"{self.fault}: {self.detail}"


class StepGuard:
    """A counter that may only step forward by a bounded amount: ``max_step + max_rate_hz × elapsed``.

    "Greater than the last one" alone lets one message carrying 2^63−1 make
    every later legitimate number look old, for good. With the bound, a jump
    the sender cannot have counted is refused (and leaves the last accepted
    value alone), while a real gap (messages lost in a cut, a link whose delay
    dropped) is accepted as soon as the time since the last accepted value
    covers it: the bound grows at ``max_rate_hz``, above every legitimate
    sender's rate, so a stream refused once catches up by itself. The
    answered command of a ``state`` (``cmd_seq``) is guarded the same way: one
    state answering the newest command would trim the master's table of
    commands sent and its model history for a whole round trip. A restarted
    sender (its liveliness token reappeared) starts again: :meth:`reset`.

    A *flood* is not stopped by the bound: a peer that may publish on the key
    can step up by the bound message after message and ratchet ``last`` past
    the legitimate sender's numbers, which are then all refused as old. Without
    the sender's identity (mTLS + ACL, docs/security.md) such a peer wins while
    it floods; what the guard ensures is that it does not win *for good*
    (issue 13): the values refused as not newer go to :meth:`older`, which
    follows the one consistent stream among them (strictly increasing, bounded
    steps; with ``repeats``, equal values extend it too) and re-anchors
    ``last`` on it once it has ``takeover_n`` values in a row *and* no value
    was accepted for ``takeover_s`` (the flood stopped). A live sender is
    accepted more often than that, so an old stream (a replayed recording, a
    run reordered by the link) never takes it over; a single outlier never
    has ``takeover_n`` values. ``takeover_s=None``: no takeover.
    """

    def __init__(self, name: str, max_step: int, max_rate_hz: float, takeover_s: float | None = None,
                 takeover_n: int = SEQ_TAKEOVER_N, takeover_gap_s: float = SEQ_TAKEOVER_GAP_S,
                 repeats: bool = False):
        self.name = name
        self.max_step = int(max_step)
        self.max_rate_hz = float(max_rate_hz)
        self.takeover_s = None if takeover_s is None else float(takeover_s)
        self.takeover_n = max(2, int(takeover_n))
        self.takeover_gap_s = float(takeover_gap_s)
        self.repeats = bool(repeats)
        self.last: int | None = None
        self.last_t = 0.0
        self.accepted_t: float | None = None  # when a value was last accepted (changed or not)
        self._cand: tuple[int, float, int] | None = None  # the older stream followed: (last value, its time, count)
        self.resyncs = 0

    def reset(self) -> None:
        self.last = None
        self._cand = None

    def check(self, t_s: float, value: int) -> Refusal | None:
        """None if ``value`` may follow the last accepted value at ``t_s``, else the refusal (nothing changes)."""
        if self.last is None:
            return None
        bound = self.max_step + self.max_rate_hz * max(0.0, t_s - self.last_t)
        if value - self.last > bound:
            return Refusal(SEQ_JUMP, f"{self.name}={value} jumps {value - self.last} above the last accepted "
                                     f"{self.last}, at most {bound:.0f} after {max(0.0, t_s - self.last_t):.3f} s")
        return None

    def accept(self, t_s: float, value: int) -> None:
        """``value`` was accepted at ``t_s``. The time counts from when the value last *changed*: a number that
        stands still (the command a holding slave answers during a cut) lets the bound grow meanwhile."""
        if self.last is None or value != self.last:
            self.last = int(value)
            self.last_t = t_s
        self.accepted_t = t_s

    def older(self, t_s: float, value: int) -> Refusal | None:
        """``value`` (not above ``last``) was refused as not newer at ``t_s``. None: it stays refused. A
        :class:`Refusal` (``seq_resync``, to count): ``value`` takes over, the guard is re-anchored on it and the
        caller takes the message as the newest."""
        if self.takeover_s is None or self.last is None:
            return None
        value = int(value)
        if self.repeats and value == self.last:
            self.accepted_t = t_s  # the accepted value again (a model re-published): its sender is alive
            return None
        c = self._cand
        if c is not None:
            step = value - c[0]
            bound = self.max_step + self.max_rate_hz * max(0.0, t_s - c[1])
            if (step > 0 or (self.repeats and step == 0)) and step <= bound:
                c = (value, t_s, c[2] + 1)
            elif t_s - c[1] > self.takeover_gap_s:
                c = (value, t_s, 1)  # the one followed went quiet: follow this one
            else:
                return None  # a value of neither stream: refused as it is
        else:
            c = (value, t_s, 1)
        self._cand = c
        silent = self.accepted_t is None or t_s - self.accepted_t >= self.takeover_s
        if c[2] < self.takeover_n or not silent or value >= self.last:
            return None
        was, quiet = self.last, (math.inf if self.accepted_t is None else t_s - self.accepted_t)
        self.last, self.last_t, self.accepted_t, self._cand = value, t_s, t_s, None
        self.resyncs += 1
        return Refusal(SEQ_RESYNC, f"{self.name}: {c[2]} values in a row from {value} below the last accepted {was}, "
                                   f"none accepted for {quiet:.2f} s: following them (a flood stopped?)")


def state_problem(msg: dict, servo) -> tuple[str, str] | None:
    """A decoded ``state`` the master must not act on, as (fault, detail), or None.

    ``servo`` is the slave's servo design the master believes
    (:class:`common.control.ServoParams`): a contact position outside its
    workspace cannot have been measured (issue 13, item 3: −0.5 m moved the
    virtual object half a metre into the hand: 200.7 N).
    """
    cp = msg.get("contact_position_m")
    lo, hi = servo.workspace_m
    if cp is not None and not (lo - WORKSPACE_SLACK_M <= cp <= hi + WORKSPACE_SLACK_M):
        return IMPLAUSIBLE, f"state.contact_position_m={cp!r} outside the workspace [{lo:g}, {hi:g}] m"
    return None


def params_problem(msg: dict, expected: Model, arm_mass_kg: float, dt_sub_s: float) -> tuple[str, str] | None:
    """A decoded ``params`` (of the current model id) the master must not use, as (fault, detail), or None.

    * the terms must be exactly those the slave was asked to estimate
      (``expected``): an unknown or repeated term, or another model, never
      reaches the term library inside the loop (issue 13, item 2);
    * one value per parameter of that model;
    * each value within its term's physical bounds (masses, stiffnesses,
      dampings >= 0, ``Term.bounds``);
    * the virtual model must stay integrable: the master's virtual
      environment (``common.physics``, semi-implicit Euler with sub-step h)
      is stable for ω·h < 2 with ω² = k / (M_arm + m); the check asks for
      ω·h <= 1 (k <= (M + m)/h²: 4.8e6 N/m for the paper's 1 kg arm and
      h = 0.5 ms) and the same margin for the damping (b·h/(M + m) <= 1). A
      stiffness beyond it (1e7 N/m in the issue: 71 N) would blow the
      virtual model up, not describe an environment.
    """
    terms = msg["terms"]
    if list(terms) != expected.specs:
        shown = ", ".join(str(t)[:24] for t in terms[:6])
        return MODEL_MISMATCH, f"params.terms [{shown}] are not the model asked for [{', '.join(expected.specs)}]"
    theta = msg["theta"]
    if len(theta) != expected.n_params:
        return MODEL_MISMATCH, f"params.theta has {len(theta)} values, the model has {expected.n_params} parameters"
    values = dict(zip(expected.param_names, theta))
    for name, (lo, hi), v in zip(expected.param_names, expected.bounds(), theta):
        if not (lo <= v <= hi) or not math.isfinite(v):
            return IMPLAUSIBLE, f"params {name}={v!r} outside its physical range [{lo:g}, {hi:g}]"
    m_total = arm_mass_kg + max(0.0, values.get("mass", 0.0))
    if m_total > 0 and dt_sub_s > 0:
        k_max = m_total / dt_sub_s ** 2
        b_max = m_total / dt_sub_s
        if values.get("stiffness", 0.0) > k_max:
            return IMPLAUSIBLE, (f"params stiffness={values['stiffness']:.3g} N/m above {k_max:.3g} N/m, what the "
                                 f"virtual model integrates stably")
        if values.get("damping", 0.0) > b_max:
            return IMPLAUSIBLE, (f"params damping={values['damping']:.3g} N·s/m above {b_max:.3g} N·s/m, what the "
                                 f"virtual model integrates stably")
    return None


def checked_model(terms) -> Model:
    """The model of a list of term specs that can go on the wire, or ValueError (one line) naming what is wrong."""
    terms = list(terms)
    if len(terms) > wire.MAX_MODEL_TERMS:
        raise ValueError(f"a model has at most {wire.MAX_MODEL_TERMS} terms, got {len(terms)}")
    model = Model(terms)  # each spec checked by common.terms.parse_spec: finite, in range, <= 64 characters
    if model.n_params > wire.MAX_PARAMS:
        raise ValueError(f"a model has at most {wire.MAX_PARAMS} parameters, got {model.n_params}")
    return model
