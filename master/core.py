"""The master's decision core: commands out, corrections in, force reflected.

Plain code: the master node (``master/node.py``) or the lock-step simulator
calls :meth:`MasterController.step` once per local period (1 kHz) with the
handle position, and :meth:`on_state` / :meth:`on_params` when messages
arrive. Nothing here waits on the network: the force reflected to the operator
comes from the virtual model, computed in the same call (eq. 11).

Alignment without clock synchronisation: every command carries a sequence
number and the master remembers when it sent it. Each state message echoes the
last command applied (``cmd_seq``) and how long ago it was applied on the
slave's clock (``cmd_age_s``), so the slave sample answers the master instant
``t_sent(cmd_seq) + cmd_age_s``, and the round trip is
``t_received − t_sent(cmd_seq) − cmd_age_s`` (the slave's own state period
delay included in cmd_age_s).

Memory is bounded whatever the link does: the table of commands sent keeps at
most ``cmd_rate_hz × max_round_trip_s`` entries (200 s, the same span as the
virtual model's history at 1 kHz), trimmed further as answers arrive.

The slave's liveliness (:meth:`on_slave_lost`, :meth:`on_slave_back`, fed by
the node from the slave's token). When the slave is lost (crashed, killed, cut
off), everything the model learnt from it is *stale*: the force reflected to
the operator still comes from the virtual model, with its corrections frozen at
their last values, and ``slave_link`` / ``stale`` say so (the node shows it in
every status line). This is the safe choice for a model that is passive (a
spring-damper-mass environment stores no energy the operator did not put in):
the force does not jump, the operator's hand stays where the model says the
environment is, so the commands stay consistent when the slave comes back;
fading the force out would let a hand pushing on the model fall through it and
command a position deep inside the real object (docs/reliability.md). In
``direct`` mode there is no model, only the last measured force, which is faded
to zero over ``fade_s``. When the slave is back, the model resynchronises
piece by piece: its ``state`` sequence from 0, the geometric correction from
samples taken while the slave tracks (watchdog ``ok``, reference not clamped
or rate limited), the contact position from the slave's new contact detection,
the dynamics from its first valid SALS estimate; ``stale`` empties as they
arrive.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from common.control import LIMIT_POSITION, LIMIT_VELOCITY

from common.terms import Model

from common import semantic

from .haptic_limit import DEFAULT_MAX_FORCE_N, DEFAULT_MAX_RATE_N_S, HapticLimit
from .virtual_model import Beliefs, VirtualModel


@dataclass
class LinkStatus:
    rtt_s: float | None = None
    state_age_s: float | None = None
    states: int = 0
    states_lost: int = 0
    params: int = 0
    slave_watchdog: str = "unknown"
    stale_states: int = 0       # duplicated or reordered states ignored (seq not above the last one)
    unanswerable: int = 0       # states answering a command older than the table of commands sent keeps
    refused_states: int = 0     # decoded states refused as implausible (issue 13): counted by fault in `refusals`
    foreign_answers: int = 0    # states answering a command this master never sent (an earlier master's)


#: what the master learns from the slave, each marked stale while the slave is lost and until it comes again
STALE_PARTS = ("state", "geometry", "contact", "params")


class MasterController:
    def __init__(self, beliefs: Beliefs, dt_s: float, *, correction: str = "full", cmd_rate_hz: float = 100.0,
                 x0_m: float = 0.0, eq1_sign: float = -1.0, max_round_trip_s: float = 200.0,
                 state_timeout_s: float = 0.5, resync_samples: int = 20, fade_s: float = 0.5,
                 max_feedback_force_N: float = DEFAULT_MAX_FORCE_N,
                 max_feedback_rate_N_s: float = DEFAULT_MAX_RATE_N_S):
        if cmd_rate_hz <= 0 or cmd_rate_hz * dt_s > 1.0 + 1e-9:
            raise ValueError(f"command rate must be > 0 and at most the loop rate, got {cmd_rate_hz} Hz")
        if not max_round_trip_s > 0:
            raise ValueError(f"max_round_trip_s must be > 0, got {max_round_trip_s}")
        self.dt = dt_s
        self.correction = correction
        self.max_round_trip_s = float(max_round_trip_s)
        self.vm = VirtualModel(beliefs, dt_s, correction, x0_m=x0_m, eq1_sign=eq1_sign,
                               max_round_trip_s=max_round_trip_s)
        self._cmd_every = max(1, int(round(1.0 / (cmd_rate_hz * dt_s))))
        self._tick = 0
        self.seq = -1
        # (seq, t_sent) pending answers: sized from the longest round trip x the command rate
        self._sent: deque = deque(maxlen=int(math.ceil(cmd_rate_hz * max_round_trip_s)) + 1)
        self.link = LinkStatus()
        self._last_state_seq = -1
        self._last_state_rx_t: float | None = None
        self.delayed_force_N = 0.0    # newest measured slave force (what `direct` reflects)
        self.delayed_x_s = 0.0
        self.slave_in_contact = False
        self.reflected_N = 0.0
        self.model_id = 0
        self.slave_params: dict | None = None
        self.params_rejected = 0
        self.last_answer_t: float | None = None
        # the slave's liveliness and what is stale (see the module docstring)
        self.state_timeout_s = state_timeout_s
        self.resync_samples = resync_samples
        self.fade_s = fade_s
        self.slave_link = "unknown"   # "unknown" (never heard of), "up", "lost"
        self.stale: set[str] = set()
        self.slave_lost_t: float | None = None
        self.slave_back_t: float | None = None
        self.resynced_t: float | None = None
        self.slave_losses = 0
        self.slave_returns = 0
        self.slave_events: deque = deque(maxlen=64)  # (t_s, what)
        self._good_samples = 0
        self._t = 0.0
        # the haptic safety layer (master/haptic_limit.py): every correction mode's force goes through it
        self.haptic = HapticLimit(max_feedback_force_N, max_feedback_rate_N_s, dt_s)
        self.device_N = 0.0           # the force sent to the operator's device (limited)
        # semantic checks after decoding (master/semantic.py): refusals wait here for the node to count and log
        self.refusals: list[tuple[str, semantic.Refusal]] = []
        self._state_seq_guard = semantic.StepGuard("state.seq", semantic.STATE_SEQ_MAX_STEP,
                                                   semantic.STATE_SEQ_MAX_RATE_HZ, takeover=True)
        self._answer_guard = semantic.StepGuard("state.cmd_seq", semantic.CMD_SEQ_MAX_STEP,
                                                semantic.CMD_SEQ_MAX_RATE_HZ)
        self._expected_model: Model = beliefs.model  # the terms the slave estimates: model_id 0, then change_model
        self.bad_commands = 0         # handle positions that were not finite: no command sent

    # ---- one local period -------------------------------------------------------
    def step(self, t_s: float, x_m: float, xd_m: float) -> tuple[float, dict | None]:
        """Handle position/velocity in; (force to reflect N, command fields or None) out."""
        cmd = None
        self._t = t_s
        if not (math.isfinite(x_m) and math.isfinite(xd_m)):
            # a broken handle reading (or an operator model fed a broken force) never becomes a command: the slave's
            # watchdog holds if it lasts; the encoder would refuse it inside the loop (issue 13, item 3)
            self.bad_commands += 1
        elif self._tick % self._cmd_every == 0:
            self.seq += 1
            cmd = dict(seq=self.seq, x_m=x_m, xd_m=xd_m)
            self._sent.append((self.seq, t_s))
            self.vm.set_command(t_s, x_m, xd_m)
        self._tick += 1
        self.vm.step(t_s)
        if self.correction == "direct":
            f = self.delayed_force_N  # measured force after the round trip, no virtual model
            if self.slave_link == "lost":  # nothing is measured any more: fade the last force out
                f *= max(0.0, 1.0 - (t_s - self.slave_lost_t) / self.fade_s) if self.fade_s > 0 else 0.0
        else:
            # eq. (11), no network delay in the loop; with the slave lost the model goes on, corrections frozen
            f = self.vm.virtual_force_N
        self.reflected_N = f  # the method's force (what the metrics compare with the measured one)
        # what the hand feels: finite, within the device's force and force-rate limits (master/haptic_limit.py)
        self.device_N = self.haptic.step(t_s, f)
        if self._last_state_rx_t is not None:
            self.link.state_age_s = t_s - self._last_state_rx_t
        return self.device_N, cmd

    def t_sent(self, seq: int) -> float | None:
        """When command ``seq`` was sent (master clock), while it can still be answered."""
        d = self._sent
        while d and d[0][0] < seq:
            d.popleft()
        if d and d[0][0] == seq:
            return d[0][1]
        return None

    def _peek_sent(self, seq: int) -> float | None:
        """When command ``seq`` was sent, without trimming the table (seq numbers in it are consecutive)."""
        d = self._sent
        if not d:
            return None
        i = seq - d[0][0]
        return d[i][1] if 0 <= i < len(d) and d[i][0] == seq else None

    # ---- messages from the slave ---------------------------------------------------
    def _refuse(self, channel: str, fault: str, detail: str) -> None:
        self.refusals.append((channel, semantic.Refusal(fault, detail)))
        if len(self.refusals) > 1000:  # the node drains every period; bounded if nobody does
            del self.refusals[:500]

    def drain_refusals(self) -> list:
        """[(channel, Refusal)] since the last call, for the node's RejectCounter."""
        out, self.refusals = self.refusals, []
        return out

    def on_state(self, t_s: float, msg: dict) -> None:
        seq = int(msg["seq"])
        resync = None
        if seq <= self._last_state_seq:
            # duplicate or reordered: never move the model backwards in time, unless a flood that ratcheted the
            # sequence stopped and the slave's older stream takes the silent guard over (StepGuard.older)
            resync = self._state_seq_guard.older(t_s, seq)
            if resync is None:
                self.link.stale_states += 1
                return
            self._refuse("state", resync.fault, resync.detail)
            self._last_state_seq = seq - 1  # not counted as states lost below
        k = int(msg["cmd_seq"])
        why = self._state_seq_guard.check(t_s, seq) if self._last_state_seq >= 0 and resync is None else None
        if why is None:
            why = semantic.state_problem(msg, self.vm.beliefs.servo)
        if k > self.seq:
            # a command this master has not sent: the slave still answers a master before this one (its token came
            # after the state), or the number is hostile; the state is used, its answer is not (and trims nothing)
            self.link.foreign_answers += 1
            k = -1
        ts = self._peek_sent(k) if k >= 0 else None  # not t_sent(): looking must not trim the table yet
        if why is None and ts is not None:
            # the answered command may move on by a bounded step only: a hostile one answering the newest command
            # would empty the table of commands sent (t_sent pops what is older) for a whole round trip. Answers
            # the table no longer holds trim nothing and are counted as unanswerable below.
            why = self._answer_guard.check(t_s, k)
            if why is None and ts + float(msg["cmd_age_s"]) > t_s + semantic.CLOCK_SLACK_S:
                # the slave cannot have applied command k longer ago than it was sent: the answer would lie in the
                # master's future and empty the model's history (eq. 1 lookups)
                why = (semantic.IMPLAUSIBLE, f"state.cmd_age_s={float(msg['cmd_age_s'])!r} puts the answer to "
                                             f"command {k} after its arrival")
        if why is not None:
            self.link.refused_states += 1
            self._refuse("state", *why)
            return
        self._state_seq_guard.accept(t_s, seq)
        if ts is not None:
            self._answer_guard.accept(t_s, k)
        if self.slave_link == "unknown":
            self.slave_link = "up"
        self._clear_stale("state", t_s)
        if self._last_state_seq >= 0 and seq > self._last_state_seq + 1:
            self.link.states_lost += seq - self._last_state_seq - 1
        self._last_state_seq = seq
        dt_obs = 0.01 if self._last_state_rx_t is None else min(1.0, max(0.0, t_s - self._last_state_rx_t))
        self._last_state_rx_t = t_s
        self.link.states += 1
        self.link.slave_watchdog = msg["watchdog"]
        self.delayed_force_N = float(msg["f_s"])
        self.delayed_x_s = float(msg["x_s"])
        self.slave_in_contact = bool(msg["in_contact"])
        cp = msg.get("contact_position_m")
        if cp is not None:
            self.vm.on_contact_position(float(cp))
            self._clear_stale("contact", t_s)  # a restarted slave sends none until it detected a contact again
        if k >= 0:
            ts = self.t_sent(k)
            sent = self._sent
            if ts is None and sent and k < sent[0][0] and len(sent) == sent.maxlen:
                self.link.unanswerable += 1  # older than the table holds: the round trip exceeds max_round_trip_s
            if ts is not None:
                age = float(msg["cmd_age_s"])
                t_answer = ts + age
                self.last_answer_t = t_answer
                self.link.rtt_s = t_s - t_answer
                # eq. (1) needs a sample of the slave *tracking* command k: not holding (its reference is where
                # it stopped), not clamped to the workspace or rate limited (catching up after a restart)
                tracking = msg["watchdog"] == "ok" and not int(msg["limits"]) & (LIMIT_POSITION | LIMIT_VELOCITY)
                if tracking:
                    self.vm.on_slave_sample(t_answer, float(msg["x_s"]), self.slave_in_contact, dt_obs)
                    if "geometry" in self.stale:
                        self._good_samples += 1
                        if self._good_samples >= self.resync_samples:
                            self._clear_stale("geometry", t_s)
                else:
                    self._good_samples = 0

    # ---- the slave's liveliness ---------------------------------------------------------
    def on_slave_lost(self, t_s: float) -> None:
        """The slave's liveliness token disappeared (exited, crashed, cut off past its lease)."""
        if self.slave_link == "lost":
            return
        self.slave_link = "lost"
        self.slave_lost_t = t_s
        self.slave_losses += 1
        self.stale = set(STALE_PARTS)
        self._good_samples = 0
        self.link.slave_watchdog = "unknown"
        self.slave_events.append((t_s, "lost"))

    def on_slave_back(self, t_s: float | None = None) -> None:
        """The slave's token reappeared: accept its state sequence from 0 again (protocol §3) and resync."""
        self._last_state_seq = -1
        self._state_seq_guard.reset()
        self._answer_guard.reset()
        t = self._t if t_s is None else t_s
        if self.slave_link == "lost":
            self.slave_returns += 1
            self.slave_back_t = t
            self.slave_events.append((t, "back"))
        self.slave_link = "up"
        self._good_samples = 0

    on_slave_restart = on_slave_back  # the name the node used first

    def _clear_stale(self, part: str, t_s: float) -> None:
        if part in self.stale and self.slave_link == "up":
            self.stale.discard(part)
            self.slave_events.append((t_s, f"resynced {part}"))
            if not self.stale:
                self.resynced_t = t_s
                self.slave_events.append((t_s, "resynced"))

    @property
    def states_quiet(self) -> bool:
        """No state for longer than ``state_timeout_s`` after states were flowing (a cut, a hung slave)."""
        return self._last_state_rx_t is not None and self._t - self._last_state_rx_t > self.state_timeout_s

    @property
    def model_stale(self) -> bool:
        return bool(self.stale)

    def safety_flag(self) -> str:
        """One line for the operator's display: empty when all is well."""
        if self.haptic.flag:
            return self.haptic.flag
        if self.slave_link == "lost":
            what = "force faded out" if self.correction == "direct" else "force from the virtual model, corrections frozen"
            return f"SLAVE LOST {max(0.0, self._t - self.slave_lost_t):.1f} s ago: {what}"
        if self.stale:
            return "resynchronising with the slave: stale " + ", ".join(p for p in STALE_PARTS if p in self.stale)
        if self.states_quiet:
            return f"no state for {self._t - self._last_state_rx_t:.1f} s"
        return ""

    def slave_link_summary(self) -> dict:
        return {"state": self.slave_link, "losses": self.slave_losses, "returns": self.slave_returns,
                "lost_at_s": self.slave_lost_t, "back_at_s": self.slave_back_t, "resynced_at_s": self.resynced_t,
                "stale": [p for p in STALE_PARTS if p in self.stale], "flag": self.safety_flag(),
                "stale_states": self.link.stale_states, "events": [[round(t, 4), e] for t, e in self.slave_events]}

    def on_params(self, t_s: float, msg: dict) -> None:
        self.link.params += 1
        if int(msg["model_id"]) != self.model_id:
            self.slave_params = msg
            self.params_rejected += 1
            return
        # the estimate must be of the model asked for (same terms, one finite, plausible value per parameter) before
        # anything uses it: an unknown or repeated term raised here inside the 1 kHz loop (issue 13, item 2)
        why = semantic.params_problem(msg, self._expected_model, self.vm.beliefs.arm.mass_kg, self.vm.physics.dt_sub)
        if why is not None and (msg["valid"] or why[0] != semantic.IMPLAUSIBLE):
            self.params_rejected += 1
            self._refuse("params", *why)
            return
        self.slave_params = msg
        if not msg["valid"]:
            self.params_rejected += 1  # the master never uses an estimate flagged invalid
            return
        self.vm.on_params(self._expected_model, msg["theta"], True, msg.get("identified"))
        self._clear_stale("params", t_s)

    def announced_model(self) -> dict:
        """The ``model`` message fields of the model this master expects now (id and terms): announced from the
        start even when no change was asked for, so that a slave left on an earlier master's model (or on a
        flood's model id) comes back to this one (issue 13: a master restarted without --model left the slave
        estimating the old master's terms, whose params this one then refused for good)."""
        return dict(model_id=self.model_id, terms=list(self._expected_model.specs))

    def change_model(self, terms: list[str]) -> dict:
        """New environment terms (diagnosis, live path): returns the ``model`` message fields."""
        model = semantic.checked_model(terms)  # ValueError naming what is wrong, before anything is published
        self.model_id += 1
        self._expected_model = model
        return dict(model_id=self.model_id, terms=list(terms))
