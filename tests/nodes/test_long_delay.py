"""Long delays: the system works at 30 s one way (real processes through netem) and 60 s (lock-step).

The real run takes a round trip of 60 s at least, so it is started first (a
module fixture) and runs while the lock-step simulation at 60 s one way is
computed beside it; the real-process test then waits for its round trip.
Buffers are sized from delay x rate and bounded: netem's delay lines hold
delay x rate messages per channel (and have a queue limit of twice that plus a
second), the lock-step link the same. Memory over ten minutes is measured by
``bench/bench_memory.py`` (docs/reliability.md), not here.
"""

from __future__ import annotations

import time

import pytest

from tests.helpers.faults import Node, ep, free_ports, measured, robot_id, rss_mib
from tests.helpers.nodes import read_json

pytestmark = [pytest.mark.network, pytest.mark.slow]

DELAY_S = 30.0
RATE_HZ = 100.0  # cmd and state


@pytest.fixture(scope="module")
def run30(tmp_path_factory):
    """slave + netem (30 s each way) + master, started now; killed at the end of the module."""
    d = tmp_path_factory.mktemp("delay30")
    pa, pb = free_ports(2)
    robot = robot_id("ld")
    started = []
    try:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "1", "--stats",
                               str(d / "slave.json")], d)
        started.append(slave)
        slave.wait_for("running")
        netem = Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--master-listen", ep(pb), "--delay",
                               f"{DELAY_S:g}", "--status-every", "1", "--stats", str(d / "netem.json")], d)
        started.append(netem)
        netem.wait_for("running")
        master = Node("master", ["--robot", robot, "--connect", ep(pb), "--status-every", "1", "--stats",
                                 str(d / "master.json")], d)
        started.append(master)
        master.wait_for("running")
        yield {"dir": d, "slave": slave, "netem": netem, "master": master, "t0": time.monotonic(), "rss": []}
    finally:
        for n in started:
            n.kill()


@pytest.mark.usefixtures("run30")  # started first: its round trip overlaps this test
def test_lock_step_at_60s_one_way_identifies_the_environment_and_its_link_holds_delay_x_rate_messages():
    from common.app import scenario as scenario_mod
    from common.app.sim_cmd import simulate

    sc = scenario_mod.load("paper", {"link.delay_s": 60.0, "duration_s": 240.0})
    m = simulate(sc, None, plots=False)
    truth = m["truth"]
    assert m["params_valid"] and abs(m["params"]["stiffness"] - truth["stiffness"]) < 0.02 * truth["stiffness"]
    assert abs(m["params"]["damping"] - truth["damping"]) < 0.2 * truth["damping"]
    # the virtual model, corrected from 120 s old data, tracks the real force within a few % of its peak
    assert m["evaluated_s"] > 30 and m["force_rms_error_N"] < 0.1 * m["force_peak_N"], m["force_rms_error_N"]
    # the delay line holds one delay of messages and no more: 60 s x 100 Hz commands, and states (+ params)
    m2s, s2m = m["stats"]["m2s"], m["stats"]["s2m"]
    assert 60 * RATE_HZ <= m2s["max_held"] <= 60 * RATE_HZ + 5
    assert 60 * RATE_HZ <= s2m["max_held"] <= 60 * (RATE_HZ + 10) + 5
    measured("sim-60s", force_rms_error_N=round(m["force_rms_error_N"], 3), force_peak_N=round(m["force_peak_N"], 2),
             params=m["params"], evaluated_s=round(m["evaluated_s"], 1), m2s_max_held=m2s["max_held"],
             s2m_max_held=s2m["max_held"])


