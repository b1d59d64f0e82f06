"""A flood that ratchets a sequence guard must not disable a function for good (issue 13, StepGuard.older).

Plain cores, time as an argument: the guard alone, then the slave's command intake and the master's state intake
with a flood stepping up by the allowed bound, the legitimate stream beside it at 100 Hz.
"""

from __future__ import annotations

import random

import pytest

from common import semantic, wire
from common.app import build
from common.app import scenario as scenario_mod
from common.semantic import StepGuard
from slave.hal import SensorReading
from slave.servo import SlaveController, SlaveParams

STEP, RATE = semantic.CMD_SEQ_MAX_STEP, semantic.CMD_SEQ_MAX_RATE_HZ


def _guard() -> StepGuard:
    return StepGuard("cmd.seq", STEP, RATE, takeover=True)


class _Receiver:
    """What the nodes do with a guard: newer values through check/accept, not newer ones through older()."""

    def __init__(self, g: StepGuard):
        self.g, self.last, self.resyncs, self.taken = g, -1, 0, []

    def offer(self, t: float, v: int, who: str) -> bool:
        if v <= self.last:
            if self.g.older(t, v) is None:
                return False
            self.resyncs += 1
        else:
            if self.g.check(t, v) is not None:
                return False
            self.g.accept(t, v)
        self.last = v
        self.taken.append((t, who))
        return True


def _run(rx: _Receiver, t0: float, t1: float, legit_seq: int, flood: bool, attacker: int, flood_hz: float = 8000):
    """Legitimate values at 100 Hz from legit_seq; with flood, an attacker stepping by the bound at flood_hz."""
    events = []
    n = int(round((t1 - t0) * 100))
    for i in range(n):
        events.append((t0 + i * 0.01, "legit"))
    if flood:
        m = int(round((t1 - t0) * flood_hz))
        events += [(t0 + j / flood_hz, "flood") for j in range(m)]
    events.sort()
    for t, who in events:
        if who == "legit":
            rx.offer(t, legit_seq, who)
            legit_seq += 1
        else:
            attacker = rx.last + STEP  # as far as the bound allows, message after message
            rx.offer(t, attacker, who)
    return legit_seq, attacker


def test_after_a_flood_the_legitimate_stream_takes_over_within_the_takeover_time():
    rx = _Receiver(_guard())
    k, a = _run(rx, 0.0, 1.0, 0, False, 0)
    assert all(w == "legit" for _, w in rx.taken) and len(rx.taken) == 100
    k, a = _run(rx, 1.0, 3.0, k, True, a)  # 2 s of flood: the attacker wins while it floods
    assert rx.last > k + 10_000
    during = [w for t, w in rx.taken if 1.5 <= t < 3.0]
    assert during and all(w == "flood" for w in during)
    k, a = _run(rx, 3.0, 5.0, k, False, a)  # the flood stopped
    back = [t for t, w in rx.taken if t >= 3.0 and w == "legit"]
    assert back, "the legitimate stream was never followed again"
    recovery = back[0] - 3.0
    # SEQ_TAKEOVER_N values (100 Hz) with at most SEQ_TAKEOVER_ACCEPTED accepted meanwhile, one period of margin
    assert recovery <= semantic.SEQ_TAKEOVER_N * 0.01 + 0.011, recovery
    assert rx.resyncs == 1
    # and every later legitimate value is followed
    assert len([t for t in back if t >= 3.0 + recovery]) == len([1 for t, w in rx.taken if t >= back[0]])
    assert len(back) >= 200 - round(recovery * 100) - 1


