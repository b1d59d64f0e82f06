"""Faults injected into real processes over real Zenoh, and what survives them.

Every test starts real ``teleop`` processes (slave, netem, master, a Zenoh
router where one is used) on loopback ports and a robot id of its own, injects
the fault for real -- SIGKILL, SIGSTOP, netem's run-time ``cut``/``hold``
(``teleop netem --control``), a router killed and started again, a full tmpfs
-- and checks the slave's and the master's own outputs: the slave's ``state``
messages (1 kHz where timing matters), the nodes' logs and their ``--stats``.
Measured figures are printed as ``MEASURED {...}`` lines (``pytest -s``) and
collected in docs/reliability.md.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from common import wire
from common.control import LIMIT_FORCE, LIMIT_POSITION, LIMIT_VELOCITY
from common.shell.recording import read_recording, recording_info
from tests.helpers.faults import Commander, Node, Router, Tap, ep, free_ports, loop_slack_s, measured, nodes, robot_id, wait_until
from tests.helpers.nodes import read_json

pytestmark = pytest.mark.network

GAP_S = 0.1          # the slave's watchdog gap (its default)
PERIOD_S = 0.001     # one servo period
SLACK_S = 0.003      # this 2-core VM wakes a 1 kHz loop up to a few ms late now and then
HOLD_LIMIT_N = 10.0  # servo.hold_force_limit_N of the paper scenario
FORCE_LIMIT_N = 30.0  # servo.force_limit_N
V_MAX = 0.25         # servo.v_max_m_s
WORKSPACE = (-0.05, 0.15)


def _slave(tmp_path, robot, port, *extra, name="slave"):
    return Node("slave", ["--robot", robot, "--listen", ep(port), "--state-rate", "1000", "--watchdog", f"{GAP_S:g}",
                          "--status-every", "0.5", "--stats", str(tmp_path / f"{name}.json"), *extra], tmp_path,
                name=name)


def _netem(tmp_path, robot, pa, pb, *extra, name="netem"):
    return Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--master-listen", ep(pb), "--status-every",
                          "0.5", "--stats", str(tmp_path / f"{name}.json"), *extra], tmp_path, name=name, control=True)


def _master(tmp_path, robot, *connect, name="master", extra=()):
    args = ["--robot", robot, "--status-every", "0.2", "--stats", str(tmp_path / f"{name}.json")]
    for c in connect:
        args += ["--connect", c]
    return Node("master", args + list(extra), tmp_path, name=name)


def _slave_commanded_by_the_test(ns, tmp_path, robot, port, profile):
    """A slave, a tap on its state, and the test as its master sending ``profile``; all in ``ns``."""
    slave = _slave(tmp_path, robot, port)
    ns.append(slave)
    slave.wait_for("running")
    tap = Tap(robot, connect=[ep(port)])
    ns.append(tap)
    cmdr = Commander(tap.session, robot, profile)
    ns.append(cmdr)
    return slave, tap, cmdr


def _tracking(tap) -> bool:
    m = tap.last()
    return m is not None and m["watchdog"] == "ok" and m["xd_s"] > 0.01


def _hold_episode(states, after_t):
    """(index of the first `hold` state received after after_t, index of the first `ok` after it)."""
    i = next(i for i, (t, m) in enumerate(states) if t >= after_t and m["watchdog"] == "hold")
    j = next((j for j in range(i, len(states)) if states[j][1]["watchdog"] == "ok"), len(states))
    return i, j


# ---------------------------------------------------------------------------------------------------------------
# the same rules in the plain cores (time as an argument), fast

# ---------------------------------------------------------------------------------------------------------------
# the watchdog: master killed, master hung, link cut -> hold within the gap + one period, limited force, resume

FAULTS = {
    # name: (inject, recover); each takes the test's context and returns the test-clock time it acted
    "master-SIGKILL": (lambda c: c["master"].signal(signal.SIGKILL),
                       lambda c: c["start_master"]("master2")),
    "master-SIGSTOP": (lambda c: c["master"].signal(signal.SIGSTOP),
                       lambda c: c["master"].signal(signal.SIGCONT)),
    "link-cut": (lambda c: (c["netem"].control("cut m2s"), time.monotonic())[1],
                 lambda c: (c["netem"].control("pass m2s"), time.monotonic())[1]),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_when_commands_stop_the_slave_holds_within_its_gap_plus_one_period_with_limited_force_and_resumes(
        tmp_path, fault):
    pa, pb = free_ports(2)
    robot = robot_id("wd")
    inject, recover = FAULTS[fault]
    with nodes() as ns:
        slave = _slave(tmp_path, robot, pa)
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pa)])
        ns.append(tap)
        netem = _netem(tmp_path, robot, pa, pb)
        ns.append(netem)
        netem.wait_for("running")
        ctx = {"netem": netem}

        def start_master(name):
            m = _master(tmp_path, robot, ep(pb), name=name)
            ns.append(m)
            return m.t_start
        ctx["start_master"] = start_master
        start_master("master")
        ctx["master"] = ns[-1]
        # tracking: the simulated operator starts its approach 1 s after start; wait until the arm moves
        assert wait_until(lambda: _tracking(tap), 30.0), tap.last()
        time.sleep(0.3)
        t_fault = inject(ctx)
        assert wait_until(lambda: any(m["watchdog"] == "hold" for _, m in tap.of(since=t_fault)), 5.0), tap.last()
        time.sleep(0.7)
        t_recover = recover(ctx)
        assert wait_until(lambda: any(m["watchdog"] == "ok" for _, m in tap.of(since=t_recover)), 30.0), tap.last()
        time.sleep(0.3)
        states = tap.of()
        for n in ns:
            if isinstance(n, Node) and n.role == "master" and n.alive():
                assert n.interrupt() == 0
        assert slave.interrupt() == 0
    i, j = _hold_episode(states, t_fault - 0.05)
    first_hold = states[i][1]
    # on the slave's clock, the time from the newest command's arrival to the hold (zero commanded motion):
    # cmd_age_s counts from the period that applied it, at most one period after its arrival
    assert states[i - 1][1]["watchdog"] == "ok"  # the transition is in that period (states at 1 kHz)
    slack = loop_slack_s(tmp_path / "slave.json", SLACK_S)  # + the slave's own worst lateness in this run
    assert GAP_S - PERIOD_S < first_hold["cmd_age_s"] <= GAP_S + PERIOD_S + slack, (first_hold, slack)
    holding = [m for _, m in states[i:j]]
    # held with the reduced force limit, executing nothing meanwhile
    assert max(abs(m["motor_N"]) for m in holding) <= HOLD_LIMIT_N + 1e-9
    assert {m["cmd_seq"] for m in holding} == {first_hold["cmd_seq"]}
    # and the arm stands still 0.3 s into the hold, within 5 mm of where it was
    # (0.3 s of the slave's own time: 300 states at one per 1 kHz tick, whatever the test's receive delays)
    still = [m for _, m in states[i + 300:j]]
    assert still and max(abs(m["xd_s"]) for m in still) < 0.002
    assert max(m["x_s"] for m in still) - min(m["x_s"] for m in still) < 0.0005
    assert abs(still[-1]["x_s"] - first_hold["x_s"]) < 0.005
    # resumed on commands sent after the recovery: tracking again
    resumed = [m for _, m in states[j:]]
    assert resumed and resumed[0]["cmd_seq"] != first_hold["cmd_seq"]
    st = read_json(tmp_path / "slave.json")
    assert st["watchdog_trips"] >= 1 and st["rejected"]["total"] == 0
    if fault == "master-SIGKILL":
        assert st["counts"]["master_restarts"] == 1 and resumed[0]["cmd_seq"] < 1000  # the new master's numbering
    measured("watchdog", fault=fault, hold_after_last_command_s=round(first_hold["cmd_age_s"], 4),
             hold_seen_after_fault_s=round(states[i][0] - t_fault, 4), max_hold_force_N=round(
                 max(abs(m["motor_N"]) for m in holding), 3), resumed_after_recovery_s=round(states[j][0] - t_recover, 3),
             late_commands=st["late_commands"])


def test_a_slave_stalled_while_moving_leaves_the_arm_braked_by_its_drive_and_resumes_from_where_it_is(tmp_path):
    """SIGSTOP the slave for 0.4 s while its arm moves: its loop skips the periods it missed.

    Without the drive's own watchdog the simulated motor would keep pushing with its last command for the whole
    stall (the arm ran ~100 mm off in the lock-step version of this); with it the torque goes off 20 ms after the
    last write and the brake holds the arm. After SIGCONT the servo starts its filters and its reference afresh
    from the arm's position (no velocity spike from the jump over the gap) and follows the fresh commands.
    """
    (pa,) = free_ports(1)
    robot = robot_id("st")
    w = 2 * math.pi * 0.5

    def profile(t):  # +-30 mm at 0.5 Hz in free space: up to 0.094 m/s
        return 0.02 + 0.03 * math.sin(w * t), 0.03 * w * math.cos(w * t)
    with nodes() as ns:
        slave, tap, cmdr = _slave_commanded_by_the_test(ns, tmp_path, robot, pa, profile)
        # tracking the sine (not the first rate-limited move to it), near its fastest
        assert wait_until(lambda: (m := tap.last()) is not None and m["watchdog"] == "ok" and m["t"] > 1.0 and
                          not m["limits"] and abs(m["xd_s"]) > 0.07, 20.0)
        t_stop = slave.signal(signal.SIGSTOP)
        time.sleep(0.4)
        slave.signal(signal.SIGCONT)
        time.sleep(1.0)
        states = tap.of()
        assert slave.interrupt() == 0
    # the stall, on the slave's own clock: the largest gap between consecutive states (1 kHz)
    ts = [m["t"] for _, m in states]
    k = max(range(1, len(ts)), key=lambda i: ts[i] - ts[i - 1])
    before, after = states[k - 1][1], states[k][1]
    gap_s = after["t"] - before["t"]
    assert gap_s > 0.3, gap_s
    # the arm moved at most a few mm during the stall (braked), where 0.4 s at its speed would be 20-40 mm
    moved = abs(after["x_s"] - before["x_s"])
    assert moved < 0.005, (moved, before, after)
    window = [m for _, m in states[k:] if m["t"] < after["t"] + 0.2]
    assert max(abs(m["motor_N"]) for m in window) <= FORCE_LIMIT_N + 1e-9
    # resumed: tracking fresh commands again within 0.5 s of the slave's time
    resumed = [m for _, m in states[k:] if m["t"] > after["t"] + 0.5]
    assert resumed and all(m["watchdog"] == "ok" for m in resumed[-100:])
    st = read_json(tmp_path / "slave.json")
    assert st["servo_gaps"] >= 1 and st["drive_trips"] >= 1, st
    measured("slave-stall", stall_s=round(gap_s, 3), moved_during_stall_mm=round(moved * 1e3, 2),
             max_motor_after_N=round(max(abs(m["motor_N"]) for m in window), 2), servo_gaps=st["servo_gaps"],
             drive_trips=st["drive_trips"], late_commands=st["late_commands"], since_stop_s=round(
                 time.monotonic() - t_stop, 1))


def test_a_backlog_released_after_a_cut_is_refused_and_the_slave_resumes_only_on_fresh_commands(tmp_path):
    """netem holds the master's commands (store and forward) for 1.5 s, then releases them all at once."""
    pa, pb = free_ports(2)
    robot = robot_id("bl")
    delay_s = 0.05

    def profile(t):  # free motion, 10 mm around 20 mm, away from the object (50 mm)
        w = 2 * math.pi * 0.5
        return 0.02 + 0.01 * math.sin(w * t), 0.01 * w * math.cos(w * t)
    with nodes() as ns:
        slave = _slave(tmp_path, robot, pa)
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pa)])
        ns.append(tap)
        netem = _netem(tmp_path, robot, pa, pb, "--delay", f"{delay_s:g}")
        ns.append(netem)
        netem.wait_for("running")
        side = Tap(robot, connect=[ep(pb)], channels=())
        ns.append(side)
        cmdr = Commander(side.session, robot, profile)
        ns.append(cmdr)
        assert wait_until(lambda: (m := tap.last()) is not None and m["watchdog"] == "ok", 20.0)
        time.sleep(1.0)
        netem.control("hold m2s")
        t_hold = time.monotonic()
        assert wait_until(lambda: any(m["watchdog"] == "hold" for _, m in tap.of(since=t_hold)), 5.0)
        time.sleep(1.5)
        seq_before_pass = cmdr.seq
        netem.control("pass m2s")
        t_pass = time.monotonic()
        assert wait_until(lambda: any(m["watchdog"] == "ok" for _, m in tap.of(since=t_pass)), 5.0)
        time.sleep(0.5)
        cmdr.stop()
        states = tap.of()
        sent = dict(cmdr.sent)
        assert slave.interrupt() == 0
        assert netem.interrupt() == 0
    i, j = _hold_episode(states, t_hold)
    holding = [m for _, m in states[i:j]]
    assert max(abs(m["motor_N"]) for m in holding) <= HOLD_LIMIT_N + 1e-9
    assert {m["cmd_seq"] for m in holding} == {holding[0]["cmd_seq"]}  # the backlog moved nothing
    # every command executed after the release was sent at most the stale limit (the watchdog gap) before it
    # could have arrived had the link been up: fresh, never one of the seconds-old backlog
    executed = sorted({m["cmd_seq"] for _, m in states[j:]})
    oldest_ok = t_pass - delay_s - GAP_S - 0.02
    assert executed and all(sent[k] >= oldest_ok for k in executed), [(k, t_pass - sent[k]) for k in executed[:5]]
    st = read_json(tmp_path / "slave.json")
    backlog = sum(1 for k, t in sent.items() if t_hold - delay_s <= t < t_pass - delay_s - GAP_S and k < seq_before_pass)
    # every one of them reached the slave and was refused as late: netem forwards with congestion control BLOCK, so
    # a released burst is not thinned by Zenoh's drop-on-congestion while a loaded machine starves its transmit
    # thread (it was: 24 of 150 vanished). 5 = the commands (100 Hz) of the 50 ms netem may take on a loaded machine
    # to act on the 'hold' line: those pass before the hold starts, executed, not late
    assert st["late_commands"] >= backlog - 5, (st["late_commands"], backlog)
    ctl = read_json(tmp_path / "netem.json")["control"]
    assert [e["mode"] for e in ctl["events"]] == ["hold", "pass"]
    measured("backlog", held_s=round(t_pass - t_hold, 3), backlog_commands=backlog, refused_late=st["late_commands"],
             first_executed_age_s=round(t_pass - sent[executed[0]], 4), resumed_after_release_s=round(
                 states[j][0] - t_pass, 4))


