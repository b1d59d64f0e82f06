"""Exposure by default (issue 13, item 4): a node listens only where told and does not gossip.

Real nodes on loopback Zenoh. Before the fix the master, started with
``--connect`` only, listened on ``*:<random port>`` and gossip was on: a
session that connected only to the slave's port was told the master's
locators and connected to it, and could then publish ``state``/``params``
straight into the master's loop.
"""

from __future__ import annotations

import json
import time

import pytest

from common import wire
from common.shell.zenoh_session import make_config
from tests.helpers.faults import Node, Tap, ep, free_ports, measured, nodes, robot_id, wait_until
from tests.helpers.hostile import listening_tcp_ports

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.network


def _get(conf, path):
    return json.loads(conf.get_json(path))


def test_a_node_configured_with_connect_only_listens_nowhere_and_does_not_gossip():
    c = make_config(connect=["tcp/127.0.0.1:7447"])
    assert _get(c, "listen/endpoints") == []
    assert _get(c, "scouting/gossip/enabled") is False and _get(c, "scouting/multicast/enabled") is False
    c = make_config(listen=["tcp/127.0.0.1:7447"])
    assert _get(c, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(c, "scouting/gossip/enabled") is False
    c = make_config(connect=["tcp/127.0.0.1:7447"], scout=True)  # opened up deliberately
    assert _get(c, "scouting/gossip/enabled") is None and _get(c, "scouting/multicast/enabled") is True


def test_a_session_connected_only_to_the_slave_is_not_connected_to_the_master_nor_to_netem(tmp_path):
    pa, pb = free_ports(2)
    robot = robot_id("ex")
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "0"], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        master = Node("master", ["--robot", robot, "--connect", ep(pa), "--status-every", "0"], tmp_path)
        ns.append(master)
        tap = Tap(robot, connect=[ep(pa)], channels=("state",))
        ns.append(tap)
        assert wait_until(lambda: (m := tap.last()) is not None and m["watchdog"] == "ok", 30.0)  # master drives
        cmds: list = []
        tap._subs.append(tap.session.declare_subscriber(wire.key(robot, "cmd"), lambda s: cmds.append(1)))
        time.sleep(2.0)
        peers = list(tap.session.info.peers_zid())
        master_ports = listening_tcp_ports(master.pid)
        slave_ports = listening_tcp_ports(slave.pid)
        # netem's slave side (connect only) likewise
        netem = Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--master-listen", ep(pb),
                               "--status-every", "0"], tmp_path)
        ns.append(netem)
        netem.wait_for("running")
        time.sleep(1.0)
        netem_ports = listening_tcp_ports(netem.pid)
        peers_after = list(tap.session.info.peers_zid())
        for n in (slave, master, netem):
            assert n.alive(), n.text()[-2000:]
    measured("exposure", tap_peers=len(peers), tap_peers_with_netem=len(peers_after), master_listening=sorted(
        master_ports), slave_listening=sorted(slave_ports), netem_listening=sorted(netem_ports), cmds_heard=len(cmds))
    assert master_ports == set(), master_ports          # told to connect only: listens nowhere
    assert slave_ports == {pa}, slave_ports              # exactly where told
    assert netem_ports == {pb}, netem_ports              # its master side only
    assert len(peers) == 1 and len(peers_after) == 1     # the slave, and nothing it knows of
    assert cmds == []                                    # the master's commands go to the slave alone
