"""Master, slave and netem as separate processes exchanging real Zenoh messages on loopback.

Each test starts real ``teleop`` processes (and, where it needs to look at
the traffic, its own Zenoh session configured like the nodes: peer mode,
explicit endpoints, multicast scouting off), on ports and a robot id of its
own, and kills every process in a ``finally``.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections import deque

import numpy as np
import pytest

from common import wire
from common.shell.recording import read_recording, recording_info
from common.shell.zenoh_session import make_config
from tests.helpers.nodes import (DEMO_DELAY_S, ROOT, STACK_ROUND_TRIP_S, Proc, free_ports, processes, read_json,
                                 robot_id, wait_until)
from tests.helpers.faults import loop_slack_s

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.network


def _ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


# ---------------------------------------------------------------------------
# the full demo path against the lock-step simulation

# The run: the paper scenario at DEMO_DELAY_S = 1 s one way for DEMO_DURATION_S = 25 s (tests/helpers/nodes.py).
# The demo and `teleop sim` run the same cores on the same scenario; what differs is real time (late wake-ups, skipped periods, transport jitter of a
# few ms) and so the exact samples: the demo is one more sample of the same
# random process. teleop sim's own spread on this scenario over seeds 1-4 is
# 0.25-0.45 N at 25 s; we require the demo to land within 0.15 N of the sim's
# value for seed 1 (or 50 % of it, whichever is larger).
FORCE_RMS_TOLERANCE_N = 0.15
FORCE_RMS_TOLERANCE_REL = 0.5


@pytest.mark.slow
def test_demo_over_zenoh_at_1s_reaches_contact_identifies_the_environment_and_matches_teleop_sim(shared_demo):
    # the run (tests/helpers/nodes.py: run_demo, DEMO_DELAY_S, DEMO_DURATION_S) and the sim on its scenario are
    # made once for the session: tests/nodes/test_compose.py compares its containers with the same run
    out, robot, m, ref = shared_demo

    # same keys as teleop sim (the demo adds its link and loop figures under "demo")
    assert set(ref) - {"sim_speed"} <= set(m), set(ref) - set(m)
    # contact reached, and long enough after it to evaluate
    assert m["first_contact_t_cmd_s"] is not None
    assert m["evaluated_s"] > 5.0
    # the environment identified by SALS on the slave and sent over netem: the estimates the master received
    # (and used) agree with the simulator's truth (median over the run): the stiffness, which every contact
    # excites, within 2 %; the damping within 25 %; the mass, excited only by the accelerations of the probing,
    # within 35 % (teleop sim itself gives a median 11 % low for this seed; command jitter on a loaded
    # machine adds noise to the acceleration, which biases a least-squares mass toward zero)
    truth = m["truth"]
    rec = out / "recording"
    got = [r.msg for r in read_recording(rec / "master.mcap", [f"teleop/{robot}/params"]) if r.msg["valid"]]
    assert len(got) > 20
    names = ("mass", "damping", "stiffness")
    median = dict(zip(names, np.median([g["theta"] for g in got], axis=0)))
    assert abs(median["stiffness"] - truth["stiffness"]) < 0.02 * truth["stiffness"], median
    assert abs(median["damping"] - truth["damping"]) < 0.25 * truth["damping"], median
    assert abs(median["mass"] - truth["mass"]) < 0.35 * truth["mass"], median
    assert m["params_valid"] is True
    assert abs(m["params"]["stiffness"] - truth["stiffness"]) < 0.05 * truth["stiffness"]
    assert m["stats"]["master_params_used"] > 10
    # the force error of the networked run agrees with the deterministic simulation
    tol = max(FORCE_RMS_TOLERANCE_N, FORCE_RMS_TOLERANCE_REL * ref["force_rms_error_N"])
    assert abs(m["force_rms_error_N"] - ref["force_rms_error_N"]) <= tol, (m["force_rms_error_N"],
                                                                           ref["force_rms_error_N"])
    # the round trip the master measured is netem's 2 x 1 s (never less: netem delivers nothing early) plus what the
    # stack adds: four Zenoh hops, two netem forwards and the two loops' pick-up (each waits for its next 1 ms tick).
    # The accounting itself (the slave's cmd_age_s subtracted) is exact in lock-step
    # (tests/sim/test_cores_without_network.py); here only the delay and a bounded stack share are checked: held to
    # STACK_ROUND_TRIP_S (30 ms, tests/helpers/nodes.py: twice the largest measured; still a fiftieth of the delay,
    # and five state periods) plus both loops' median lateness in this run
    d = m["demo"]
    late_s = 1e-3 * sum((d[k] or {}).get("p50_ms") or 0.0 for k in ("master_loop", "slave_loop"))
    why = (d["rtt_s_median"], late_s, (d.get("netem_forward_lateness") or {}).get("p50_ms"))
    assert 2 * DEMO_DELAY_S <= d["rtt_s_median"] < 2 * DEMO_DELAY_S + STACK_ROUND_TRIP_S + late_s, why
    # every node recorded MCAP, one channel per key, readable
    for node, keys in (("master", ("cmd", "state", "params")), ("slave", ("cmd", "state", "params")),
                       ("netem", ("cmd", "state"))):
        info = recording_info(rec / f"{node}.mcap")
        assert info["truncated"] is False
        for k in keys:
            assert info["topics"].get(f"teleop/{robot}/{k}", 0) > 10, (node, k, info["topics"])
    exp = subprocess.run([sys.executable, "-m", "common.app.cli", "export", str(out), "--csv"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert exp.returncode == 0, exp.stderr
    state_csv = next((out / "csv").glob("master__*_state.csv"))
    arr = np.genfromtxt(state_csv, delimiter=",", names=True)
    assert {"t", "x_s", "f_s", "cmd_seq"} <= set(arr.dtype.names) and len(arr) > 1000


# ---------------------------------------------------------------------------
# watchdog and malformed messages

def test_killing_the_master_makes_the_slave_hold_within_the_watchdog_gap_plus_a_period_and_a_new_master_is_followed(tmp_path):
    (pa,) = free_ports(1)
    robot = robot_id("wd")
    gap_s, period_s = 0.1, 0.001
    states: deque = deque()
    with processes() as procs:
        slave = Proc("slave", ["--robot", robot, "--listen", _ep(pa), "--state-rate", "1000", "--watchdog",
                               f"{gap_s:g}", "--stats", str(tmp_path / "slave.json")], tmp_path)
        procs.append(slave)
        slave.wait_for("running")
        conf = make_config(connect=[_ep(pa)])
        with zenoh.open(conf) as s:
            def on_state(sample):
                states.append((time.monotonic(), wire.decode(sample.payload.to_bytes(), "state")))
            sub = s.declare_subscriber(wire.key(robot, "state"), on_state)
            master = Proc("master", ["--robot", robot, "--connect", _ep(pa)], tmp_path)
            procs.append(master)
            # tracking: the operator starts approaching at t = 1 s; wait until the arm moves
            assert wait_until(lambda: states and states[-1][1]["watchdog"] == "ok"
                              and states[-1][1]["xd_s"] > 0.01, 20.0), list(states)[-3:]
            # malformed commands meanwhile: dropped and counted, the slave keeps tracking
            st = {k: v for k, v in states[-1][1].items() if k not in ("v", "kind")}
            bad = [b"\x00not msgpack", wire.encode("state", **st),  # a state on the cmd key
                   b"\x81\xa1v\x02",  # {"v": 2}: a newer schema version
                   __import__("msgpack").packb({"v": 1, "kind": "cmd", "seq": 10**9, "t": 0.0, "x_m": float("nan"),
                                                "xd_m": 0.0})]
            for payload in bad:
                s.put(wire.key(robot, "cmd"), payload)
            time.sleep(0.2)
            assert states[-1][1]["watchdog"] == "ok"
            master.proc.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            master.proc.wait(timeout=5)
            assert wait_until(lambda: any(m["watchdog"] == "hold" for _, m in list(states)), 5.0)
            time.sleep(0.6)
            seen = list(states)
            # a new master numbers its commands from 0 again: the slave follows it (its token reappeared)
            master2 = Proc("master", ["--robot", robot, "--connect", _ep(pa)], tmp_path, name="master2")
            procs.append(master2)
            assert wait_until(lambda: states[-1][1]["watchdog"] == "ok" and states[-1][1]["cmd_seq"] < 500, 20.0)
            master2.kill()
            sub.undeclare()
        i_hold = next(i for i, (_, m) in enumerate(seen) if m["watchdog"] == "hold")
        t_rx_hold, first_hold = seen[i_hold]
        # the state just before says "ok": the transition is in that period
        assert seen[i_hold - 1][1]["watchdog"] == "ok"
        # on the test's clock: the hold state arrived within the gap + the last command's period (10 ms) + 30 ms
        # for the last command's and the hold state's trips through loopback Zenoh, + however late the slave's
        # loop woke at worst in this run (its stats, read below): the trip is in tick time, ticks that late run
        # back to back, and the state goes out at the tick's real time
        t_rx_hold_late_s = t_rx_hold - t_kill - (gap_s + 0.01 + 0.03)
        # motion stopped: 0.3 s into the hold the arm stands still where it stopped
        # (0.3 s of the slave's own time: 300 states at one per 1 kHz tick, whatever the test's receive delays)
        after = [m for _, m in seen[i_hold + 300:]]
        assert after and all(m["watchdog"] == "hold" for m in after)
        assert max(abs(m["xd_s"]) for m in after) < 0.002
        assert max(m["x_s"] for m in after) - min(m["x_s"] for m in after) < 0.0005
        assert abs(after[-1]["x_s"] - first_hold["x_s"]) < 0.005  # it stopped within 5 mm of where it was
        assert slave.interrupt() == 0
    # on the slave's clock: holding began one gap after the newest command arrived, i.e. when it had been
    # applied for the gap give or take one servo period, + 2 ms (this VM wakes a 1 kHz loop a few ms late now and
    # then) or the slave's worst lateness in this run where larger (tests.helpers.faults.loop_slack_s)
    slack = loop_slack_s(tmp_path / "slave.json", 0.002)
    assert gap_s - period_s < first_hold["cmd_age_s"] <= gap_s + period_s + slack, (first_hold, slack)
    assert t_rx_hold_late_s < slack, (t_rx_hold_late_s, slack)
    st = read_json(tmp_path / "slave.json")
    assert st["watchdog_trips"] >= 1 and st["counts"]["master_restarts"] == 1
    assert st["rejected"]["total"] == len(bad)
    assert st["rejected"]["by_fault"] == {"undecodable": 1, "wrong_kind": 1, "newer_version": 1, "nonfinite": 1}
    assert st["hardware_state"] == "finalized"  # motor off at exit
    log = slave.text()
    assert "rejected message on teleop/" in log and "more rejected" in log  # rate-limited: one line, then a count


# ---------------------------------------------------------------------------
# netem with real messages

def _cmd_stream(pub, n: int, rate_hz: float) -> None:
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    for k in range(n):
        target = t0 + k * period
        while time.monotonic() < target:
            time.sleep(max(0.0, target - time.monotonic() - 0.0003))
        pub.put(wire.encode("cmd", seq=k, t=time.monotonic(), x_m=0.0, xd_m=0.0))


def test_netem_delivers_the_configured_delay_loss_and_reordering_with_real_messages(tmp_path):
    pm, ps = free_ports(2)
    robot = robot_id("nm")
    delay_s, loss, reorder, n, rate = 0.3, 0.2, 0.1, 1500, 500.0
    got: list = []
    with processes() as procs:
        # the test plays the slave side (netem connects to it) and the master side (it connects to netem)
        with zenoh.open(make_config(listen=[_ep(ps)])) as slave_side:
            slave_side.declare_subscriber(wire.key(robot, "cmd"),
                                          lambda s: got.append((time.monotonic(), s.payload.to_bytes())))
            netem = Proc("netem", ["--robot", robot, "--master-listen", _ep(pm), "--slave-connect", _ep(ps),
                                   "--set", f"m2s.cmd.delay_s={delay_s}", "--set", f"m2s.cmd.loss={loss}",
                                   "--set", f"m2s.cmd.reorder={reorder}", "--seed", "3",
                                   "--stats", str(tmp_path / "netem.json")], tmp_path)
            procs.append(netem)
            netem.wait_for("running")
            with zenoh.open(make_config(connect=[_ep(pm)])) as master_side:
                # BLOCK: the test counts what it sent (n); Zenoh's default drop-on-congestion would lose some of a
                # 500 Hz stream whenever this process's transmit thread is starved (beside CPU hogs: 46 of 1500)
                pub = master_side.declare_publisher(wire.key(robot, "cmd"), express=True,
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
                # wait until the path is up (probe messages are not counted: seq from 10**6)
                probe = 10**6

                def probed():
                    nonlocal probe
                    pub.put(wire.encode("cmd", seq=probe, t=time.monotonic(), x_m=0.0, xd_m=0.0))
                    probe += 1
                    return bool(got)
                assert wait_until(probed, 20.0, step_s=0.05)
                time.sleep(delay_s + 0.1)
                got.clear()
                _cmd_stream(pub, n, rate)
                time.sleep(delay_s + 0.5)
        assert netem.interrupt() == 0
    msgs = [(t_rx, wire.decode(b, "cmd")) for t_rx, b in got]
    msgs = [(t_rx, m) for t_rx, m in msgs if m["seq"] < 10**6]
    delays = np.array([t_rx - m["t"] for t_rx, m in msgs])
    seqs = [m["seq"] for _, m in msgs]
    assert len(set(seqs)) == len(seqs)  # no duplicates configured, none delivered
    # loss: 20 % of 1500, within 4 standard deviations of a binomial
    lost = 1.0 - len(msgs) / n
    assert abs(lost - loss) < 4 * math.sqrt(loss * (1 - loss) / n), lost
    # reordering: 10 % of the delivered skip the delay (netem's semantics) ...
    fast = delays < delay_s / 2
    frac = fast.mean()
    assert abs(frac - reorder) < 4 * math.sqrt(reorder * (1 - reorder) / len(msgs)), frac
    # ... and so arrive before messages sent earlier (all but the first few, when nothing is in flight yet)
    later_lower = [any(s2 < s for s2 in seqs[i + 1:i + 400]) for i, s in enumerate(seqs) if fast[i]]
    assert np.mean(later_lower) > 0.95
    # delay: the others arrive 0.3 s after they were sent, to within what this machine adds
    slow = delays[~fast]
    assert slow.min() >= delay_s
    # netem's own publish lateness (its stats: publish time minus due time, measured in this run) + what two
    # loopback Zenoh hops and the test's callback add: one way of STACK_ROUND_TRIP_S (tests/helpers/nodes.py), half
    # of it, 15 ms, in the median, the whole in the p99; a fresh clone's make test on 12-25 measured 6.9 ms here
    # with netem's own lateness at 0.8 ms. A twentieth and a tenth of the delay, far under any error in the delay
    fl = read_json(tmp_path / "netem.json")["forward_lateness"]
    assert np.median(slow) - delay_s < STACK_ROUND_TRIP_S / 2 + fl["p50_ms"] * 1e-3, (np.median(slow), fl)
    assert np.percentile(slow, 99) - delay_s < STACK_ROUND_TRIP_S + fl["p99_ms"] * 1e-3, (np.percentile(slow, 99), fl)
    st = read_json(tmp_path / "netem.json")["shapers"]["m2s.cmd"]
    assert st["lost"] + st["delivered"] >= n and st["reordered"] > 0


def test_without_netem_the_master_side_hears_nothing_from_the_slave(tmp_path):
    """The two sides meet only through netem: no multicast scouting, no gossip across."""
    pa, pb = free_ports(2)
    robot = robot_id("iso")
    got: list = []
    tokens: list = []
    with processes() as procs:
        slave = Proc("slave", ["--robot", robot, "--listen", _ep(pa)], tmp_path)
        procs.append(slave)
        slave.wait_for("running")
        # the master's place: connect to where netem would listen, and scout by multicast as Zenoh does by default
        conf = make_config(connect=[_ep(pb)], scout=True)
        with zenoh.open(conf) as s:
            s.declare_subscriber(f"teleop/{robot}/**", lambda smp: got.append(time.monotonic()))
            s.liveliness().declare_subscriber(wire.alive_key(robot, "slave"),
                                              lambda smp: tokens.append(smp.kind == zenoh.SampleKind.PUT),
                                              history=True)
            time.sleep(3.0)
            assert got == [] and tokens == []  # the slave publishes 100 states/s, none reach this side
            netem = Proc("netem", ["--robot", robot, "--slave-connect", _ep(pa), "--master-listen", _ep(pb)], tmp_path)
            procs.append(netem)
            assert wait_until(lambda: len(got) > 50, 20.0)  # through netem they do
            assert wait_until(lambda: tokens == [True], 5.0)
            netem.proc.send_signal(signal.SIGKILL)
            netem.proc.wait(timeout=5)
            time.sleep(0.5)
            n = len(got)
            time.sleep(1.5)
            assert len(got) == n  # and with netem gone, nothing again
            assert wait_until(lambda: tokens == [True, False], 15.0), tokens
        assert slave.interrupt() == 0