# ---------------------------------------------------------------------------------------------------------------
# the slave killed and restarted: the master notices through liveliness, flags, keeps the model, resyncs

def _status_lines_after(node, marker: str) -> list[str]:
    lines = node.text().splitlines()
    k = next((i for i, ln in enumerate(lines) if marker in ln), None)
    return [] if k is None else [ln for ln in lines[k + 1:] if " t=" in ln and "|" in ln]


def test_a_killed_slave_is_noticed_through_liveliness_the_model_goes_on_flagged_and_a_restarted_slave_resyncs(
        tmp_path):
    pa, pb = free_ports(2)
    robot = robot_id("sr")
    delay_s = 0.2  # through netem, as deployed: tokens cross it with its delay
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--stats", str(tmp_path / "slave.json")], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        netem = _netem(tmp_path, robot, pa, pb, "--delay", f"{delay_s:g}")
        ns.append(netem)
        netem.wait_for("running")
        master = _master(tmp_path, robot, ep(pb))
        ns.append(master)
        # the master presses on the object and uses the slave's SALS estimates
        assert wait_until(lambda: any("contact yes" in ln and "params used 0 " not in ln and "params used" in ln
                                      for ln in master.lines(" t=")), 30.0), master.text()[-2000:]
        t_kill = slave.signal(signal.SIGKILL)
        slave.proc.wait(timeout=5)
        t_noticed = master.wait_for("slave lost (liveliness)", 10.0)
        time.sleep(1.0)
        during = _status_lines_after(master, "slave lost (liveliness)")
        slave2 = Node("slave", ["--robot", robot, "--listen", ep(pa), "--stats", str(tmp_path / "slave2.json")],
                      tmp_path, name="slave2")
        ns.append(slave2)
        t_up = slave2.wait_for("running")
        t_back = master.wait_for("slave is back", 20.0)

        def resynced():
            after = _status_lines_after(master, "slave is back")
            return any("resynchronising" not in ln and "SLAVE LOST" not in ln for ln in after[1:])
        assert wait_until(resynced, 30.0), master.text()[-2500:]
        t_resynced = time.monotonic()
        assert master.interrupt() == 0
        assert slave2.interrupt() == 0
        assert netem.interrupt() == 0
    # noticed within netem's delay (the token crosses it like a message) + 0.5 s: the drop goes through the slave's
    # TCP close, netem's Zenoh thread, netem's loop (its delay line), the master's Zenoh thread and the master's
    # loop; beside two CPU hogs each hop may wait for a time slice (0.43 s measured once under make test-loaded,
    # 0.2 s when idle). What the test proves is the mechanism, liveliness ("slave lost (liveliness)" above), long
    # before Zenoh's 10 s lease would have said it
    assert t_noticed - t_kill < delay_s + 0.5, t_noticed - t_kill
    # flagged in every status line while the slave was gone, the loop going on (its status lines keep coming)
    assert len(during) >= 3 and all("SLAVE LOST" in ln and "force from the virtual model" in ln for ln in during)
    st = read_json(tmp_path / "master.json")
    link = st["slave_link"]
    assert link["losses"] == 1 and link["returns"] == 1 and link["state"] == "up" and link["stale"] == []
    events = [e for _, e in link["events"]]
    # resynchronised piece by piece after the return: states, a new contact detection, a new SALS estimate
    assert events[0] == "lost" and events[1] == "back" and events[-1] == "resynced", events
    assert {"resynced state", "resynced contact", "resynced params", "resynced geometry"} <= set(events)
    s2 = read_json(tmp_path / "slave2.json")
    assert s2["contact_episodes"] >= 1 and s2["sals_samples"] > 0 and s2["counts"]["cmd_rx"] > 100
    assert st["loop"]["ticks"] > 0 and st["counts"]["slave_restarts"] == 1
    measured("slave-restart", noticed_after_kill_s=round(t_noticed - t_kill, 4), netem_delay_s=delay_s,
             back_after_restart_s=round(t_back - t_up, 3), resynced_after_back_s=round(t_resynced - t_back, 2),
             events=link["events"])


