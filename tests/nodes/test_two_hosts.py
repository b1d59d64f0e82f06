"""Slave and master on two hosts: two Linux network namespaces joined by a veth pair.

Host A (namespace ``tvpma-*``) has 10.231.0.1/30, host B (``tvpmb-*``)
10.231.0.2/30, on their own veth pair and nowhere else; nothing else is
routed. Each node runs in its host's namespace (``ip netns exec``). Needs
root and ``ip``; skipped with the reason otherwise. The namespaces (and with
them the veth pair) are removed in a ``finally``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid

import pytest

from tests.helpers.nodes import Proc, processes, read_json, robot_id

pytestmark = pytest.mark.network

ADDR_A, ADDR_B = "10.231.0.1", "10.231.0.2"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture(scope="module")
def hosts():
    if shutil.which("ip") is None:
        pytest.skip("the `ip` command (iproute2) is not installed")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = uuid.uuid4().hex[:6]
    ns_a, ns_b = f"tvpma-{tag}", f"tvpmb-{tag}"
    veth_a, veth_b = f"tva{tag}", f"tvb{tag}"
    made: list[str] = []
    try:
        for ns in (ns_a, ns_b):
            r = _ip("netns", "add", ns)
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace here: {r.stderr.strip()}")
            made.append(ns)
        steps = [
            ("link", "add", veth_a, "type", "veth", "peer", "name", veth_b),
            ("link", "set", veth_a, "netns", ns_a),
            ("link", "set", veth_b, "netns", ns_b),
            ("-n", ns_a, "addr", "add", f"{ADDR_A}/30", "dev", veth_a),
            ("-n", ns_b, "addr", "add", f"{ADDR_B}/30", "dev", veth_b),
            ("-n", ns_a, "link", "set", veth_a, "up"),
            ("-n", ns_b, "link", "set", veth_b, "up"),
            ("-n", ns_a, "link", "set", "lo", "up"),
            ("-n", ns_b, "link", "set", "lo", "up"),
        ]
        for s in steps:
            r = _ip(*s)
            if r.returncode != 0:
                pytest.skip(f"cannot set up the veth pair ({' '.join(s)}): {r.stderr.strip()}")
        if shutil.which("ping"):
            r = subprocess.run(["ip", "netns", "exec", ns_b, "ping", "-c", "1", "-W", "2", ADDR_A],
                               capture_output=True, text=True, timeout=10)
            if r.returncode != 0:
                pytest.skip(f"the veth pair does not carry traffic: {r.stdout.strip()} {r.stderr.strip()}")
        yield {"a": ["ip", "netns", "exec", ns_a], "b": ["ip", "netns", "exec", ns_b]}
    finally:
        for ns in made:
            _ip("netns", "del", ns)  # removes the veth pair with it
        if _ip("link", "show", veth_a).returncode == 0:  # pragma: no cover - only if the move failed
            _ip("link", "del", veth_a)


def test_slave_on_host_a_and_master_on_host_b_peer_to_peer(hosts, tmp_path):
    robot = robot_id("2h")
    with processes() as procs:
        slave = Proc("slave", ["--robot", robot, "--listen", f"tcp/{ADDR_A}:7447", "--stats", str(tmp_path / "s.json")],
                     tmp_path, prefix=hosts["a"])
        procs.append(slave)
        slave.wait_for("running")
        master = Proc("master", ["--robot", robot, "--connect", f"tcp/{ADDR_A}:7447", "--duration", "5",
                                 "--stats", str(tmp_path / "m.json")], tmp_path, prefix=hosts["b"])
        procs.append(master)
        assert master.proc.wait(timeout=40) == 0, master.text()
        assert slave.interrupt() == 0
    m, s = read_json(tmp_path / "m.json"), read_json(tmp_path / "s.json")
    assert m["link"]["states"] > 300 and m["link"]["states_lost"] == 0
    # veth: the round trip is the servo period plus microseconds, 20 ms allowed, + both loops' p99 lateness in
    # this run (a command waits for the slave's next tick, the echo for the master's; beside CPU hogs 40 ms each)
    late_s = 1e-3 * ((m["loop"]["p99_ms"] or 0.0) + (s["loop"]["p99_ms"] or 0.0))
    assert m["link"]["rtt_s"] < 0.02 + late_s, (m["link"], late_s)
    assert s["counts"]["cmd_rx"] > 300 and s["rejected"]["total"] == 0


def test_slave_on_host_a_and_master_with_netem_on_host_b(hosts, tmp_path):
    robot = robot_id("2hn")
    delay_s = 0.5
    with processes() as procs:
        slave = Proc("slave", ["--robot", robot, "--listen", f"tcp/{ADDR_A}:7450", "--stats", str(tmp_path / "s.json")],
                     tmp_path, prefix=hosts["a"])
        procs.append(slave)
        slave.wait_for("running")
        netem = Proc("netem", ["--robot", robot, "--slave-connect", f"tcp/{ADDR_A}:7450", "--master-listen",
                               "tcp/127.0.0.1:7451", "--delay", f"{delay_s:g}"], tmp_path, prefix=hosts["b"])
        procs.append(netem)
        netem.wait_for("running")
        master = Proc("master", ["--robot", robot, "--connect", "tcp/127.0.0.1:7451", "--duration", "6",
                                 "--stats", str(tmp_path / "m.json")], tmp_path, prefix=hosts["b"])
        procs.append(master)
        assert master.proc.wait(timeout=40) == 0, master.text()
        assert netem.interrupt() == 0
        assert slave.interrupt() == 0
    m, s = read_json(tmp_path / "m.json"), read_json(tmp_path / "s.json")
    assert m["link"]["states"] > 300
    late_s = 1e-3 * ((m["loop"]["p99_ms"] or 0.0) + (s["loop"]["p99_ms"] or 0.0))  # as above
    assert 2 * delay_s <= m["link"]["rtt_s"] < 2 * delay_s + 0.02 + late_s, (m["link"], late_s)
    assert s["counts"]["cmd_rx"] > 300
