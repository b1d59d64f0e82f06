"""The slave's decision core: command intake, safety, servo, contact, SALS.

Plain code, no clock and no I/O: the node (``slave/node.py``) or the
lock-step simulator feeds it decoded messages and sensor readings with their
times, and sends what it returns. One :class:`SlaveController` per arm.

Per servo period (:meth:`step`):

1. watchdog: no command for longer than ``watchdog_s`` -> hold position with
   a reduced force limit, state says ``"hold"``; resumes on a *fresh* command
   (sequence number above every one seen, and not late: see below), never on
   a stale one;
2. PD tracking of the command through :class:`common.control.ServoLaw`
   (workspace clamp, rate limit, force limit);
3. contact detection from the force step (section 3.1) -> contact position;
4. SALS, eqs. (6)-(10), on matched-filtered (x_e, ẋ_e, ẍ_e, f_c) while in
   contact, window N samples.

Late commands (a backlog released by the link). The sequence number rejects
duplicates, reordering and replays of old commands, but not a queue that held
the master's commands during a cut and releases them all at once when the link
returns: those are numbered above everything seen and yet seconds old. No clock
is shared, but the difference ``t_rx - t`` (slave arrival time minus the
master's send time in the message) is the one-way delay plus a constant clock
offset, so its minimum over the commands of one master is the link's *best
transit*; a command whose ``t_rx - t`` exceeds that baseline by more than
``stale_after_s`` (default: the watchdog gap) is *late*: counted in
``late_commands`` and not executed (its sequence number still counts as seen).
The baseline may rise by ``transit_drift`` s per s by itself (clock-rate drift
between the hosts, 10x a quartz's 1e-4) and is re-formed when the master's
liveliness token reappears (``reset_commands``) or when commands have arrived
late without a break for ``rebaseline_s`` (a steady stream on a link whose
delay grew, e.g. a new route; a released backlog arrives in one burst). A
run that began with a sequence takeover (``common.semantic.StepGuard.older``
let an older stream past the sequence check: a replay, when the master is
silent) is rebased to only if at most ``rebaseline_max_s`` late, so a
recording replayed later than that carries its old send times and stays
late. Forged send times (a flood) lower the baseline: every
``trust_after_s`` the baseline is snapshot, a snapshot nothing contradicted
(a late command, a seq jump, a seq far below the last; not a link's own
duplicate or reorder) becomes trusted, those of the last ``trust_keep_s``
are kept, and a command late only against a baseline lowered more than the
tolerance below the highest of them, and on time against it, brings it back.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from common import semantic
from common.control import ServoLaw, ServoParams
from common.filters import MatchedDerivativeFilter
from common.sals import SlidingLeastSquares
from common.terms import Model

from .contact import ContactDetector, ContactParams
from .hal import SensorReading

# products a model change sums per servo period (set_model): 2 of the 55 sums of eight terms over a 1500-sample
# window, ~0.3 ms of the 1 ms period here
MODEL_BUILD_PRODUCTS = 3000


@dataclass
class SalsParams:
    window: int = 1500             # N, samples (1.5 s at 1 kHz)
    filter_hz: float = 20.0        # corner of the matched state-variable filter
    settle_s: float = 0.05         # samples this soon after contact onset are left out
    lag_s: float = 0.05            # samples this close to a release are left out (causal look-ahead)
    estimate_every_s: float = 0.1  # how often the estimate is solved and published
    cond_limit: float = 1e10

    def validate(self, where: str = "sals") -> None:
        if self.window < 1:
            raise ValueError(f"{where}.window must be >= 1, got {self.window}")
        if self.filter_hz <= 0 or self.settle_s < 0 or self.lag_s < 0 or self.estimate_every_s <= 0:
            raise ValueError(f"{where}: filter_hz, estimate_every_s must be > 0 and settle_s, lag_s >= 0")


@dataclass
class SlaveParams:
    servo: ServoParams = field(default_factory=ServoParams)
    contact: ContactParams = field(default_factory=ContactParams)
    sals: SalsParams = field(default_factory=SalsParams)
    watchdog_s: float = 0.1        # longest gap between commands before holding
    force_range_N: float = 100.0   # force sensor range: readings at it are saturated, not used by SALS
    outlier_N: float = 2.0         # a sample this far from the median of its neighbours is an outlier for SALS
    model: tuple[str, ...] = ("mass", "damping", "stiffness")
    stale_after_s: float | None = None  # a command this much later than the best transit is late (None: watchdog_s)
    transit_drift: float = 1e-3    # s per s the best-transit baseline may rise by itself (clock-rate drift)
    rebaseline_s: float = 2.0      # late commands arriving without a break this long: the link's delay grew
    rebaseline_max_s: float = 5.0  # ... by at most this much: commands later still (a replayed recording) stay late
    trust_after_s: float = 0.2     # a baseline that stood this long with nothing contradicting it is trusted
    trust_keep_s: float = 60.0     # trusted baselines of this long back are kept to come back to (the highest)


def _specs(terms) -> list:
    """The term specs as a Model writes them (``hunt_crossley`` -> ``hunt_crossley(n=1.5)``), or as given."""
    try:
        return list(Model(list(terms)).specs)
    except ValueError:
        return list(terms)


class SlaveController:
    def __init__(self, params: SlaveParams, dt_s: float):
        self.p = params
        self.dt = dt_s
        self.servo = ServoLaw(params.servo, dt_s)
        self.contact = ContactDetector(params.contact, dt_s)
        self.filter = MatchedDerivativeFilter(params.sals.filter_hz, dt_s)
        sp = params.sals
        self._lag_n = int(round(sp.lag_s / dt_s))
        self._settle_n = int(round(sp.settle_s / dt_s))
        self._pipe: deque = deque()
        self._run = 0  # consecutive in-contact samples
        # raw (filtered) samples of the SALS window, kept so a new term set can be
        # summed at once when the model changes (diagnosis issue, live path)
        self._raw: deque = deque(maxlen=sp.window)
        self._model_build = None  # (model, model_id, SumBuild, sals_samples when it started): a change under way
        self.model_switches = 0
        self.model_id = 0
        self.model_error = ""
        self._accepted: dict[str, float] = {}  # last accepted value of each parameter, by name
        self.set_model(Model(params.model), model_id=0)
        # command bookkeeping
        self.last_seq = -1            # highest command seq seen (replays/reorders below it are ignored)
        # bounded steps (common/semantic.py): one cmd.seq or model_id of 2^63-1 must not make every later one old
        # ... nor a flood of them for good: an older consistent stream takes a silent guard over (StepGuard.older)
        self._seq_guard = semantic.StepGuard("cmd.seq", semantic.CMD_SEQ_MAX_STEP, semantic.CMD_SEQ_MAX_RATE_HZ,
                                             takeover=True)
        self._model_guard = semantic.StepGuard("model.model_id", semantic.MODEL_ID_MAX_STEP,
                                               semantic.MODEL_ID_MAX_RATE_HZ, takeover=True,
                                               takeover_n=semantic.MODEL_TAKEOVER_N,
                                               takeover_accepted=semantic.MODEL_TAKEOVER_ACCEPTED,
                                               takeover_behind=0, repeats=True)
        self._model_guard.accept(0.0, 0)
        self._model_renumber = False  # a new master numbers its models again: its next model id is taken as it is
        self.model_renumbered = False  # the model screened last is to be applied though its id is not above ours
        self.refusals: list[semantic.Refusal] = []  # drained by the node into its RejectCounter
        self.applied_seq = -1
        self.applied_t: float | None = None
        self._pending: tuple[int, float, float, float] | None = None  # (seq, x, xd, arrival time)
        self.last_cmd_rx_t: float | None = None
        self.watchdog = "idle"
        self.stale_commands = 0
        self.watchdog_trips = 0
        # freshness of commands: best transit t_rx - t seen from this master (see the module docstring)
        self._transit_base: float | None = None
        self._transit_base_t = 0.0
        self._late_since: float | None = None
        self._late_last = 0.0
        # baselines that stood trust_after_s with nothing contradicting them (a late command, a seq jump, a
        # number far below the last: see _contradicted), as (trusted at, base, its time), those of the last
        # trust_keep_s and the newest; the snapshot waiting for that (taken every trust_after_s); the first baseline
        # (the one to come back to while none is trusted); when the baseline was last contradicted; when a
        # sequence takeover last let an older stream in. A flood's forged send times lower the baseline, not these.
        self._trusted: deque = deque()
        self._snap: tuple[float, float, float] | None = None  # (taken at, base, its time)
        self._first: tuple[float, float] | None = None
        self._contra_t = -math.inf
        self._resync_t = -math.inf
        self.transit_restores = 0
        self.late_commands = 0
        self.transit_rebases = 0
        self.last_late_s = 0.0  # how late the newest late command was, s
        # outputs
        self.x = 0.0
        self.f = 0.0
        self.motor_N = 0.0
        self._next_estimate_t = 0.0
        self._params_dirty = False
        self.sals_samples = 0
        self.sensor_faults = 0
        self.saturated = 0
        self.outliers = 0
        self._recent_f: deque = deque(maxlen=5)
        self._last_step_t: float | None = None
        self.gaps = 0  # periods skipped (the process stalled past the loop's catch-up): filters started afresh

    # ---- model ----------------------------------------------------------------
    def set_model(self, model: Model, model_id: int) -> None:
        """Switch SALS to a new term set without waiting a whole window: its sums are formed from the raw window.

        Formed all at once that took 17 ms of the servo period for eight terms over a full window (a stall that a
        busy machine turned into ~200 missed periods while the loop caught up, CI 12-25), so they are formed a few
        sums a period (:data:`MODEL_BUILD_PRODUCTS` products; ~30 periods for eight terms) while the current model
        goes on, and the model switches in the period its last sum is formed, with the samples that came
        meanwhile added (the state ``from_samples`` gives at once). With no raw window yet it switches now. A
        newer ``set_model`` replaces one still forming."""
        sp = self.p.sals
        if self._raw:
            raw = np.asarray(self._raw, dtype=float)
            rows = model.regressors(raw[:, 0], raw[:, 1], raw[:, 2])
            build = SlidingLeastSquares.build_from_samples(rows, raw[:, 3], sp.window, cond_limit=sp.cond_limit)
            self._model_build = (model, int(model_id), build, self.sals_samples)
        else:
            self._model_build = None
            self._switch_model(model, model_id, SlidingLeastSquares(model.n_params, sp.window,
                                                                     cond_limit=sp.cond_limit))

    @property
    def model_forming(self) -> bool:
        """A model change is under way (its sums are being formed)."""
        return self._model_build is not None

    @property
    def model_id_target(self) -> int:
        """The id of the model being formed, else of the current one: what a newer model must be newer than."""
        return self._model_build[1] if self._model_build is not None else self.model_id

    def _switch_model(self, model: Model, model_id: int, sals: SlidingLeastSquares) -> None:
        self.model = model
        self.model_id = int(model_id)
        self.sals = sals
        self._params_dirty = True
        self.model_switches += 1

    def _form_model(self) -> None:
        """One period's share of a model change (``set_model``)."""
        model, model_id, build, n0 = self._model_build
        if not build.step(max(1, MODEL_BUILD_PRODUCTS // max(1, build.n_samples))):
            return
        sals = build.result
        new = self.sals_samples - n0  # each sample SALS took went into the raw window too
        if new >= len(self._raw):  # more samples came than the window holds (a tiny window): form it again
            self.set_model(model, model_id)
            return
        self._model_build = None
        for xe, xd, xdd, ff in list(self._raw)[len(self._raw) - new:]:
            sals.update(model.row(xe, xd, xdd), ff)
        self._switch_model(model, model_id, sals)

    def screen_model(self, t_s: float, msg: dict) -> Model | None:
        """Check a decoded ``model`` message when it arrives: the new ``Model`` to apply, or None (not newer than
        the current one, a model_id jump, or a term this slave cannot build: refused, counted, said why).

        The node screens every arrival, so the id guard sees the whole stream (a legitimate burst of changes
        steps by one each), and only screened models wait in its rate gate (``slave.model_gate``)."""
        mid = int(msg["model_id"])
        self.model_renumbered = False
        if self._model_renumber and (mid != self.model_id or _specs(msg["terms"]) != list(self.model.specs)):
            # a restarted master's model, whatever its id: also one of the same id with other terms (two masters
            # with their own --model, or their scenario's model at id 0, both number from the start)
            self._model_renumber = False
            self._model_guard.reset()
            self.model_renumbered = mid <= self.model_id_target
        elif mid <= self.model_id_target:
            if self._model_renumber:
                self._model_renumber = False  # the restarted master announced the model already estimated
            resync = self._model_guard.older(t_s, mid)
            if resync is None:
                return None
            # a flood of model ids stopped and the master's own (re-published once a second) took the guard over
            self._refuse(resync)
            self.model_renumbered = True
        why = self._model_guard.check(t_s, mid)
        if why is not None:
            self._refuse(why)
            return None
        self._model_guard.accept(t_s, mid)
        try:
            model = Model(list(msg["terms"]))
        except ValueError as e:
            self.model_error = f"model {mid} refused: {e}"[:200]
            self._refuse(semantic.Refusal(semantic.BAD_TERM, self.model_error))  # counted by the node, by fault
            self._params_dirty = True
            return None
        self.model_error = ""
        return model

    def on_model(self, t_s: float, msg: dict) -> bool:
        """A decoded ``model`` message, screened and applied at once (the lock-step loop): switch terms, or keep
        the current model and say why."""
        model = self.screen_model(t_s, msg)
        if model is None:
            return False
        self.set_model(model, int(msg["model_id"]))
        return True

    def reset_commands(self) -> None:
        """A (re)started master: its sequence numbers start again from 0.

        Call when the master's liveliness token appears. Until a fresh command
        arrives the watchdog keeps holding.
        """
        self.last_seq = -1
        self._seq_guard.reset()
        self._model_renumber = True
        self._pending = None
        self._transit_base = None  # its clock is another one: form the baseline again
        self._late_since = None
        self._trusted.clear()
        self._snap = self._first = None
        self._resync_t = -math.inf

    # ---- commands -------------------------------------------------------------
    def on_command(self, t_s: float, msg: dict) -> bool:
        """A decoded ``cmd`` message arrived at t_s. Returns False if stale."""
        seq = int(msg["seq"])
        if seq <= self.last_seq:
            if self.last_seq - seq > semantic.CMD_SEQ_MAX_STEP:
                # far below the last: not a duplicate or a reorder but a stream the sequence was ratcheted past
                # (a flood), or a replay; a plain duplicate or reorder contradicts nothing
                self._contra_t = t_s
            resync = self._seq_guard.older(t_s, seq)
            if resync is None:
                self.stale_commands += 1
                return False
            self._refuse(resync)  # a flood that ratcheted the sequence stopped: the older stream is followed
            self._resync_t = t_s
        else:
            why = self._seq_guard.check(t_s, seq)
            if why is not None:  # refused before it counts as seen: the next legitimate command is still fresh
                self._contra_t = t_s
                self._refuse(why)
                return False
            self._seq_guard.accept(t_s, seq)
        self.last_seq = seq  # a late command is still seen: anything numbered below it is older still
        t_sent = msg.get("t")
        if t_sent is not None and not self._fresh(t_s, float(t_sent)):
            self._contra_t = t_s
            self.late_commands += 1
            return False
        self.last_cmd_rx_t = t_s
        self._pending = (seq, float(msg["x_m"]), float(msg["xd_m"]), t_s)
        return True

    def _refuse(self, why) -> None:
        self.refusals.append(why)
        if len(self.refusals) > 1000:  # the node drains every period; bounded if nobody does
            del self.refusals[:500]

    def drain_refusals(self) -> list:
        out, self.refusals = self.refusals, []
        return out

    def _fresh(self, t_rx_s: float, t_sent_s: float) -> bool:
        """Is a command sent at t_sent_s (master clock) and received at t_rx_s (ours) on time?"""
        transit = t_rx_s - t_sent_s  # one-way delay + a constant clock offset
        base = self._transit_base
        if base is not None:
            base += self.p.transit_drift * max(0.0, t_rx_s - self._transit_base_t)
        if base is None or transit <= base:
            self._transit_base, self._transit_base_t = transit, t_rx_s
            self._late_since = None
            self._trust(t_rx_s)
            return True
        lag = transit - base
        limit = self.p.watchdog_s if self.p.stale_after_s is None else self.p.stale_after_s
        if lag <= limit:
            self._late_since = None
            self._trust(t_rx_s)
            return True
        # late only against a baseline lowered below one trusted lately (or, none trusted yet, the first), by more
        # than the tolerance: forged send times (a flood) lowered it and this command is on time for the link as
        # it stood; that baseline comes back. Its drift allowance is capped (2 trust_after_s of drift): an old
        # reference must not accept ever older commands (a backlog) as a run goes on.
        ref = self._trusted[0][1:] if self._trusted else self._first  # the highest of them (see _trust)
        if ref is not None:
            tb = ref[0] + min(self.p.transit_drift * 2 * self.p.trust_after_s,
                              self.p.transit_drift * max(0.0, t_rx_s - ref[1]))
            if tb - base > limit and transit - tb <= limit:
                self._transit_base, self._transit_base_t = tb, t_rx_s  # (with its capped drift, from now)
                self._late_since = None
                self._contra_t = t_rx_s  # the lowered baseline was contradicted: not one to trust
                self.transit_restores += 1
                return True
        if self._late_since is None or t_rx_s - self._late_last > self.p.watchdog_s:
            self._late_since = t_rx_s  # a new run of late commands
        self._late_last = t_rx_s
        # a run that began with a sequence takeover is an older stream let in (a replay, if the master is silent):
        # followed as a slower link only if at most rebaseline_max_s late; any other run (the master's own
        # commands on a new route, or after forged send times lowered the baseline) after rebaseline_s, as before
        took_over = self._resync_t >= self._late_since - self.p.watchdog_s
        if t_rx_s - self._late_since >= self.p.rebaseline_s and (lag <= self.p.rebaseline_max_s or not took_over):
            # late without a break for rebaseline_s: not a burst from a queue but a link that is slower now
            self._transit_base, self._transit_base_t = transit, t_rx_s
            self._late_since = None
            self._trusted.clear()
            self._snap = None  # the new baseline is the one to trust or come back to
            self._first = (transit, t_rx_s)
            self.transit_rebases += 1
            return True
        self.last_late_s = lag
        return False

    def _trust(self, t_rx_s: float) -> None:
        """A command was on time: every trust_after_s the snapshot of the baseline taken then becomes a trusted
        one if nothing contradicted it since, and a new snapshot is taken (always: the references stay recent)."""
        if self._first is None:
            self._first = (self._transit_base, self._transit_base_t)
        snap = self._snap
        if snap is not None and t_rx_s - snap[0] < self.p.trust_after_s:
            return
        tr = self._trusted
        if snap is not None and self._contra_t < snap[0]:
            while tr and tr[-1][1] <= snap[1]:
                tr.pop()  # never the highest again before it expires: the first one is the highest
            tr.append((t_rx_s, snap[1], snap[2]))
            while len(tr) > 1 and t_rx_s - tr[0][0] > self.p.trust_keep_s:
                tr.popleft()
        self._snap = (t_rx_s, self._transit_base, self._transit_base_t)

    # ---- servo period -----------------------------------------------------------
    def step(self, t_s: float, reading: SensorReading) -> float:
        """One servo period: reading in, motor force (N) out."""
        if self._model_build is not None:
            self._form_model()
        x = reading.position_m
        f_raw = reading.force_N
        finite = math.isfinite(x) and math.isfinite(f_raw)
        last_t = self._last_step_t
        self._last_step_t = t_s
        if finite and last_t is not None and t_s - last_t > 2.5 * self.dt:
            # the loop skipped periods (a stall longer than its catch-up): every fixed-period filter would read
            # the jump over the gap as a velocity or acceleration spike, so they start again from this sample,
            # the servo from the arm's position, and SALS waits for the filters to settle again
            self.gaps += 1
            self.servo.resume(x)
            self.filter.reset(x, f_raw - self.contact.tare_N)
            self._pipe.clear()
            self._run = -self._settle_n - self._lag_n
        if not finite:
            # a broken reading never reaches the servo, the detector or SALS: hold on the last good one
            self.sensor_faults += 1
            x, f_raw = self.x, self.f + self.contact.tare_N
            if self.watchdog == "ok":
                self.servo.hold()
                self.watchdog = "hold"
            self._pending = None
            self.motor_N = self.servo.step(t_s, x)
            self._run = 0
            return self.motor_N
        if self._pending is not None:
            seq, xm, xdm, t_rx = self._pending
            self._pending = None
            self.servo.set_command(t_s, xm, xdm)
            self.applied_seq = seq
            # cmd_age_s counts from here. A loop catching up after a stall runs periods whose time is behind the
            # clock the command arrived by (up to its 50 ms catch-up); counted from such a period the age would
            # take in time that passed before the command was there, and put the answer after its arrival at the
            # master (a refused state: make test-loaded 12-25, 62 ms). Never before its arrival, then
            self.applied_t = max(t_s, t_rx)
            self.watchdog = "ok"
        elif self.watchdog == "ok" and t_s - self.last_cmd_rx_t > self.p.watchdog_s:
            self.servo.hold()
            self.watchdog = "hold"
            self.watchdog_trips += 1
        motor = self.servo.step(t_s, x)
        self.motor_N = motor
        f, started = self.contact.update(t_s, x, f_raw, self.servo.v_est)
        self.x = x
        self.f = f
        f_sals = f
        if abs(f_raw) >= self.p.force_range_N:
            self.saturated += 1
            self._run = -self._settle_n - self._lag_n  # keep SALS away from the saturated span
        rf = self._recent_f
        if len(rf) == rf.maxlen:
            med = sorted(rf)[2]
            if abs(f - med) > self.p.outlier_N:
                self.outliers += 1
                f_sals = med
        rf.append(f)
        self._sals_step(t_s, x, f_sals)
        return motor

    def _sals_step(self, t_s: float, x: float, f: float) -> None:
        xf, xd, xdd, ff = self.filter.step(x, f)
        c = self.contact
        if c.in_contact and c.located:
            self._run += 1
        elif self._run > 0:
            self._run = 0
        self._pipe.append((xf, xd, xdd, ff))
        if len(self._pipe) > self._lag_n:
            xf, xd, xdd, ff = self._pipe.popleft()
            # the sample that leaves the pipe is lag_n periods old; use it only if the
            # contact has lasted from settle_n before it until now (no onset, no release)
            if self._run > self._lag_n + self._settle_n and c.contact_position_m is not None:
                xe = xf - c.contact_position_m
                self._raw.append((xe, xd, xdd, ff))
                self.sals.update(self.model.row(xe, xd, xdd), ff)
                self.sals_samples += 1
                self._params_dirty = True

    # ---- outgoing -----------------------------------------------------------------
    def state_fields(self, t_s: float) -> dict:
        age = 0.0 if self.applied_t is None else max(0.0, t_s - self.applied_t)
        c = self.contact
        return dict(
            x_s=self.x, xd_s=self.servo.v_est, f_s=self.f, motor_N=self.motor_N,
            cmd_seq=self.applied_seq, cmd_age_s=age, in_contact=c.in_contact,
            contact_position_m=c.contact_position_m, watchdog=self.watchdog, limits=self.servo.limits,
        )

    def final_params(self) -> dict:
        """The current estimate, whether or not it changed (end of a run)."""
        return self._params_message()

    def params_fields(self, t_s: float) -> dict | None:
        """SALS estimate to publish, or None when nothing changed since the last one."""
        if t_s < self._next_estimate_t or not self._params_dirty:
            return None
        self._next_estimate_t = t_s + self.p.sals.estimate_every_s
        self._params_dirty = False
        return self._params_message()

    def _weak_columns(self) -> dict[int, str]:
        """Parameters whose regressor RMS over the window is below the term's excitation level."""
        A = self.sals.normal_equations()[0]
        n = max(1, self.sals.n_samples)
        weak = {}
        for i, (name, a, lim) in enumerate(zip(self.model.param_names, np.diag(A), self.model.excitation())):
            rms = math.sqrt(max(a, 0.0) / n)
            if rms < lim:
                weak[i] = f"{name} (rms {rms:.2g} < {lim:g})"
        return weak

    def _solve_with_held(self, held: dict[int, float]) -> np.ndarray:
        """Eq. (8) with some parameters held at given values: A_ff θ_f = C_f − A_fh θ_h."""
        A, C, _ = self.sals.normal_equations()
        p = len(C)
        free = [i for i in range(p) if i not in held]
        theta = np.zeros(p)
        for i, v in held.items():
            theta[i] = v
        if free:
            h = list(held)
            rhs = C[free] - (A[np.ix_(free, h)] @ theta[h] if h else 0.0)
            theta[free] = np.linalg.solve(A[np.ix_(free, free)], rhs)
        return theta

    def _params_message(self) -> dict:
        """The estimate to publish.

        Parameters whose column is not excited in this window (holding still,
        slow presses for the mass) or whose estimate is implausible are *held*
        at their last accepted value and the others re-solved with them fixed;
        a parameter never accepted yet cannot be held, and then the whole
        estimate is refused. ``reason`` says which were held and why.
        """
        s = self.sals
        model = self.model
        names = model.param_names
        p = model.n_params
        theta = s.estimate()
        reason = s.reason or ""
        held: dict[int, float] = {}
        unknown: set[int] = set()  # held at 0 because never identified: the master keeps its own value
        notes: list[str] = []
        valid = theta is not None
        if valid:
            weak = self._weak_columns()
            for _ in range(p):
                bad = {i: f"{names[i]} = {theta[i]:.3g} implausible" for i in range(p)
                       if names[i] in model.implausible(theta) and i not in held}
                problems = {**{i: f"not enough excitation: {w}" for i, w in weak.items() if i not in held}, **bad}
                if not problems:
                    break
                missing = [names[i] for i in bad if names[i] not in self._accepted]
                if missing:
                    valid = False
                    reason = "; ".join(problems.values()) + f" (no earlier value of {', '.join(missing)} to hold)"
                    break
                for i, why in problems.items():
                    if names[i] in self._accepted:
                        held[i] = self._accepted[names[i]]
                        notes.append(f"{names[i]} held at {held[i]:.3g} ({why})")
                    else:
                        # never identified and not excited now: its term contributes little
                        # in this window (that is what weak excitation means), so leave it out
                        held[i] = 0.0
                        unknown.add(i)
                        notes.append(f"{names[i]} not identified ({why})")
                try:
                    theta = self._solve_with_held(held)
                except np.linalg.LinAlgError:
                    valid = False
                    reason = "singular after holding " + ", ".join(names[i] for i in held)
                    break
            else:
                valid = False
                reason = "no plausible estimate"
            if valid:
                reason = "ok" + ("; " + "; ".join(notes) if notes else "")
                for i in range(p):
                    if i not in held:
                        self._accepted[names[i]] = float(theta[i])
        if self.model_error:
            reason = f"{self.model_error}; {reason}"
        if not valid:
            theta = s.last_valid if s.last_valid is not None else np.zeros(p)
        se = s.standard_errors()
        stderr = [-1.0] * p if se is None else [float(v) if math.isfinite(v) else -1.0 for v in se]
        for i in held:
            stderr[i] = -1.0
        cond = s.condition_number()
        return dict(
            model_id=self.model_id, terms=list(self.model.specs),
            theta=[float(v) if math.isfinite(v) else 0.0 for v in theta], stderr=stderr,
            valid=bool(valid), reason=reason[:200], cond=float(cond) if cond is not None and math.isfinite(cond) else 0.0,
            n_samples=int(s.n_samples), window=int(s.window),
            identified=[bool(valid) and i not in unknown for i in range(p)],
        )