def test_netem_killed_mid_run_makes_both_sides_hold_and_flag_and_a_restarted_netem_joins_them_again(tmp_path):
    pa, pb = free_ports(2)
    robot = robot_id("nk")
    with nodes() as ns:
        slave = _slave(tmp_path, robot, pa)
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pa)])
        ns.append(tap)
        netem = _netem(tmp_path, robot, pa, pb, "--delay", "0.05")
        ns.append(netem)
        netem.wait_for("running")
        master = _master(tmp_path, robot, ep(pb))
        ns.append(master)
        assert wait_until(lambda: _tracking(tap), 30.0)
        t_kill = netem.signal(signal.SIGKILL)
        netem.proc.wait(timeout=5)
        t_lost = master.wait_for("slave lost (liveliness)", 15.0)
        assert wait_until(lambda: any(m["watchdog"] == "hold" for _, m in tap.of(since=t_kill)), 5.0)
        time.sleep(0.5)
        netem2 = _netem(tmp_path, robot, pa, pb, "--delay", "0.05", name="netem2")
        ns.append(netem2)
        t_up = netem2.wait_for("running")
        t_back = master.wait_for("slave is back", 20.0)
        t_master_back = slave.wait_for("master is back", 20.0)
        assert wait_until(lambda: any(m["watchdog"] == "ok" for _, m in tap.of(since=t_master_back)), 10.0)
        t_ok = next(t for t, m in tap.of(since=t_master_back) if m["watchdog"] == "ok")
        time.sleep(0.5)
        states = tap.of()
        assert master.interrupt() == 0
        assert netem2.interrupt() == 0
        assert slave.interrupt() == 0
    i, j = _hold_episode(states, t_kill - 0.05)
    slack = loop_slack_s(tmp_path / "slave.json", SLACK_S)  # + the slave's own worst lateness in this run
    assert GAP_S - PERIOD_S < states[i][1]["cmd_age_s"] <= GAP_S + PERIOD_S + slack, (states[i][1], slack)
    assert max(abs(m["motor_N"]) for _, m in states[i:j]) <= HOLD_LIMIT_N + 1e-9
    st, ms = read_json(tmp_path / "slave.json"), read_json(tmp_path / "master.json")
    assert st["counts"]["master_restarts"] == 1 and ms["counts"]["slave_restarts"] == 1
    assert ms["slave_link"]["losses"] == 1 and "state" not in ms["slave_link"]["stale"]
    assert states[-1][1]["watchdog"] == "ok"
    measured("netem-restart", master_noticed_s=round(t_lost - t_kill, 4), slave_hold_after_last_cmd_s=round(
        states[i][1]["cmd_age_s"], 4), rejoined_after_netem_up_s=round(t_back - t_up, 3),
        slave_tracking_after_netem_up_s=round(t_ok - t_up, 3))