def test_real_processes_at_30s_one_way_close_the_loop_with_buffers_sized_from_delay_x_rate(run30):
    r = run30
    slave, netem, master = r["slave"], r["netem"], r["master"]
    rss = {}
    # halfway: commands have reached the slave (30 s), states the master; nothing has come back yet
    time.sleep(max(0.0, r["t0"] + 40.0 - time.monotonic()))
    rss["40s"] = {n.role: rss_mib(n.pid) for n in (slave, netem, master)}
    assert "watchdog ok" in slave.lines(" t=")[-1], slave.lines(" t=")[-1]
    # a round trip and some: states answering commands are back, the master measures 60 s
    time.sleep(max(0.0, r["t0"] + 2 * DELAY_S + 4.0 - time.monotonic()))
    rss["64s"] = {n.role: rss_mib(n.pid) for n in (slave, netem, master)}
    for n in (slave, netem, master):
        assert n.alive(), n.text()[-2000:]
    last = master.lines(" t=")[-1]
    assert "rtt 60.0" in last and "slave ok" in last, last
    assert master.interrupt() == 0
    assert netem.interrupt() == 0
    assert slave.interrupt() == 0
    ms, ns_, ss = (read_json(r["dir"] / f"{x}.json") for x in ("master", "netem", "slave"))
    # 50 ms: on top of netem's 2 x 30 s come both loops' lateness (the command's tick, the echo's tick: medians of
    # 3-6 ms beside a CPU hog per core, docs/performance.md) and netem's publish lateness (sub-ms)
    assert abs(ms["link"]["rtt_s"] - 2 * DELAY_S) < 0.05, ms["link"]
    assert ms["link"]["max_round_trip_s"] == 200.0 and ms["link"]["unanswerable"] == 0, ms["link"]
    # the slave touched the object 30 s after the master's command to, the master heard of it 30 s later and moved
    # its virtual object there (eq. 1's geometry); SALS is identifying the dynamics on the slave meanwhile
    assert ss["contact_episodes"] >= 1 and ss["sals_samples"] > 0 and ms["contact_updates"] >= 1, (ss, ms)
    # netem's delay lines held one delay of messages per channel, far below their limit
    for ch in ("m2s.cmd", "s2m.state"):
        sh = ns_["shapers"][ch]
        assert DELAY_S * RATE_HZ * 0.99 <= sh["max_held"] <= DELAY_S * RATE_HZ * 1.01 + 5, (ch, sh)
        assert sh["overflow"] == 0 and sh["lost"] == 0
    from netem.shaper import ShapeConfig

    limit = ShapeConfig(**ns_["config"]["m2s.cmd"]).effective_queue_limit
    assert limit == 2 * 1000 * (DELAY_S + 1)  # twice expected_rate x (delay + 1 s)
    # memory: the first round trip fills the buffers; what the nodes hold does not depend on how long they run
    grew = {k: round(rss["64s"][k] - rss["40s"][k], 1) for k in rss["40s"]}
    assert all(v < 30.0 for v in grew.values()), rss
    measured("real-30s", rtt_s=round(ms["link"]["rtt_s"], 4), netem_max_held={c: ns_["shapers"][c]["max_held"] for c
                                                                              in ("m2s.cmd", "s2m.state")},
             queue_limit=limit, rss_mib=rss, contact_updates=ms["contact_updates"], slave_cmd_rx=ss["counts"]["cmd_rx"])


def test_a_round_trip_longer_than_the_masters_max_round_trip_is_said_in_one_line_and_counted(tmp_path):
    """Real processes: netem 0.6 s each way, a master told the round trip is at most 0.5 s."""
    pa, pb = free_ports(2)
    robot = robot_id("mr")
    started = []
    try:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--stats", str(tmp_path / "slave.json")],
                     tmp_path)
        started.append(slave)
        slave.wait_for("running")
        netem = Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--master-listen", ep(pb), "--delay",
                               "0.6"], tmp_path)
        started.append(netem)
        netem.wait_for("running")
        master = Node("master", ["--robot", robot, "--connect", ep(pb), "--max-round-trip", "0.5", "--status-every",
                                 "0.5", "--stats", str(tmp_path / "master.json")], tmp_path)
        started.append(master)
        master.wait_for("running")
        t_warn = master.wait_for("longer than --max-round-trip 0.5 s", 20.0)
        time.sleep(1.0)
        assert master.alive() and slave.alive()
        assert master.interrupt() == 0
        ms = read_json(tmp_path / "master.json")
        assert ms["link"]["unanswerable"] > 50 and ms["link"]["rtt_s"] is None and ms["link"]["states"] > 100, ms
        assert ms["link"]["max_round_trip_s"] == 0.5
        line = master.lines("longer than --max-round-trip")
        assert len(line) == 1, line  # said once, then counted
        measured("max-round-trip", warned_after_master_start_s=round(t_warn - master.t_start, 2),
                 unanswerable=ms["link"]["unanswerable"])
    finally:
        for n in started:
            n.kill()
