"""The fault and long-delay rules in the plain cores, time as an argument: no process, no network, fast.

The same rules are checked against real processes over Zenoh in ``tests/nodes/test_faults.py`` and
``tests/nodes/test_long_delay.py``.
"""

from __future__ import annotations

import math

import pytest

from common.app import build
from common.app import scenario as scenario_mod
from common.control import LIMIT_VELOCITY
from master.vision_worker import VisionWorker
from slave.hal import SensorReading
from slave.servo import SlaveController, SlaveParams


def test_a_burst_of_late_commands_is_refused_a_steady_slower_link_is_followed_and_clock_drift_is_tolerated():
    s = SlaveController(SlaveParams(), 0.001)
    offset, delay = 1234.5, 0.05  # the slave's clock runs 1234.5 s ahead of the master's; 50 ms of link

    def cmd(k, t_master, t_rx):
        return s.on_command(t_rx, {"seq": k, "t": t_master, "x_m": 0.01, "xd_m": 0.0})
    k = 0
    for i in range(100):  # 1 s of commands at 100 Hz, on time
        assert cmd(k, i * 0.01, offset + i * 0.01 + delay)
        k += 1
    # a cut of 2 s with store and forward: 200 commands released at once at master time 3.0
    t_release = offset + 3.0 + delay
    assert not any(cmd(k + j, 1.0 + j * 0.01, t_release) for j in range(190))  # > 0.1 s old: late
    k += 200
    assert s.late_commands == 190
    assert cmd(k, 3.0 - 0.05, t_release + 0.001)  # sent 50 ms before the release: within the gap, fresh
    k += 1
    # the link's delay grows for good by 0.5 s: refused for 2 s (the slave holds), then followed
    t0 = 4.0
    got = [cmd(k + i, t0 + i * 0.01, offset + t0 + i * 0.01 + delay + 0.5) for i in range(300)]
    k += 300
    assert not any(got[:190]) and all(got[210:]) and s.transit_rebases == 1
    # a master clock 1e-4 slower than the slave's (quartz drift): 20 minutes of commands, none refused
    s2 = SlaveController(SlaveParams(), 0.001)
    assert all(s2.on_command(offset + i * 0.01 * (1 + 1e-4) + delay, {"seq": i, "t": i * 0.01, "x_m": 0.0,
                                                                        "xd_m": 0.0}) for i in range(120_000))
    # a new master (its token reappeared) has another clock: the baseline is formed again
    s.reset_commands()
    assert cmd(0, 0.0, offset + 100.0)
    s.step(offset + 100.0, SensorReading(offset + 100.0, 0.0, 0.2))
    assert s.watchdog == "ok" and s.applied_seq == 0


def test_the_master_keeps_the_virtual_force_when_the_slave_is_lost_fades_direct_mode_and_resyncs_piece_by_piece():
    def master_for(correction):
        sc = scenario_mod.load("paper", {"correction": correction})
        master, _ = build.master_from(sc)
        return master
    m = master_for("full")
    t, x = 0.0, 0.0
    for i in range(3000):  # press the handle 2 cm into the a-priori virtual object (rest 60 mm)
        t = i * 0.001
        x = min(0.08, 0.03 * t + 0.02)
        f, _ = m.step(t, x, 0.0)
    assert f > 1.0
    m.on_slave_lost(t)
    assert m.slave_link == "lost" and set(m.stale) == {"state", "geometry", "contact", "params"}
    f_lost = [m.step(t + i * 0.001, x, 0.0)[0] for i in range(1, 500)]
    assert max(abs(v - f) for v in f_lost) < 0.05 * f  # the same force, no step, no fade
    assert m.safety_flag().startswith("SLAVE LOST") and "virtual model" in m.safety_flag()
    # direct mode: no model, the last measured force fades to zero in fade_s
    d = master_for("direct")
    d.delayed_force_N = 8.0
    d.on_slave_lost(0.0)
    fd = [d.step(i * 0.001, 0.05, 0.0)[0] for i in range(700)]
    assert fd[0] == pytest.approx(8.0, rel=0.01) and 3.0 < fd[250] < 5.0 and fd[-1] == 0.0
    # back: stale parts clear one by one as the new slave's data come
    t += 0.5
    m.on_slave_back(t)
    assert m.slave_link == "up" and "state" in m.stale

    def state(seq, cmd_seq, **kw):
        return {"seq": seq, "x_s": 0.0, "xd_s": 0.0, "f_s": 0.0, "motor_N": 0.0, "cmd_seq": cmd_seq, "cmd_age_s": 0.0,
                "in_contact": False, "contact_position_m": None, "watchdog": "ok", "limits": 0, **kw}
    m.on_state(t, state(0, -1, watchdog="idle"))
    assert "state" not in m.stale and {"geometry", "contact", "params"} <= m.stale
    seq = m.seq
    for i in range(30):  # a restarted slave catching up at the rate limit does not answer eq. (1) ...
        m.on_state(t, state(1 + i, seq, limits=LIMIT_VELOCITY))
    assert "geometry" in m.stale
    for i in range(20):  # ... a slave tracking does
        m.on_state(t, state(31 + i, seq))
    assert "geometry" not in m.stale
    m.on_state(t, state(60, seq, contact_position_m=0.05, in_contact=True))
    assert m.stale == {"params"}
    m.on_params(t, {"model_id": 0, "valid": False, "terms": ["mass", "damping", "stiffness"], "theta": [0, 0, 0]})
    assert m.stale == {"params"}  # an invalid estimate is never used, and does not resync
    m.on_params(t, {"model_id": 0, "valid": True, "terms": ["mass", "damping", "stiffness"], "theta": [0.4, 5, 500]})
    assert m.stale == set() and m.resynced_t == t and m.safety_flag() == ""
    assert [e for _, e in m.slave_events][-1] == "resynced"