def test_a_restarted_zenoh_router_is_rejoined_by_slave_and_master_which_hold_and_flag_meanwhile(tmp_path):
    pr, = free_ports(1)
    robot = robot_id("rr")
    client = ["--mode", "client", "--connect", ep(pr)]
    with nodes() as ns:
        router = Router(ep(pr))
        ns.append(router)
        slave = Node("slave", ["--robot", robot, "--state-rate", "1000", "--status-every", "0.5", "--stats",
                               str(tmp_path / "slave.json"), *client], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pr)])  # a peer of the router, as a client would be
        ns.append(tap)
        master = Node("master", ["--robot", robot, "--status-every", "0.2", "--stats", str(tmp_path / "master.json"),
                                 *client], tmp_path)
        ns.append(master)
        assert wait_until(lambda: _tracking(tap), 30.0)
        n_before = len(tap.of())
        t_kill = time.monotonic()
        router.kill()
        t_lost = master.wait_for("slave lost (liveliness)", 15.0)
        time.sleep(0.5)
        t_up = time.monotonic()  # the router process starts (it takes ~0.5 s to listen)
        router2 = Router(ep(pr))
        ns.append(router2)
        t_back = master.wait_for("slave is back", 20.0)
        slave.wait_for("master is back", 20.0)
        # the slave's log says how it fared meanwhile: it held (watchdog trip), then resumed on fresh commands
        assert wait_until(lambda: any(m["watchdog"] == "ok" for _, m in tap.of(since=t_up)), 20.0)
        t_ok = next(t for t, m in tap.of(since=t_up) if m["watchdog"] == "ok")
        time.sleep(0.5)
        assert master.interrupt() == 0
        assert slave.interrupt() == 0
    st, ms = read_json(tmp_path / "slave.json"), read_json(tmp_path / "master.json")
    assert st["watchdog_trips"] >= 1 and st["counts"]["master_restarts"] == 1
    assert ms["counts"]["slave_restarts"] == 1 and ms["slave_link"]["losses"] == 1
    assert len(tap.of()) > n_before
    measured("router-restart", master_noticed_s=round(t_lost - t_kill, 4), rejoined_after_router_up_s=round(
        t_back - t_up, 3), slave_tracking_after_router_up_s=round(t_ok - t_up, 3))


