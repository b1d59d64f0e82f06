"""A master restarted without --model: the slave must estimate *its* model again (issue 13, leftover (a)).

Before: a master announced a model only when one was asked for (``--model`` or the console). A slave that an
earlier master had switched to model 1 kept estimating it for the new master, whose model is its scenario's at
id 0: every params message then carried the old id and terms, and the new master refused them, for good. Now the
master announces its own model once a second from the start, and the slave takes a restarted master's model id
as it is (its liveliness token reappeared), also when it is below the current one.
"""

from __future__ import annotations

import time

import pytest

from tests.helpers.faults import Node, ep, free_ports, nodes, robot_id, wait_until

pytest.importorskip("zenoh")

pytestmark = pytest.mark.network


def _slave_on_model_1_of_a_killed_master(ns, tmp_path, robot, pa):
    """A slave that a master with --model switched to model 1 (mass, damping, stiffness, coulomb); the master
    killed and its liveliness token gone."""
    slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "0"], tmp_path)
    ns.append(slave)
    master = Node("master", ["--robot", robot, "--connect", ep(pa), "--status-every", "0",
                             "--model", "mass,damping,stiffness,coulomb"], tmp_path)
    ns.append(master)
    # the slave applies model 1 (at most one change a second: slave.model_gate)
    assert wait_until(lambda: "model 1: mass, damping, stiffness, coulomb" in slave.text(), 40.0), \
        slave.text()[-2000:]
    master.kill()
    time.sleep(1.0)  # its liveliness token goes (the slave notes the master gone)
    return slave


def test_a_master_restarted_without_model_brings_the_slave_back_to_its_own_model(tmp_path):
    (pa,) = free_ports(1)
    robot = robot_id("mm")
    with nodes() as ns:
        slave = _slave_on_model_1_of_a_killed_master(ns, tmp_path, robot, pa)
        master2 = Node("master", ["--robot", robot, "--connect", ep(pa), "--status-every", "0"], tmp_path,
                       name="master2")
        ns.append(master2)
        # the new master's model is its scenario's, id 0; announced within a second, applied within the next
        # (the gate: one change a second); 20 s covers the node's start on a loaded machine
        assert wait_until(lambda: "model 0: mass, damping, stiffness" in slave.text(), 20.0), \
            slave.text()[-2000:] + master2.text()[-1500:]
        assert "master is back" in slave.text()
        assert "Traceback" not in slave.text() + master2.text()


def test_a_restarted_master_with_the_same_model_id_and_other_terms_is_followed(tmp_path):
    """Review finding 3: both masters number their models from the start, so the new one's model can carry the id
    the slave already has (two --model: id 1 both) with other terms. The slave took only another id as the
    restarted master's: it stayed on the old terms and the new master refused its params for good."""
    from common.semantic import checked_model
    from tests.helpers.faults import Tap

    (pa,) = free_ports(1)
    robot = robot_id("mm2")
    with nodes() as ns:
        slave = _slave_on_model_1_of_a_killed_master(ns, tmp_path, robot, pa)
        tap = Tap(robot, connect=[ep(pa)], channels=("params",))
        ns.append(tap)
        master2 = Node("master", ["--robot", robot, "--connect", ep(pa), "--status-every", "0",
                                  "--model", "mass,damping,stiffness,hunt_crossley"], tmp_path, name="master2")
        ns.append(master2)
        specs = list(checked_model(["mass", "damping", "stiffness", "hunt_crossley"]).specs)
        # announced within a second, applied within the gate's next; 20 s covers the node's start when loaded
        assert wait_until(lambda: f"model 1: {', '.join(specs)}" in slave.text(), 20.0), slave.text()[-2000:]
        t_switch = time.monotonic()
        time.sleep(1.5)  # params of the old terms still in flight, and the refusal log's one line a second
        seen = len(master2.text())
        time.sleep(3.0)
        later = [m for _, m in tap.of("params", since=t_switch + 1.5)]
        assert later and all(m["model_id"] == 1 and list(m["terms"]) == specs for m in later), later[-1:]
        # the new master takes them: no more refusals for the model (it logged one a second before the fix)
        assert "model_mismatch" not in master2.text()[seen:], master2.text()[seen:][-1500:]
        assert "Traceback" not in slave.text() + master2.text()
