"""The loops' mailbox over real Zenoh sessions (common/shell/zenoh_session.py ``PolledInbox``): Zenoh's own
queues, emptied by the loop into counted backlogs; a full Zenoh queue holds the sender back and loses nothing, a
flood on one key does not starve another."""

from __future__ import annotations

import socket
import threading
import time

import pytest
import zenoh

from common import wire

BLOCK = zenoh.CongestionControl.BLOCK  # a sender held back waits (the default, drop, would lose at its end)
from common.shell.zenoh_session import PolledInbox, make_config


def _endpoint() -> str:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def pair():
    ep = _endpoint()
    with zenoh.open(make_config(listen=[ep])) as rx, zenoh.open(make_config(connect=[ep])) as tx:
        yield rx, tx


@pytest.fixture
def trio():
    """A receiving session and two senders, each on a link of its own."""
    ep = _endpoint()
    with zenoh.open(make_config(listen=[ep])) as rx, zenoh.open(make_config(connect=[ep])) as tx, \
            zenoh.open(make_config(connect=[ep])) as other:
        yield rx, tx, other


def _drain_until(inbox, n, timeout_s=20.0):
    got = []
    end = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < end:
        got.extend(inbox.drain())
        time.sleep(0.001)  # a 1 kHz loop's period
    return got


def test_a_full_queue_holds_the_sender_back_and_every_sample_arrives_in_order(pair):
    rx, tx = pair
    inbox = PolledInbox({"cmd": 16, "model": 4}, clock=lambda: 7.0, limits=wire.MAX_PAYLOAD_BYTES)
    inbox.subscribe(rx, "teleop/r1/cmd")
    inbox.subscribe(rx, "teleop/r1/model")
    time.sleep(0.5)  # the subscriptions reach the other session
    pub = tx.declare_publisher("teleop/r1/cmd", congestion_control=zenoh.CongestionControl.BLOCK)
    n = 3000  # far more than the queue holds, sent while nobody takes from it
    for i in range(n):
        pub.put(i.to_bytes(4, "little"))
    tx.put("teleop/r1/model", b"m", congestion_control=BLOCK)
    tx.put("teleop/r1/cmd", b"x" * (wire.MAX_PAYLOAD_BYTES["cmd"] + 1), congestion_control=BLOCK)  # over the limit
    time.sleep(0.3)
    got = _drain_until(inbox, n + 2)
    cmds = [p for _t, k, p in got if k == "teleop/r1/cmd"]
    assert [int.from_bytes(p, "little") for p in cmds[:n]] == list(range(n))  # none lost, none reordered
    assert len(cmds) == n + 1 and len(cmds[-1]) == wire.MAX_PAYLOAD_BYTES["cmd"] + 1
    assert not isinstance(cmds[-1], bytes)  # an Oversize stands for the payload: its length only, not copied
    assert [p for _t, k, p in got if k == "teleop/r1/model"] == [b"m"]
    assert {t for t, _k, _p in got} == {7.0}  # stamped on the loop's clock when taken
    assert inbox.received == n + 2 and inbox.oversize == 1 and inbox.dropped == 0
    assert inbox.held_back >= 1  # some moves stopped on move_max: Zenoh's queue held the sender back


def test_a_drain_stops_on_its_budget_and_the_next_goes_on(pair):
    rx, tx = pair
    inbox = PolledInbox({"state": 1000}, budget_s=0.0002)
    inbox.subscribe(rx, "teleop/r1/state")
    time.sleep(0.5)
    for i in range(500):
        tx.put("teleop/r1/state", bytes([i % 256]), congestion_control=BLOCK)
    time.sleep(0.5)

    def slow(it):
        for item in it:
            time.sleep(0.00005)  # the caller's work on each sample counts against the budget
            yield item
    first = list(slow(inbox.drain()))
    assert 1 <= len(first) < 500 and inbox.budget_hits == 1
    rest = _drain_until(inbox, 500 - len(first))
    assert len(first) + len(rest) == 500


