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
    return StepGuard("cmd.seq", STEP, RATE, takeover_s=semantic.SEQ_TAKEOVER_S)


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
    # silent SEQ_TAKEOVER_S after the flood's last accepted value, then SEQ_TAKEOVER_N values at 100 Hz at most
    assert recovery <= semantic.SEQ_TAKEOVER_S + semantic.SEQ_TAKEOVER_N * 0.01 + 0.011, recovery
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
        quiet = [w for tt, w in rx.taken if t + 1.0 + semantic.SEQ_TAKEOVER_S + 0.2 <= tt < t + 2.0]
        assert quiet and all(w == "legit" for w in quiet), burst
        t += 2.0
    assert rx.resyncs == 4


def test_a_replayed_old_stream_never_takes_over_while_the_real_sender_is_live():
    rx = _Receiver(_guard())
    recorded = list(range(0, 3000))  # a recording of the sender's first 30 s
    k = 5000
    for i in range(1000):  # 10 s of live sender at 100 Hz, the recording replayed beside it at 1 kHz
        t = 50.0 + i * 0.01
        assert rx.offer(t, k, "legit")
        k += 1
        for j in range(10):
            assert not rx.offer(t + 0.001 * j + 0.0005, recorded[(i * 10 + j) % len(recorded)], "replay")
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
    assert first is not None and first - 2.0 <= semantic.SEQ_TAKEOVER_S + semantic.SEQ_TAKEOVER_N * 0.01 + 0.011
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
    # refused as old until the takeover: SEQ_TAKEOVER_S of silence, SEQ_TAKEOVER_N in a row (100 Hz)
    assert master.link.stale_states - stale_before <= semantic.SEQ_TAKEOVER_S * 100 + 1
    assert taken >= 150 - semantic.SEQ_TAKEOVER_S * 100 - 1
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
    assert first <= semantic.SEQ_TAKEOVER_S * 100 + 1 and all(taken[first:]), (first, taken.count(True))
    assert s.transit_restores >= 1  # (the flood's own plausible ones restore it too, while it lasts)


def test_after_a_flood_of_model_ids_the_masters_announced_model_takes_over_again():
    """The master re-publishes its model once a second (master/node.py); a flood of model ids stepping by the bound
    ratcheted the slave's id past it, and its model (and the params it answers) was lost for good."""
    from slave.model_gate import ModelGate

    s = SlaveController(SlaveParams(), 0.001)
    gate = ModelGate()

    def offer(t, mid, terms):
        model = s.screen_model(t, {"model_id": mid, "terms": terms})
        if model is not None:
            gate.offer(t, {"model_id": mid, "model": model, "renumbered": s.model_renumbered})

    def apply(t):  # what slave/node.py does each period
        m = gate.take(t)
        if m is not None and (m["model_id"] > s.model_id or m["renumbered"]):
            s.set_model(m["model"], m["model_id"])
            gate.applied(t)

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
    # 3 s with no id accepted and three announcements in a row; applied by the gate within its second
    assert back - 3.0 <= semantic.MODEL_TAKEOVER_S + 1.0, back
    assert [r.fault for r in s.drain_refusals()].count(semantic.SEQ_RESYNC) == 1
    # and the announcements of the current model after that cost nothing (refused as not newer, no resync)
    for i in range(10):
        offer(20.0 + i, 1, mine)
    assert not [r for r in s.drain_refusals() if r.fault == semantic.SEQ_RESYNC] and s.model_id == 1