def test_an_interleaved_flood_keeps_the_attacker_only_while_it_floods():
    rx = _Receiver(_guard())
    k, a = _run(rx, 0.0, 0.5, 0, False, 0)
    t = 0.5
    for burst in range(4):  # 1 s of flood, 1 s of quiet, four times over
        k, a = _run(rx, t, t + 1.0, k, True, a, flood_hz=2000)
        assert all(w == "flood" for tt, w in rx.taken if t + 0.1 <= tt < t + 1.0)
        k, a = _run(rx, t + 1.0, t + 2.0, k, False, a)
        quiet = [w for tt, w in rx.taken if t + 1.0 + semantic.SEQ_TAKEOVER_N * 0.01 + 0.02 <= tt < t + 2.0]
        assert quiet and all(w == "legit" for w in quiet), burst
        t += 2.0
    assert rx.resyncs == 4


@pytest.mark.parametrize("speedup", [1, 4])
def test_a_replayed_old_stream_never_takes_over_while_the_real_sender_is_live(speedup):
    """A recording replayed at the sender's pace, or 4x faster (16 of its values span 4 live ones, more than
    SEQ_TAKEOVER_ACCEPTED): never followed. (8x faster is a flood itself: it may win while it lasts, and its
    commands stay late all the same, see the slave tests below.)"""
    rx = _Receiver(_guard())
    recorded = list(range(0, 3000))  # a recording of the sender's first 30 s
    k = 5000
    for i in range(1000):  # 10 s of live sender at 100 Hz, the recording replayed beside it
        t = 50.0 + i * 0.01
        assert rx.offer(t, k, "legit")
        k += 1
        for j in range(speedup):
            n = i * speedup + j
            assert not rx.offer(t + 0.01 * (j + 0.5) / speedup, recorded[n % len(recorded)], "replay")
    assert rx.resyncs == 0 and rx.g.resyncs == 0


def test_a_single_outlier_or_random_old_values_never_take_over():
    g = _guard()
    rx = _Receiver(g)
    for i in range(100):
        rx.offer(i * 0.01, i, "legit")
    rng = random.Random(3)
    # the sender went silent (a cut); old values at random, never 16 in a row of one bounded increasing stream
    for i in range(5000):
        t = 1.0 + i * 0.002
        assert not rx.offer(t, rng.randrange(0, 99), "junk")
    assert g.resyncs == 0
    # one outlier, then silence: nothing
    assert not rx.offer(20.0, 50, "outlier") and not rx.offer(25.0, 10, "outlier")
    assert g.resyncs == 0 and rx.last == 99


def test_the_slave_follows_the_master_again_after_a_command_flood_and_a_replay_does_not_move_the_arm():
    s = SlaveController(SlaveParams(), 0.001)
    offset = 1000.0  # the slave's clock minus the master's

    def cmd(seq, t_master, t_rx, x=0.01):
        return s.on_command(t_rx, {"seq": seq, "t": t_master, "x_m": x, "xd_m": 0.0})

    k = 0
    for i in range(100):
        assert cmd(k, i * 0.01, offset + i * 0.01 + 0.002)
        k += 1
    a = k
    for j in range(8000):  # 1 s of flood at 8 kHz, each stepping by the bound (times forged plausible)
        t = 1.0 + j / 8000
        a = s.last_seq + STEP
        cmd(a, t, offset + t + 0.002, x=0.1)
        if j % 80 == 0:
            assert not cmd(k, t, offset + t + 0.002)  # the master's own: refused as old while it floods
            k += 1
    first = None
    for i in range(200):  # the flood stopped: the master's commands go on
        t = 2.0 + i * 0.01
        if cmd(k, t, offset + t + 0.002) and first is None:
            first = t
        k += 1
    assert first is not None and first - 2.0 <= semantic.SEQ_TAKEOVER_N * 0.01 + 0.011
    assert [r.fault for r in s.drain_refusals()].count(semantic.SEQ_RESYNC) == 1
    # the master stops; a minute later a recording of 10 s of its commands (from seq 0) is replayed at 100 Hz: its seqs may take the guard over (the master is silent), its send times are a minute late and stay so
    # (rebaseline_max_s: without it the slave would take the replay as a link grown slower after rebaseline_s)
    s.step(offset + 4.0, SensorReading(offset + 4.0, 0.01, 0.0))
    taken = 0
    for i in range(1000):
        t_rx = offset + 60.0 + i * 0.01
        taken += cmd(i, i * 0.01, t_rx, x=0.1)
        s.step(t_rx, SensorReading(t_rx, 0.01, 0.0))
    assert taken == 0 and s.watchdog == "hold"
    assert s.late_commands > 900 and s.transit_rebases == 0  # the first ones refused as old (before the takeover)


