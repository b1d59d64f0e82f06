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
from collections import deque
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
#: takeover of a ratcheted sequence (StepGuard.older): TAKEOVER_N values in a row of one older, consistent stream
#: with at most TAKEOVER_ACCEPTED values accepted meanwhile: the accepted stream went quiet *relative to* the older
#: one (a flood stopped, or slowed to a trickle), whatever the senders' rates (cmd_rate_hz, state_rate_hz: 0.1 Hz
#: up). A live sender is accepted about once per value of a stream replayed at its own rate, so such a replay
#: (accepted ~15 times per 16 of its values) never takes it over; only one TAKEOVER_N / TAKEOVER_ACCEPTED (8x)
#: faster than the sender, i.e. a flood itself, can (and a replayed command stays late all the same, slave/servo.py).
#: A candidate not extended by the next TAKEOVER_N older values makes room for another. And it must be more than
#: SEQ_TAKEOVER_BEHIND below the last accepted value: a link's own reordering (a copy that overtakes the
#: delay × rate values before it: 10 at 200 Hz over 50 ms, netem's reorder) forms such runs too, and must not make
#: the receiver go back; a ratchet that is to hold the sender off has to run ever further ahead of it.
SEQ_TAKEOVER_N = 16
SEQ_TAKEOVER_ACCEPTED = 2
SEQ_TAKEOVER_BEHIND = 64
#: the same for model ids: a master re-publishes its model once a second (master/node.py): three announcements
#: in a row (equal ids extend the stream) with no id accepted in between take the guard over; none accepted, so that
#: an old model message replayed at the master's own rate never does
MODEL_TAKEOVER_N = 3
MODEL_TAKEOVER_ACCEPTED = 0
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
    ``last`` on it once ``takeover_n`` of its values in a row came with at most
    ``takeover_accepted`` values accepted meanwhile, more than
    ``takeover_behind`` below ``last``: the accepted stream went quiet
    relative to it (the flood stopped or slowed to a trickle), and not by a
    link's own reordering. No
    silence time, so no assumption on the senders' rates. A live sender is
    accepted once per value of an old stream replayed at its own pace, so such
    a replay never takes it over; a single outlier or scattered junk never has
    ``takeover_n`` consistent values. ``takeover=False``: no takeover.
    """

    def __init__(self, name: str, max_step: int, max_rate_hz: float, takeover: bool = False,
                 takeover_n: int = SEQ_TAKEOVER_N, takeover_accepted: int = SEQ_TAKEOVER_ACCEPTED,
                 takeover_behind: int = SEQ_TAKEOVER_BEHIND, repeats: bool = False):
        self.name = name
        self.max_step = int(max_step)
        self.max_rate_hz = float(max_rate_hz)
        self.takeover = bool(takeover)
        self.takeover_n = max(2, int(takeover_n))
        self.takeover_accepted = max(0, int(takeover_accepted))
        self.takeover_behind = max(0, int(takeover_behind))
        self.repeats = bool(repeats)
        self.last: int | None = None
        self.last_t = 0.0
        self.accepted_n = 0  # values accepted so far (changed or not): the clock the takeover counts with
        self._cand: tuple[int, float] | None = None  # the older stream followed: (its last value, its time)
        self._cand_acc: deque = deque(maxlen=self.takeover_n)  # accepted_n when each of its last values came
        self._cand_miss = 0  # older values since it was last extended
        self.resyncs = 0

    def reset(self) -> None:
        self.last = None
        self._cand = None
        self._cand_acc.clear()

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
        self.accepted_n += 1

    def older(self, t_s: float, value: int) -> Refusal | None:
        """``value`` (not above ``last``) was refused as not newer at ``t_s``. None: it stays refused. A
        :class:`Refusal` (``seq_resync``, to count): ``value`` takes over, the guard is re-anchored on it and the
        caller takes the message as the newest."""
        if not self.takeover or self.last is None:
            return None
        value = int(value)
        if self.repeats and value == self.last:
            self.accepted_n += 1  # the accepted value again (a model re-published): its sender is alive
            return None
        c, acc = self._cand, self._cand_acc
        step = None if c is None else value - c[0]
        if step is not None and (step > 0 or (self.repeats and step == 0)) \
                and step <= self.max_step + self.max_rate_hz * max(0.0, t_s - c[1]):
            self._cand_miss = 0  # extends the stream followed
        elif c is None or self._cand_miss >= self.takeover_n:
            acc.clear()  # (none followed, or the one followed went quiet: follow this one)
            self._cand_miss = 0
        else:
            self._cand_miss += 1
            return None  # a value of neither stream: refused as it is
        self._cand = (value, t_s)
        acc.append(self.accepted_n)
        if len(acc) < self.takeover_n or self.accepted_n - acc[0] > self.takeover_accepted \
                or self.last - value <= self.takeover_behind:
            return None
        was, meanwhile = self.last, self.accepted_n - acc[0]
        self.last, self.last_t, self._cand = value, t_s, None
        self.accepted_n += 1
        acc.clear()
        self.resyncs += 1
        return Refusal(SEQ_RESYNC, f"{self.name}: {self.takeover_n} values in a row from {value} below the last "
                                   f"accepted {was}, {meanwhile} accepted meanwhile: following them (a flood stopped?)")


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