def test_a_command_oscillating_faster_than_the_rate_limit_never_drives_the_arm_faster_than_the_limit():
    """Core level, lock-step: the slave's controller on the simulated arm, commands at 100 Hz."""
    sc = scenario_mod.load("paper")
    hw, slave = build.hardware_from(sc).hw, build.slave_from(sc)
    hw.configure()
    hw.activate()
    w = 2 * math.pi * 10.0
    v_max, seq = 0.0, 0
    for k in range(3000):
        t = k * 1e-3
        if k % 10 == 0:
            # 20 mm -> a 10 Hz, +-10 mm sinusoid: its velocity (0.63 m/s) is 2.5x the rate limit
            x, xd = (0.04, 0.0) if t < 1.0 else (0.02 + 0.01 * math.sin(w * t), 0.01 * w * math.cos(w * t))
            slave.on_command(t, {"seq": seq, "t": t, "x_m": x, "xd_m": xd})
            seq += 1
        r = hw.read(t)
        hw.write(t, slave.step(t, r))
        v_max = max(v_max, abs(slave.servo.v_est))
    assert v_max <= 1.1 * sc.servo.v_max_m_s, v_max


def test_the_masters_tables_are_sized_from_max_round_trip_x_rate_and_a_longer_round_trip_is_counted_not_used():
    """Core level: what the master keeps for aligning answers is max_round_trip_s x each rate, no more."""
    sc = scenario_mod.load("paper", {"link.max_round_trip_s": 2.0})
    master, _ = build.master_from(sc)
    assert master._sent.maxlen == 201 and master.vm.geo._max == 2001  # 2 s x 100 Hz commands, x 1 kHz history
    vw = VisionWorker(master.vm, mode="thread", horizon_s=sc.link.max_round_trip_s)
    assert vw._snaps.maxlen == 401 and vw._states.maxlen == 1000
    assert vw._core_kwargs["horizon_s"] == 2.0
    for i in range(5000):  # 5 s of the loop: 500 commands sent, the table keeps the last 201
        master.step(i * 1e-3, 0.0, 0.0)
        assert len(master.vm.geo._hist) <= 2001
    assert len(master._sent) == 201
    state = {"seq": 0, "t": 0.0, "x_s": 0.0, "xd_s": 0.0, "f_s": 0.0, "in_contact": False, "watchdog": "ok",
             "limits": 0, "cmd_seq": 10, "cmd_age_s": 0.005}
    master.on_state(5.0, state)  # answers command 10, sent 4.9 s ago: longer than 2 s, no longer in the table
    assert master.link.unanswerable == 1 and master.link.rtt_s is None
    master.on_state(5.0, dict(state, seq=1, cmd_seq=480))  # sent at 4.8 s: answered
    assert master.link.unanswerable == 1 and abs(master.link.rtt_s - 0.195) < 1e-9
    with pytest.raises(scenario_mod.ScenarioError, match="link.max_round_trip_s"):
        scenario_mod.load("paper", {"link.max_round_trip_s": 0.0})