# ---------------------------------------------------------------------------------------------------------------
# recording: SIGKILL leaves a readable file up to the last flush; a full disk stops recording, not control

FLUSH_S = 0.5  # common.shell.recording.Recorder's flush interval


def _last_status_t(node) -> float:
    ts = [float(ln.split(" t=")[1].split("s")[0]) for ln in node.lines(" t=") if "|" in ln]
    return ts[-1] if ts else 0.0


def test_sigkill_of_any_node_leaves_its_recording_readable_up_to_the_last_flush(tmp_path):
    pa, pb = free_ports(2)
    robot = robot_id("rk")
    rec = {r: tmp_path / f"rec-{r}" for r in ("slave", "netem", "master")}
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "0.2", "--record",
                               str(rec["slave"])], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        netem = Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--master-listen", ep(pb), "--delay",
                               "0.05", "--status-every", "0.2", "--record", str(rec["netem"])], tmp_path)
        ns.append(netem)
        netem.wait_for("running")
        master = _master(tmp_path, robot, ep(pb), extra=["--record", str(rec["master"])])
        ns.append(master)
        assert wait_until(lambda: _last_status_t(master) > 3.0, 30.0)
        for n in (slave, netem, master):
            n.signal(signal.SIGKILL)
        for n in (slave, netem, master):
            n.proc.wait(timeout=5)
        last_status = {n.role: _last_status_t(n) for n in (slave, netem, master)}
    got = {}
    for role, d in rec.items():
        path = d / f"{role}.mcap"
        info = recording_info(path)
        records = list(read_recording(path))  # never raises on a cut file
        assert info["truncated"] is True and records, role
        assert len(records) == info["message_count"] > 100, role
        t_last = max(r.t_s for r in records)
        # everything up to the last flush is there: at most one flush interval (+ a status period and slack)
        # before the node's last status line
        assert t_last >= last_status[role] - FLUSH_S - 0.2 - 0.3, (role, t_last, last_status[role])
        keys = {r.topic for r in records}
        want = {"slave": ("cmd", "state"), "netem": ("cmd", "state"), "master": ("cmd", "state")}[role]
        assert {wire.key(robot, k) for k in want} <= keys, (role, keys)
        assert all(isinstance(r.msg, dict) for r in records)
        assert not (d / f"{role}_log.npz").exists()  # documented: the 1 kHz series is written at a clean exit
        got[role] = {"messages": len(records), "lost_tail_s": round(last_status[role] - t_last, 3)}
    measured("recording-sigkill", **got)