def test_the_master_takes_the_slaves_states_again_after_a_state_flood():
    sc = scenario_mod.load("paper", {})
    master, _op = build.master_from(sc)

    def state(seq, t):
        msg = dict(seq=seq, t=t, x_s=0.0, xd_s=0.0, f_s=0.0, motor_N=0.0, cmd_seq=-1, cmd_age_s=0.0,
                   in_contact=False, contact_position_m=None, watchdog="idle", limits=0)
        return wire.decode(wire.encode("state", **msg), "state")

    k = 0
    for i in range(100):  # 1 s of the slave's states at 100 Hz
        master.on_state(i * 0.01, state(k, i * 0.01))
        k += 1
    assert master.link.states == 100
    a = k
    for j in range(4000):  # 0.5 s of flood at 8 kHz, each seq stepping up by the bound
        t = 1.0 + j / 8000
        a = master._last_state_seq + semantic.STATE_SEQ_MAX_STEP
        master.on_state(t, state(a, t))
        if j % 80 == 0:
            k += 1
    taken_before = master.link.states
    stale_before = master.link.stale_states
    for i in range(150):  # the flood stopped: the slave's states go on
        master.on_state(1.5 + i * 0.01, state(k, 1.5 + i * 0.01))
        k += 1
    taken = master.link.states - taken_before
    # refused as old until the takeover: SEQ_TAKEOVER_N in a row with none accepted meanwhile
    assert master.link.stale_states - stale_before <= semantic.SEQ_TAKEOVER_N
    assert taken >= 150 - semantic.SEQ_TAKEOVER_N
    faults = [r.fault for _, r in master.drain_refusals()]
    assert faults.count(semantic.SEQ_RESYNC) == 1
    assert master._last_state_seq == k - 1


@pytest.mark.parametrize("before_s", [3.0, 0.05])
def test_forged_send_times_in_a_flood_do_not_leave_the_masters_commands_late_for_good(before_s):
    """The freshness baseline (best transit) is a ratchet too: one forged send time far in the future lowered it
    until a rebaseline (2 s, and not at all beyond rebaseline_max_s); the baseline that stood uncontradicted
    (trust_after_s) comes back for the master's commands, or, before one did (a flood right after the master's
    first command: before_s = 0.05), the first one."""
    s = SlaveController(SlaveParams(), 0.001)
    rng = random.Random(7)
    offset = 1000.0

    def cmd(seq, t_master, t_rx):
        return s.on_command(t_rx, {"seq": seq, "t": t_master, "x_m": 0.01, "xd_m": 0.0})

    k = 0
    n0 = int(round(before_s * 100))
    for i in range(n0):  # the master's commands, on time
        assert cmd(k, i * 0.01, offset + i * 0.01 + 0.002)
        k += 1
    for j in range(4000):  # 0.5 s of flood, seqs by the bound, send times forged (plausible, ahead, extreme)
        t = before_s + j / 8000
        cmd(s.last_seq + STEP, rng.choice([t, t + 0.5, t + 60.0, 1.7e308, rng.uniform(0, 100)]), offset + t + 0.002)
    t1 = before_s + 0.5
    taken = [cmd(k + i, t1 + i * 0.01, offset + t1 + i * 0.01 + 0.002) for i in range(150)]
    first = taken.index(True)
    assert first <= semantic.SEQ_TAKEOVER_N and all(taken[first:]), (first, taken.count(True))
    assert s.transit_restores >= 1  # (the flood's own plausible ones restore it too, while it lasts)