def test_a_key_without_a_capacity_is_refused(pair):
    rx, _tx = pair
    inbox = PolledInbox({"cmd": 8})
    with pytest.raises(ValueError, match="no capacity for channel 'state'"):
        inbox.subscribe(rx, "teleop/r1/state")
    with pytest.raises(ValueError, match=">= 1 sample"):
        PolledInbox({"cmd": 0})


def test_undeclaring_while_zenoh_is_held_back_does_not_hang(pair):
    rx, tx = pair
    inbox = PolledInbox({"cmd": 4})
    sub = inbox.subscribe(rx, "teleop/r1/cmd")
    time.sleep(0.5)
    pub = tx.declare_publisher("teleop/r1/cmd", congestion_control=zenoh.CongestionControl.BLOCK)
    sender = threading.Thread(target=lambda: [pub.put(b"c") for _ in range(20_000)], daemon=True)
    sender.start()
    time.sleep(0.3)  # the queue is full, Zenoh's receiving task waits on it
    t0 = time.monotonic()
    sub.undeclare()
    sender.join(10.0)
    # generous: an undeclare takes milliseconds; a hang would take for ever
    assert time.monotonic() - t0 < 5.0 and not sender.is_alive()



def test_a_flood_on_one_key_does_not_starve_another(trio):
    rx, tx, other = trio
    inbox = PolledInbox({"cmd": 256, "model": 16}, budget_s=0.0004)
    subs = [inbox.subscribe(rx, "teleop/r1/cmd"),  # subscribed first: emptied first, the key order alone would
            inbox.subscribe(rx, "teleop/r1/model")]  # leave the models behind the flood for good
    time.sleep(0.5)
    pub = tx.declare_publisher("teleop/r1/cmd", congestion_control=zenoh.CongestionControl.BLOCK)
    stop = threading.Event()

    def flood():  # as fast as the queue lets it: the cmd queue stays full
        while not stop.is_set():
            pub.put(b"c")
    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    try:
        time.sleep(0.3)
        for i in range(3):
            other.put("teleop/r1/model", bytes([i]), congestion_control=BLOCK)  # from another session: another link
        models, periods = [], 0
        while len(models) < 3 and periods < 200:
            for _t, k, p in inbox.drain():
                time.sleep(0.00005)  # the caller's work: a drain hands out a few entries only
                if k.endswith("model"):
                    models.append(p)
            periods += 1
            time.sleep(0.001)
    finally:
        stop.set()
        for sub in subs:
            sub.undeclare()  # lets a held-back sender go
        flooder.join(5.0)
    # the models came out within a few periods, in turn with the commands, not after the flood
    assert models == [b"\x00", b"\x01", b"\x02"] and periods < 20, (periods, len(inbox))
    assert inbox.budget_hits > 0  # the flood did fill every drain's budget


def test_a_backlog_beyond_its_size_drops_its_oldest_and_counts_them(pair):
    rx, tx = pair
    inbox = PolledInbox({"state": 64}, backlog={"state": 100}, move_max=64)
    inbox.subscribe(rx, "teleop/r1/state")
    time.sleep(0.5)
    n = 500
    for i in range(n):
        tx.put("teleop/r1/state", i.to_bytes(2, "little"), congestion_control=BLOCK)
    time.sleep(0.5)
    taken = []
    for _ in range(40):  # a loop that takes one entry a period: the backlog overflows
        it = inbox.drain()
        item = next(it, None)
        it.close()
        if item is not None:
            taken.append(int.from_bytes(item[2], "little"))
        time.sleep(0.001)
    rest = []
    while len(inbox):
        rest += [int.from_bytes(p, "little") for _t, _k, p in inbox.drain()]
    assert inbox.dropped > 0 and inbox.received == n
    assert len(taken) + len(rest) + inbox.dropped == n  # every one taken or counted
    assert taken == sorted(taken) and rest == sorted(rest) and rest[-1] == n - 1  # the newest kept


def test_sizes_are_checked():
    with pytest.raises(ValueError, match=">= 1 entry"):
        PolledInbox({"cmd": 8}, backlog={"cmd": 0})
    with pytest.raises(ValueError, match="move_max"):
        PolledInbox({"cmd": 8}, move_max=0)