@pytest.fixture
def full_tmpfs(tmp_path):
    """A 128 KiB tmpfs (root only; skipped with the reason otherwise)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "tinyfs"
    mnt.mkdir()
    try:
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=128k", "tmpfs", str(mnt)], capture_output=True,
                             text=True, timeout=30)
        why = res.stderr.strip() or f"mount exited {res.returncode}"
    except (OSError, subprocess.SubprocessError) as e:
        res, why = None, str(e)
    if res is None or res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN): {why}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_stops_recording_with_a_clear_message_and_every_node_keeps_controlling(tmp_path, full_tmpfs):
    pa, pb = free_ports(2)
    robot = robot_id("df")
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "0.2", "--record",
                               str(full_tmpfs / "slave"), "--stats", str(tmp_path / "slave.json")], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pa)])
        ns.append(tap)
        netem = Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--master-listen", ep(pb), "--status-every",
                               "0.2", "--record", str(full_tmpfs / "netem"), "--stats", str(tmp_path / "netem.json")],
                     tmp_path)
        ns.append(netem)
        netem.wait_for("running")
        master = _master(tmp_path, robot, ep(pb), extra=["--record", str(full_tmpfs / "master")])
        ns.append(master)
        for n in (slave, netem, master):
            n.wait_for("disk full", 60.0)
        t_full = time.monotonic()
        n_status = {n.role: len(n.lines(" t=")) for n in (slave, netem, master)}
        time.sleep(2.0)
        after = tap.of(since=t_full + 0.2)
        assert master.alive() and slave.alive() and netem.alive()
        assert slave.interrupt() == 0  # its log and npz cannot be written: it says so and exits cleanly
        assert netem.interrupt() == 0
        assert master.interrupt() == 0  # the master too: its npz and json cannot be written, one line each
    # control went on: the slave kept publishing its state at 100 Hz, tracking the master's commands
    assert len(after) > 150 and all(m["watchdog"] == "ok" for _, m in after[-50:])
    assert len({m["cmd_seq"] for _, m in after}) > 100
    for n in (slave, netem, master):
        assert len(n.lines(" t=")) >= n_status[n.role] + 5, n.role  # status lines kept coming
        line = next(ln for ln in n.lines("disk full"))
        assert "(recording stopped)" in line and "No space left on device" in line, line
    for role in ("slave", "netem"):
        st = read_json(tmp_path / f"{role}.json")  # --stats on another disk: written as usual
        assert st["recording"]["failed"].startswith("disk full: ") and st["recording"]["dropped"] > 0
    ss = read_json(tmp_path / "slave.json")
    # its loop ticked on (a loaded 2-core VM misses some periods whatever the disk does: see the fuzz test's
    # baseline) and it switched the motor off at exit
    assert ss["loop"]["ticks"] > 0.75 * 1000 * ss["t_end_s"] and ss["hardware_state"] == "finalized", ss["loop"]
    assert "could not write" in slave.text() and "slave_log.npz" in slave.text()
    assert "could not write" in master.text() and "master_log.npz" in master.text()
    measured("disk-full", slave_dropped=ss["recording"]["dropped"], slave_loop_missed_pct=ss["loop"]["missed_pct"],
             states_after_full=len(after))


# ---------------------------------------------------------------------------------------------------------------
# bad commands: outside the workspace, too fast -> clamped by the slave, torque always limited

def test_commands_outside_the_workspace_or_too_fast_are_clamped_by_the_slave_and_its_force_is_always_limited(tmp_path):
    (pa,) = free_ports(1)
    robot = robot_id("cl")
    w = 2 * math.pi * 10.0
    phases = [  # (until t_s, name, profile)
        (1.0, "settle", lambda t: (0.02, 0.0)),
        (2.5, "far beyond the workspace, into the object", lambda t: (0.5, 0.0)),
        (3.5, "far below the workspace", lambda t: (-1.0, 0.0)),
        (4.0, "absurd feed-forward velocity", lambda t: (0.02, 1e3)),
        (5.0, "10 Hz, 2.5x the rate limit", lambda t: (0.02 + 0.01 * math.sin(w * t), 0.01 * w * math.cos(w * t))),
        (5.5, "settle again", lambda t: (0.02, 0.0)),
    ]

    def profile(t):
        for until, _, f in phases:
            if t < until:
                return f(t)
        return phases[-1][2](t)
    with nodes() as ns:
        slave, tap, cmdr = _slave_commanded_by_the_test(ns, tmp_path, robot, pa, profile)
        assert wait_until(lambda: cmdr.seq > 0 and (m := tap.last()) is not None and m["watchdog"] == "ok", 20.0)
        t0 = cmdr.t0
        time.sleep(max(0.0, t0 + phases[-1][0] - time.monotonic()))
        cmdr.paused = True  # commands stop: the slave holds
        time.sleep(0.5)
        states = tap.of()
        assert slave.interrupt() == 0
    by_phase = {}
    for (until, name, _), start in zip(phases, [0.0] + [p[0] for p in phases[:-1]]):
        by_phase[name] = [m for t, m in states if t0 + start + 0.05 <= t < t0 + until]
    allm = [m for _, m in states]
    # the motor never gets more than the software force limit, whatever is commanded
    assert max(abs(m["motor_N"]) for m in allm) <= FORCE_LIMIT_N + 1e-9
    # nor the arm a position outside the workspace
    assert min(m["x_s"] for m in allm) >= WORKSPACE[0] - 0.002
    assert max(m["x_s"] for m in allm) <= WORKSPACE[1]
    far, below = by_phase["far beyond the workspace, into the object"], by_phase["far below the workspace"]
    ff, fast = by_phase["absurd feed-forward velocity"], by_phase["10 Hz, 2.5x the rate limit"]
    assert all(m["limits"] & LIMIT_POSITION for m in far + below)  # clamped to the workspace, each period
    assert any(m["limits"] & LIMIT_VELOCITY for m in far) and any(m["limits"] & LIMIT_VELOCITY for m in below)
    assert any(m["limits"] & LIMIT_FORCE and abs(m["motor_N"]) == FORCE_LIMIT_N for m in far)  # pressing: saturated
    # pressed with the motor's limit (+ the arm's 2 N load); the impact itself is the arm's momentum, not the motor
    pressing = [m["f_s"] for m in far[-400:]]
    assert FORCE_LIMIT_N - 3.0 < float(np.median(pressing)) < FORCE_LIMIT_N + 2.5, float(np.median(pressing))
    assert any(m["limits"] & (LIMIT_POSITION | LIMIT_VELOCITY) for m in ff)
    assert sum(1 for m in fast if m["limits"] & LIMIT_VELOCITY) > 0.2 * len(fast)
    # a plain jump far away: the arm follows the rate-limited reference, no faster (PD overshoot aside)
    assert max(abs(m["xd_s"]) for m in below) <= 1.1 * V_MAX
    # holding after the commands stop: the reduced force limit
    hold = [m for m in allm if m["watchdog"] == "hold"]
    assert hold and max(abs(m["motor_N"]) for m in hold) <= HOLD_LIMIT_N + 1e-9
    measured("clamp", states=len(allm), max_motor_N=max(abs(m["motor_N"]) for m in allm),
             x_range_m=[min(m["x_s"] for m in allm), max(m["x_s"] for m in allm)],
             max_speed_m_s=round(max(abs(m["xd_s"]) for m in allm), 4), pressing_force_N=round(
                 float(np.median(pressing)), 2), impact_peak_force_N=round(max(m["f_s"] for m in far), 1))


# ---------------------------------------------------------------------------------------------------------------
# duplicated, reordered and replayed messages never move the arm (or the model) backwards in time

def test_duplicated_reordered_and_replayed_messages_never_move_the_arm_or_the_model_backwards_in_time(tmp_path):
    import threading

    pa, pb, pc = free_ports(3)
    robot = robot_id("dr")
    shaping = ["--delay", "0.05", "--duplicate", "0.2", "--reorder", "0.2", "--seed", "5"]
    replays: list = []
    with nodes() as ns:
        slave = _slave(tmp_path, robot, pa, "--state-rate", "200")
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pa)])
        ns.append(tap)
        # netem listens on the slave's network too (pc, opened deliberately: nodes no longer gossip, so a session
        # that connected to the slave alone would never hear netem's commands)
        netem = _netem(tmp_path, robot, pa, pb, *shaping, "--slave-listen", ep(pc))
        ns.append(netem)
        # states go nowhere (counted as cut) until the master is there to hear them: every count compares
        netem.control("cut s2m")
        netem.wait_for("running")
        master = _master(tmp_path, robot, ep(pb))
        ns.append(master)
        # the replay attacker: on the slave's network, it captures the commands netem delivers and publishes
        # each again, byte for byte, 0.3 s later
        attacker = Tap(robot, connect=[ep(pa), ep(pc)], channels=())
        ns.append(attacker)
        captured: list = []
        seen: set = set()
        lock = threading.Lock()

        def capture(sample):
            b = sample.payload.to_bytes()
            with lock:
                if b not in seen:
                    seen.add(b)
                    captured.append((time.monotonic(), b))
        attacker._subs.append(attacker.session.declare_subscriber(wire.key(robot, "cmd"), capture))
        pub = attacker.session.declare_publisher(wire.key(robot, "cmd"),
                                                 congestion_control=__import__("zenoh").CongestionControl.BLOCK)
        assert wait_until(lambda: _tracking(tap), 30.0)  # the master is connected: it hears what netem sends now
        netem.control("pass s2m")
        # the replays start now, each 0.3 s after its capture: what was captured while the master connected (1-2 s
        # of commands) is dropped, not sent at once — such a burst of 16 or more old, consistent commands with none
        # of the master's between them is a different attack, the sequence takeover (the slave follows it and
        # counts a `seq_resync`: docs/reliability.md; tests/core/test_step_guard_flood.py), which made this test
        # depend on how long the connection took
        with lock:
            captured.clear()
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            with lock:
                due = [c for c in captured if c[0] < time.monotonic() - 0.3]
                captured[:] = [c for c in captured if c[0] >= time.monotonic() - 0.3]
            for _, b in due:
                pub.put(b)
                replays.append(b)
            time.sleep(0.01)
        # stop in an order that makes the counts comparable: netem stops delivering commands (cut, counted), the slave
        # stops once the last of them arrived, the master once the slave's last states arrived
        netem.control("cut m2s")
        time.sleep(0.4)
        states = tap.of()
        assert slave.interrupt() == 0
        time.sleep(0.4)
        assert netem.interrupt() == 0
        assert master.interrupt() == 0
    seqs = [m["cmd_seq"] for _, m in states]
    assert all(b >= a for a, b in zip(seqs, seqs[1:]))  # the executed command never goes back
    st, ms, ns_ = read_json(tmp_path / "slave.json"), read_json(tmp_path / "master.json"), read_json(
        tmp_path / "netem.json")
    m2s, s2m = ns_["shapers"]["m2s.cmd"], ns_["shapers"]["s2m.state"]
    assert m2s["duplicated"] > 50 and m2s["reordered"] > 50 and s2m["duplicated"] > 50 and s2m["reordered"] > 50
    # every command that reached the slave was decoded; the old ones (netem's duplicates and overtaken ones, and
    # the replays) were refused by sequence number. netem forwards `cmd` with congestion control *block* (issue 15:
    # with *drop*, a burst was thinned whenever a loaded machine starved Zenoh's transmit thread); the 3 % kept
    sent_to_slave = m2s["delivered"] - ns_["control"]["cut_dropped"]["m2s"] + len(replays)
    # the upper bound has one command of slack: once, under make test-loaded, the slave counted one more than netem
    # and the attacker sent (1,055 of 1,054: a replay delivered by two routes is suspected, not proven)
    assert 0.97 * sent_to_slave <= st["counts"]["cmd_rx"] <= sent_to_slave + 1, (st["counts"]["cmd_rx"], m2s,
                                                                                len(replays))
    assert st["stale_commands"] >= 0.97 * len(replays) and len(replays) > 300
    # the master's side: duplicated or overtaken states are ignored (at 200 Hz with 50 ms of delay a state that
    # skips the delay overtakes 10 others, which then all arrive too late to be used), the others used
    got = ms["link"]["states"] + ms["slave_link"]["stale_states"]
    sent_to_master = s2m["delivered"] - ns_["control"]["cut_dropped"]["s2m"]
    assert 0.99 * sent_to_master <= got <= sent_to_master, (got, ms["link"], s2m, ns_["control"])
    assert ms["slave_link"]["stale_states"] >= s2m["duplicated"] // 2
    assert ms["rejected"]["total"] == 0 and st["rejected"]["total"] == 0
    measured("dup-reorder-replay", netem_m2s=m2s, netem_s2m=s2m, replays=len(replays), cmd_sent_to_slave=sent_to_slave,
             cmd_received=st["counts"]["cmd_rx"], states_sent_to_master=sent_to_master, states_received=got,
             slave_stale=st["stale_commands"], slave_late=st["late_commands"], master_stale_states=ms["slave_link"][
                 "stale_states"], master_states=ms["link"]["states"])


# ---------------------------------------------------------------------------------------------------------------
# SALS without excitation, with saturated and spiking sensors: nothing non-finite leaves the slave, and the
# master uses exactly the estimates flagged valid

def _all_finite(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_all_finite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return all(_all_finite(v) for v in obj)
    return True


def test_sals_without_excitation_saturated_and_spiking_sensors_sends_nothing_non_finite_and_the_master_uses_only_valid_estimates(tmp_path):
    import msgpack

    (pa, pm) = free_ports(2)
    robot = robot_id("sa")
    scenario = tmp_path / "bad_sensors.toml"
    # the force sensor saturates at 12 N (the servo can push 30 N) and spikes by 20 N in 0.5 % of its samples
    scenario.write_text('extends = "paper"\nname = "bad-sensors"\n[sensors]\nforce_range_N = 12.0\n'
                        'outlier_rate = 0.005\noutlier_N = 20.0\n')

    def profile(t):
        if t < 1.0:
            return 0.02 * t, 0.02
        if t < 2.0:
            return 0.02, 0.0                    # free motion, still: nothing to identify
        if t < 3.0:
            return 0.02 + 0.065 * (t - 2.0), 0.065  # into the object, past the sensor's range
        if t < 4.5:
            return 0.085, 0.0                   # pressing, saturated and still: no excitation
        if t < 10.0:
            w = 2 * math.pi * 1.0
            return 0.065 + 0.006 * math.sin(w * (t - 4.5)), 0.006 * w * math.cos(w * (t - 4.5))  # probing
        return 0.065, 0.0                       # still again
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--scenario", str(scenario), "--status-every",
                               "0.5", "--stats", str(tmp_path / "slave.json")], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pa)], channels=("state", "params"), raw=True)
        ns.append(tap)
        cmdr = Commander(tap.session, robot, profile)
        ns.append(cmdr)
        time.sleep(max(0.0, cmdr.t0 + 11.0 - time.monotonic()))
        cmdr.stop()
        raw = list(tap.raw)
        bad = list(tap.bad)
        assert slave.interrupt() == 0
        # the master: the slave's estimates, as they came, are all it hears on `params`
        with_params = [b for _, ch, b in raw if ch == "params"]
        master = _master(tmp_path, robot, ep(pm), name="master")
        ns.append(master)
        feeder = Tap(robot, listen=[ep(pm)], channels=())
        ns.append(feeder)
        master.wait_for("running")
        pub = feeder.session.declare_publisher(wire.key(robot, "params"),
                                               congestion_control=__import__("zenoh").CongestionControl.BLOCK)
        time.sleep(1.0)
        for b in with_params:
            pub.put(b)
            time.sleep(0.002)
        time.sleep(0.5)
        assert master.interrupt() == 0
    assert bad == []  # every message the slave sent decodes: no nan, no inf, in range
    for _, ch, b in raw:  # and, read as raw msgpack, not one float is non-finite
        assert _all_finite(msgpack.unpackb(b, raw=False)), (ch, msgpack.unpackb(b, raw=False))
    params = [msgpack.unpackb(b, raw=False) for b in with_params]
    valid = [p for p in params if p["valid"]]
    st = read_json(tmp_path / "slave.json")
    assert st["force_saturated"] > 100 and st["force_outliers"] > 5 and st["sals_samples"] > 1000
    assert valid and len(valid) < len(params)  # the slave said both: valid estimates, and invalid ones
    ms = read_json(tmp_path / "master.json")
    assert ms["counts"]["params_rx"] == len(params)
    assert ms["params_used"] == len(valid) and ms["params_rejected"] == len(params) - len(valid)
    import re

    reasons = sorted({re.sub(r"\d+(\.\d+)?", "#", p["reason"]) for p in params if not p["valid"]})
    measured("sals-bad-sensors", params=len(params), valid=len(valid), invalid_reasons=reasons,
             saturated=st["force_saturated"], outliers=st["force_outliers"], sals_samples=st["sals_samples"],
             final=st["final_params"], truth=st["truth"])