class _ModelIntake:
    """What slave/node.py does with model messages: screen each arrival, offer it to the rate gate, apply what the
    gate gives each period."""

    def __init__(self, s: SlaveController):
        from slave.model_gate import ModelGate

        self.s, self.gate = s, ModelGate()

    def offer(self, t, mid, terms):
        model = self.s.screen_model(t, {"model_id": mid, "terms": terms})
        if model is not None:
            self.gate.offer(t, {"model_id": mid, "model": model, "renumbered": self.s.model_renumbered})

    def apply(self, t):
        m = self.gate.take(t)
        if m is not None and (m["model_id"] > self.s.model_id or m["renumbered"]):
            self.s.set_model(m["model"], m["model_id"])
            self.gate.applied(t)


def test_after_a_flood_of_model_ids_the_masters_announced_model_takes_over_again():
    """The master re-publishes its model once a second (master/node.py); a flood of model ids stepping by the bound
    ratcheted the slave's id past it, and its model (and the params it answers) was lost for good."""
    s = SlaveController(SlaveParams(), 0.001)
    intake = _ModelIntake(s)
    offer, apply = intake.offer, intake.apply

    mine = ["mass", "damping", "stiffness", "coulomb"]
    offer(0.0, 1, mine)
    apply(0.0)
    assert s.model_id == 1
    t = 0.0
    for j in range(2000):  # 2 s of flood at 1 kHz: ids by the bound, another model
        t = 1.0 + j * 0.001
        offer(t, s._model_guard.last + semantic.MODEL_ID_MAX_STEP, ["mass", "damping"])
        apply(t)
        if j % 1000 == 0:
            offer(t, 1, mine)  # the master's announcement, refused meanwhile
    assert s.model_id > 1000 and s.model.specs == ["mass", "damping"]
    back = None
    for i in range(10):  # the flood stopped: the master announces its model once a second
        t = 3.0 + i
        offer(t, 1, mine)
        for k in range(10):
            apply(t + k * 0.1)
        if back is None and s.model_id == 1:
            back = t
    assert back is not None and s.model.specs == mine
    # three announcements in a row with no id accepted; applied by the gate within its second
    assert back - 3.0 <= semantic.MODEL_TAKEOVER_N + 1.0, back
    assert [r.fault for r in s.drain_refusals()].count(semantic.SEQ_RESYNC) == 1
    # and the announcements of the current model after that cost nothing (refused as not newer, no resync)
    for i in range(10):
        offer(20.0 + i, 1, mine)
    assert not [r for r in s.drain_refusals() if r.fault == semantic.SEQ_RESYNC] and s.model_id == 1


# ---- review of the takeover (issue 13, review-flood findings 1-4, 6) ---------------------------------------------

def _link_run(minutes: float, reorder: float, dup: float, seed: int = 1) -> tuple[int, int]:
    """A master at 100 Hz over a 50 ms link for `minutes` (netem-style: a `reorder` share skips the delay, a `dup`
    share arrives twice), then a 1.5 s hold whose backlog (150 commands) is released at once. Returns (backlog
    commands executed, normal commands executed)."""
    s = SlaveController(SlaveParams(), 0.001)
    rng = random.Random(seed)
    off, delay = 1000.0, 0.05
    n = int(minutes * 60 * 100)
    ev = []
    for i in range(n):
        t = i * 0.01
        d = 0.0 if rng.random() < reorder else delay
        ev.append((off + t + d, i, t))
        if rng.random() < dup:
            ev.append((off + t + d + 0.0001, i, t))
    ev.sort()
    ok = sum(s.on_command(tr, {"seq": k, "t": tm, "x_m": 0.0, "xd_m": 0.0}) for tr, k, tm in ev)
    t_end = n * 0.01
    exe = sum(s.on_command(off + t_end + 1.5 + delay + i * 1e-5,
                           {"seq": n + i, "t": t_end + i * 0.01, "x_m": 0.0, "xd_m": 0.0}) for i in range(150))
    return exe, ok


def test_duplicates_and_reordering_do_not_wear_the_late_command_protection_away_over_a_long_run():
    """Finding 1: every duplicate or reorder counted as a contradiction, the first snapshot stayed the reference
    for good and its drift allowance (1 ms per s of run) let ever older backlog commands through: 3 min of 20 %
    reorder executed 23 of the 150 backlog commands (10 min: 65, 30 min: all). A link's own duplicates and reorders
    contradict nothing now, the reference stays recent and its drift allowance is capped; the clean link's count,
    measured here beside them, is the reference: what arrives within stale_after_s (0.1 s = 10 commands) of the
    best transit."""
    clean, _ = _link_run(3.0, 0.0, 0.0)
    assert clean == 10
    for reorder, dup in ((0.2, 0.0), (0.0, 0.01), (0.2, 0.01)):
        exe, ok = _link_run(3.0, reorder, dup)
        # reordered copies skip the 50 ms delay: the best transit is theirs, the backlog is 50 ms later against it
        assert exe <= clean, (reorder, dup, exe, clean)
        assert ok > 0.45 * 18000  # (reorder: the 4 commands a skipped one overtakes are refused as old)


@pytest.mark.parametrize("dup_at", [None, 5, 15])
def test_a_replayed_recording_never_moves_the_arm_also_after_a_duplicate_among_the_first_commands(dup_at):
    """Finding 1 (replay): one duplicate in the first 0.2 s left no baseline trusted, and a rebaseline then took
    a 10 s recording replayed a minute later at any lag: 785 of its 1000 commands executed."""
    s = SlaveController(SlaveParams(), 0.001)
    off = 1000.0

    def cmd(seq, tm, tr, x=0.01):
        return s.on_command(tr, {"seq": seq, "t": tm, "x_m": x, "xd_m": 0.0})

    for i in range(400):
        assert cmd(i, i * 0.01, off + i * 0.01 + 0.002)
        if i == dup_at:
            assert not cmd(i, i * 0.01, off + i * 0.01 + 0.003)  # the link's duplicate: refused as old
    s.step(off + 5.0, SensorReading(off + 5.0, 0.01, 0.0))
    taken = 0
    for i in range(1000):  # the master fell silent; a minute later its first 10 s are replayed at 100 Hz
        tr = off + 60.0 + i * 0.01
        taken += cmd(i, i * 0.01, tr, x=0.1)
        s.step(tr, SensorReading(tr, 0.01, 0.0))
    assert taken == 0 and s.watchdog == "hold" and s.transit_rebases == 0
    assert [r.fault for r in s.drain_refusals()].count(semantic.SEQ_RESYNC) == 1  # it took the sequence over


@pytest.mark.parametrize("step_s", [0.5, 6.0, 25.0])
def test_a_route_change_that_raises_the_delay_is_followed_after_the_rebaseline_time(step_s):
    """Finding 2: the cap rebaseline_max_s (5 s) applied to every late run, so a clean link whose delay rose by 6 s
    (a new route; one-way delays up to 30 s are supported) was never followed again. It applies only to a run that
    began with a sequence takeover (an older stream let in: a replay); the master's own stream is followed after
    rebaseline_s, as before the takeover existed."""
    s = SlaveController(SlaveParams(), 0.001)
    off = 1000.0
    back = None
    for i in range(int((10.0 + step_s + 6.0) * 100)):
        tm = i * 0.01
        d = 0.05 if tm < 10.0 else 0.05 + step_s
        if s.on_command(off + tm + d, {"seq": i, "t": tm, "x_m": 0.0, "xd_m": 0.0}) and tm >= 10.0 and back is None:
            back = tm + d - (10.0 + 0.05 + step_s)  # after the first slow command arrived
    # rebaseline_s of late commands without a break, then the next one (10 ms) is on time again
    assert back is not None and abs(back - s.p.rebaseline_s) <= 0.011, back
    assert s.transit_rebases == 1


@pytest.mark.parametrize("attacker_seq_ahead", [1, 250])
def test_forged_future_send_times_during_a_short_silence_do_not_disable_the_slave(attacker_seq_ahead):
    """Finding 2 (attack): 30 commands with send times 1000 s ahead during a 0.3 s silence of the master (a short
    cut, its token kept) made the lowered baseline the trusted one and the master's commands late for good (the
    parent rebaselined after 2 s). The baselines trusted in the last trust_keep_s are kept and the highest comes
    back: at once when the master's numbers are above the attacker's, after the sequence takeover (16 commands)
    when they are below."""
    s = SlaveController(SlaveParams(), 0.001)
    off, d = 1000.0, 0.02
    k = 0
    for i in range(300):
        assert s.on_command(off + i * 0.01 + d, {"seq": k, "t": i * 0.01, "x_m": 0.0, "xd_m": 0.0})
        k += 1
    for j in range(30):
        t = 3.0 + j * 0.01
        assert s.on_command(off + t + d, {"seq": k + attacker_seq_ahead + j, "t": t + 1000.0, "x_m": 0.005,
                                          "xd_m": 0.0})  # valid-looking: taken while the master is silent
    k += 100  # the master's numbers moved on meanwhile
    taken = []
    for i in range(600):
        t = 3.4 + i * 0.01
        taken.append(s.on_command(off + t + d, {"seq": k, "t": t, "x_m": 0.0, "xd_m": 0.0}))
        k += 1
    first = taken.index(True)
    expected = 0 if attacker_seq_ahead < 100 else semantic.SEQ_TAKEOVER_N - 1
    assert first == expected and all(taken[first:]), (first, taken.count(True))
    assert s.transit_restores == 1 and s.late_commands == 0


def test_a_restarted_master_with_the_same_model_id_and_other_terms_takes_the_slave_over():
    """Finding 3: old master --model A (id 1), new master --model B (id 1), or two scenarios both at id 0: the
    renumber branch wanted another id, the equal one was ignored, and the new master refused the params of A for
    good."""
    for mid, a, b in ((1, ["mass", "damping", "stiffness", "coulomb"], ["mass", "damping", "stiffness",
                                                                           "hunt_crossley"]),
                      (0, ["mass", "damping", "stiffness"], ["mass", "stiffness"])):
        s = SlaveController(SlaveParams(model=tuple(a) if mid == 0 else ("mass", "damping", "stiffness")), 0.001)
        intake = _ModelIntake(s)
        offer, apply = intake.offer, intake.apply

        for i in range(5):
            offer(10.0 + i, mid, a)
            apply(10.0 + i)
            apply(10.5 + i)
        assert s.model_id == mid and s.model.specs == list(semantic.checked_model(a).specs)
        s.reset_commands()  # the new master's liveliness token
        for i in range(3):
            offer(20.0 + i, mid, b)
            apply(20.0 + i)
            apply(20.5 + i)
        want = semantic.checked_model(b)
        assert s.model_id == mid and s.model.specs == want.specs, (mid, s.model.specs)
        # what the new master checks the answer against (master/core.py): its own terms, now the slave's
        assert semantic.params_problem(dict(terms=s.final_params()["terms"], theta=[0.1] * want.n_params),
                                       want, 1.0, 0.0005) is None
        # and its re-announcements change nothing more
        for i in range(5):
            offer(30.0 + i, mid, b)
            apply(30.0 + i)
        assert s.model_id == mid and s.model.specs == want.specs and not s.drain_refusals()


def test_a_trickle_of_ratcheting_commands_does_not_hold_the_slave():
    """Finding 4: one command every 0.4 s stepping the bound above the last kept the slave holding (the takeover
    wanted 0.5 s with nothing accepted): 0 of 2000 master commands executed in 20 s. The takeover is relative now:
    16 of the master's commands with at most 2 accepted meanwhile; each trickled command costs 16 of them."""
    s = SlaveController(SlaveParams(), 0.001)
    off, ok = 1000.0, 0
    for i in range(2000):
        t = i * 0.01
        if i % 40 == 0:
            s.on_command(off + t + 0.002, {"seq": s.last_seq + STEP, "t": t, "x_m": 0.01, "xd_m": 0.0})
        ok += s.on_command(off + t + 0.002, {"seq": i, "t": t, "x_m": 0.0, "xd_m": 0.0})
    # of each 40 commands between two trickled ones, the first 16 refused as old (the 16th takes the guard over)
    assert ok >= 2000 - 50 * semantic.SEQ_TAKEOVER_N, ok


@pytest.mark.parametrize("rate_hz", [0.5, 100.0])
def test_a_slow_sender_is_not_taken_over_by_a_replay_of_its_own_older_messages(rate_hz):
    """Finding 4: SEQ_TAKEOVER_S = 0.5 s took a sender below 2 Hz for silent; a replay of its own messages could
    take the guard over. No silence time now: a replay at the sender's own rate never does, whatever the rate."""
    rx = _Receiver(_guard())
    dt = 1.0 / rate_hz
    for i in range(100):
        t = i * dt
        assert rx.offer(t, 1000 + i, "legit")
        assert not rx.offer(t + dt / 2, i, "replay")  # its older messages, replayed in order at the same pace
    assert rx.g.resyncs == 0


@pytest.mark.parametrize("lo,hi", [(0, 99), (-2 ** 62, 99), (-10 ** 6, 99), (-300, 99), (95, 99)])
def test_junk_old_values_over_wide_ranges_never_take_over(lo, hi):
    """Finding 6: old values drawn from 0..98 cannot form 16 increasing values by construction; junk spread over
    wide ranges (and right below the last value) must not either, also while the sender is silent."""
    g = _guard()
    rx = _Receiver(g)
    base = 10 ** 6
    for i in range(100):
        rx.offer(i * 0.01, base + i, "legit")
    rng = random.Random(11)
    for i in range(20000):  # all at most the last accepted value: refused as old, offered to the takeover
        assert not rx.offer(1.0 + i * 0.0005, base + rng.randint(lo, hi), "junk")
    assert g.resyncs == 0 and rx.last == base + 99


@pytest.mark.parametrize("rate_hz,delay_s", [(200.0, 0.05), (100.0, 0.05), (1000.0, 0.05)])
def test_a_links_own_reordering_and_duplicates_never_take_the_guard_over(rate_hz, delay_s):
    """The relative takeover, with no silence time, saw runs of values overtaken by a reordered copy (netem's
    reorder: a copy skips the delay) with few accepted meanwhile as a stream to follow, and went back (10 state
    takeovers in 7 s of nodes/test_faults.py -k duplicated, 200 Hz over 50 ms). A run must be more than
    SEQ_TAKEOVER_BEHIND below the last value; this link's overtaken runs are delay × rate long."""
    rx = _Receiver(_guard())
    rng = random.Random(5)
    ev = []
    for i in range(int(60 * rate_hz)):  # a minute
        t = i / rate_hz
        for _copy in range(2 if rng.random() < 0.2 else 1):
            ev.append((t + (0.0 if rng.random() < 0.2 else delay_s), i))
    ev.sort()
    taken = [v for t, v in ev if rx.offer(t, v, "link")]
    assert rx.g.resyncs == 0
    assert all(b > a for a, b in zip(taken, taken[1:])) and taken[-1] == int(60 * rate_hz) - 1  # never back
