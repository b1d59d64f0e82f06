"""Bounded costs (issue 13, items 9 and 10) on real nodes over loopback Zenoh.

Item 9: a payload over its key's limit used to be copied in full (``to_bytes``
in the subscriber callback, holding the interpreter lock) before the size
check: three 256 MB ``cmd`` payloads stalled the slave's servo 160-285 ms each
and the simulated drive's watchdog braked three times; netem kept every byte
it was offered; a 2 MiB frame of empty arrays stalled the master's loop with
``--vision-worker thread``.
Item 10: a model change cost the servo thread 16.8 ms (8 terms): 50 changes a
second made the slave miss a third of its periods.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time

import pytest

from common import wire
from tests.helpers.faults import (BareLoop, Commander, Node, ReferenceLoops, Tap, ep, free_ports, measured, nodes,
                                  robot_id, rss_mib, wait_until)
from tests.helpers.nodes import ROOT, read_json

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.network


PUT_BIG = r"""
import sys, time, zenoh
sys.path.insert(0, ".")
from common.shell.zenoh_session import make_config
with zenoh.open(make_config(connect=[sys.argv[1]])) as s:
    pub = s.declare_publisher(sys.argv[2], congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(1.0)
    print("connected", flush=True)
    for line in sys.stdin:
        pub.put(bytes(int(line)))
        print("sent", flush=True)
"""


class _Killable:
    def __init__(self, proc):
        self.proc = proc

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)


def _still(t):
    return 0.02, 0.0


def test_three_256_mb_commands_do_not_stall_the_servo_and_are_refused_as_oversize(tmp_path):
    (pa,) = free_ports(1)
    robot = robot_id("big")
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "0", "--stats",
                               str(tmp_path / "slave.json")], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(pa)])
        ns.append(tap)
        cmdr = Commander(tap.session, robot, _still)
        ns.append(cmdr)
        assert wait_until(lambda: (m := tap.last()) is not None and m["watchdog"] == "ok", 30.0)
        refs = ReferenceLoops(tmp_path)
        ns.append(refs)
        time.sleep(0.5)
        slave.signal(signal.SIGUSR1)
        refs.reset()
        time.sleep(0.3)
        # the attacker in a process of its own (a put of 256 MB holds the test's interpreter, and so its Commander)
        attacker = subprocess.Popen([sys.executable, "-c", PUT_BIG, ep(pa), wire.key(robot, "cmd")], cwd=ROOT,
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        ns.append(_Killable(attacker))
        assert attacker.stdout.readline().strip() == "connected"
        rss = []
        for size in (256 * 1024 * 1024, 3 * 1024 * 1024):  # over Zenoh's message limit; under it, over cmd's
            for _ in range(3):
                attacker.stdin.write(f"{size}\n")
                attacker.stdin.flush()
                assert attacker.stdout.readline().strip() == "sent"
                time.sleep(1.0)
                rss.append(rss_mib(slave.pid))
        time.sleep(0.5)
        states = tap.of()
        ref = refs.stop()
        assert slave.alive(), slave.text()[-2000:]
        cmdr.stop()
        assert slave.interrupt() == 0
    st = read_json(tmp_path / "slave.json")
    loop = st["loop"]
    measured("256MB-cmd", slave_loop=loop, bare_loop=ref["idle"], busy_loop=ref["busy"], drive_trips=st["drive_trips"],
             rejected=st["rejected"], watchdog_trips=st["watchdog_trips"], slave_rss_mib=rss)
    # the 256 MB ones never reach Python (Zenoh drops a message over MAX_MESSAGE_BYTES while reassembling it); the
    # 3 MiB ones are refused by the inbox from their length, uncopied, and counted
    assert st["rejected"]["by_fault"].get("oversize", 0) == 3, st["rejected"]
    assert max(rss) < rss[0] + 50, rss
    assert states[-1][1]["watchdog"] == "ok"  # still tracking the master's commands
    # the servo's worst lateness: what the machine's load alone does to the reference loops beside it (the worse of
    # an idle and a busy one), plus 50 ms; each payload used to cost 160-285 ms. A worst wake-up is one sample: beside
    # two CPU hogs one loop stalls ~30 ms more than another now and then (make test-loaded 12-25: the slave 58.5 ms,
    # the idle reference 28.7 ms, with nothing of the attack in the slave's log), so 20 ms was a coin toss there.
    # Drive trips are reported, not asserted: on this shared machine a bare loop alone stalls past the drive's 50 ms
    assert loop["max_ms"] <= ref["max_ms"] + 50.0, (loop, ref)


def nested_empty_arrays(budget: int) -> bytes:
    """About ``budget`` bytes of msgpack: 256-ary trees of empty arrays (one byte each), as one array."""
    parts, left = [], budget
    while left > 600:
        tree = b"\x90"
        while 3 + 256 * len(tree) <= left - 8:
            tree = b"\xdc\x01\x00" + tree * 256
        parts.append(tree)
        left -= len(tree)
    return b"\xdc" + len(parts).to_bytes(2, "big") + b"".join(parts)


def hostile_frame(seq: int, budget: int = 2 * 1024 * 1024) -> bytes:
    import msgpack

    head = msgpack.packb({"v": 1, "kind": "frame", "seq": seq, "t": 0.0, "jpeg": b"\xff\xd8\xff\xd9", "width": 640,
                          "height": 480, "quality": 80, "capture_t": 0.0, "x_s": 0.0, "f_s": 0.0, "px_per_m": None})
    assert head[0] == 0x8C  # a fixmap of 12: one more entry, "pad", holds the arrays
    return b"\x8d" + head[1:] + b"\xa3pad" + nested_empty_arrays(budget - len(head) - 8)


def test_a_2_mib_frame_of_nested_empty_arrays_does_not_stall_the_master_loop_with_the_vision_in_a_thread(tmp_path):
    (port,) = free_ports(1)
    robot = robot_id("nest")
    p = hostile_frame(1)
    assert 2_000_000 < len(p) <= wire.MAX_PAYLOAD_BYTES["frame"]
    t0 = time.perf_counter()
    with pytest.raises(wire.WireError):
        wire.decode(p, "frame")
    decode_ms = (time.perf_counter() - t0) * 1e3
    with nodes() as ns:
        feeder = Tap(robot, listen=[ep(port)], channels=())
        ns.append(feeder)
        master = Node("master", ["--robot", robot, "--connect", ep(port), "--status-every", "0", "--stats",
                                 str(tmp_path / "master.json"), "--vision-worker", "thread"], tmp_path)
        ns.append(master)
        master.wait_for("running")
        bare = BareLoop(tmp_path / "bare.json")
        ns.append(bare)
        pub = feeder.session.declare_publisher(wire.key(robot, "frame"),
                                               congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(1.0)
        master.signal(signal.SIGUSR1)
        bare.reset()
        time.sleep(0.3)
        for i in range(3):
            pub.put(hostile_frame(i + 1))
            time.sleep(1.0)
        b = bare.stop()
        assert master.interrupt() == 0
    st = read_json(tmp_path / "master.json")
    loop, v = st["loop"], st["vision"]
    measured("nested-frame", decode_ms=round(decode_ms, 2), master_loop=loop, bare_loop=b, vision=v)
    assert v["frames_rx"] == 3 and v["wire_rejected"] == 3, v
    assert decode_ms < 20.0  # refused after MAX_CONTAINERS arrays (it was 1.4 s for two million)
    # the loop's worst lateness: the machine's (the bare loop beside it) plus 100 ms; it was 1.36 s. A single
    # worst wake-up is one sample: on this shared VM one loop of two side by side stalls ~20-30 ms more than the
    # other now and then (measured 29 ms against a bare loop's 7 ms with nothing hostile in flight), so 20 ms
    # was a coin toss; 100 ms still tells the fixed node from the one that stalled for 1.36 s
    assert loop["max_ms"] <= b["max_ms"] + 100.0, (loop, b)


FLOOD_S = float(__import__("os").environ.get("TELEOP_FLOOD_S", "8"))


def test_netem_under_a_flood_keeps_its_memory_within_its_byte_budget_and_counts_what_it_refuses(tmp_path):
    pa, pb = free_ports(2)
    robot = robot_id("fl")
    budget_mib = 16
    with nodes() as ns:
        netem = Node("netem", ["--robot", robot, "--slave-listen", ep(pa), "--master-listen", ep(pb), "--delay", "5",
                               "--max-held-mib", str(budget_mib), "--status-every", "0", "--stats",
                               str(tmp_path / "netem.json")], tmp_path)
        ns.append(netem)
        netem.wait_for("running")
        watcher = Tap(robot, connect=[ep(pb)], channels=("state",))  # the master's side
        ns.append(watcher)
        flood = Tap(robot, connect=[ep(pa)], channels=())              # the slave's side
        ns.append(flood)
        time.sleep(1.0)
        rss0 = rss_mib(netem.pid)
        pub = flood.session.declare_publisher(wire.key(robot, "frame"),
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        # a camera frame's size (netem never decodes; 3 MiB ones: see docs/reliability.md)
        big = bytes(int(__import__("os").environ.get("TELEOP_FLOOD_BYTES", 60_000)))
        peak, sent, t_end, series = rss0, 0, time.monotonic() + FLOOD_S, []
        while time.monotonic() < t_end:
            pub.put(big)
            sent += 1
            if sent % 100 == 0:
                peak = max(peak, rss_mib(netem.pid) or 0.0)
            if sent % 2000 == 0:
                series.append(round(rss_mib(netem.pid) or 0.0))
        time.sleep(1.0)
        peak = max(peak, rss_mib(netem.pid) or 0.0)
        # the link still works: a state from the slave's side comes out on the master's side 5 s later
        st = wire.encode("state", seq=1, t=1.0, x_s=0.0, xd_s=0.0, f_s=0.0, motor_N=0.0, cmd_seq=-1, cmd_age_s=0.0,
                         in_contact=False, contact_position_m=None, watchdog="idle", limits=0)
        flood.session.put(wire.key(robot, "state"), st)
        assert wait_until(lambda: watcher.last() is not None, 10.0)
        assert netem.alive(), netem.text()[-2000:]
        assert netem.interrupt() == 0
    s = read_json(tmp_path / "netem.json")
    fr = s["shapers"]["s2m.frame"]
    measured("netem-flood", rss_series=series, sent=sent, sent_mib=round(sent * len(big) / 2**20), rss0_mib=rss0,
             rss_peak_mib=peak, frame_shaper=fr,
             inbox_over_budget=s["inbox_over_budget"])
    assert fr["over_budget"] + s["inbox_over_budget"] > 0 and fr["held_bytes"] <= budget_mib * 2**20
    # it held everything offered before (776 MB after 8 s, growing). Now: the shaper's and the inbox's budgets plus
    # Zenoh's buffers (a plateau of ~100 MiB measured over a 20 s flood of 60 kB messages at ~500 MB/s), and not
    # growing with the flood's length
    assert peak - rss0 <= 2 * budget_mib + 64, (rss0, peak, series)
    half = len(series) // 2
    assert half >= 2 and max(series[half:]) <= max(series[:half]) + 64, series


def _probing(t):  # into contact with the object (at 50 mm) and probing it: the raw window fills
    w = 2 * math.pi * 1.0
    return 0.065 + 0.006 * math.sin(w * t), 0.006 * w * math.cos(w * t)


EIGHT = [["mass", "damping", "stiffness", "coulomb", "hunt_crossley", "preload", "quadratic_damping",
          "cubic_stiffness"], ["mass", "damping", "stiffness", "coulomb", "hunt_crossley", "preload",
                               "quadratic_damping", "stribeck"]]


def test_fifty_model_changes_a_second_do_not_make_the_slave_miss_periods(tmp_path):
    from slave.model_gate import MODEL_MIN_INTERVAL_S

    # two slaves side by side, the same commands, both pressing the object; only the first gets the flood of model
    # changes. The second is the reference: a node as busy as it in every other way (Zenoh's threads, the servo,
    # SALS, the recording) on the same machine at the same time; a loop that does nothing, or one that burns a
    # fixed CPU time, is not (CI 12-25: the slave missed 38 % of its periods beside an idle loop's 32 %; here, one
    # CPU hog beside: 16.5 % against an idle loop's 10.8 % and a busy one's 4.1 %)
    pa, pb = free_ports(2)
    robot, robot_ref = robot_id("mc"), robot_id("mcref")
    window_s = 6.0
    with nodes() as ns:
        slaves, taps, cmdrs = [], [], []
        for name, rb, port in (("slave", robot, pa), ("slave_ref", robot_ref, pb)):
            sl = Node("slave", ["--robot", rb, "--listen", ep(port), "--status-every", "0", "--stats",
                                str(tmp_path / f"{name}.json")], tmp_path, name=name)
            ns.append(sl)
            slaves.append(sl)
        for sl, rb, port in zip(slaves, (robot, robot_ref), (pa, pb)):
            sl.wait_for("running")
            tap = Tap(rb, connect=[ep(port)], channels=("state", "params"))
            ns.append(tap)
            taps.append(tap)
            cmdr = Commander(tap.session, rb, _probing)
            ns.append(cmdr)
            cmdrs.append(cmdr)
        for tap in taps:
            assert wait_until(lambda: (m := tap.last()) is not None and m["in_contact"], 30.0)
        time.sleep(3.0)  # 1500 samples in contact: a full raw window, the costliest re-forming
        for sl in slaves:
            sl.signal(signal.SIGUSR1)  # the slaves' loop statistics from here to the end
        pub = taps[0].session.declare_publisher(wire.key(robot, "model"),
                                                congestion_control=zenoh.CongestionControl.BLOCK)
        t0, k = time.monotonic(), 0
        while time.monotonic() < t0 + window_s:
            k += 1
            pub.put(wire.encode("model", seq=k, t=float(k), model_id=k, terms=EIGHT[k % 2]))
            time.sleep(max(0.0, t0 + k / 50.0 - time.monotonic()))
        time.sleep(MODEL_MIN_INTERVAL_S + 0.5)  # the newest one is applied
        params = taps[0].last("params")
        for c in cmdrs:
            c.stop()
        for sl in slaves:
            assert sl.interrupt() == 0
    st, st_ref = read_json(tmp_path / "slave.json"), read_json(tmp_path / "slave_ref.json")
    loop, ref = st["loop"], st_ref["loop"]
    applied = len(slaves[0].lines(": model "))
    measured("model-changes", offered=k, applied=applied, slave_loop=loop, reference_slave_loop=ref,
             gate=st["model_changes"])
    assert k >= 0.9 * 50 * window_s
    assert applied <= window_s / MODEL_MIN_INTERVAL_S + 2, applied  # at most one a second
    assert params["model_id"] == k  # the newest one was applied in the end
    assert st_ref["counts"]["model_rx"] == 0 and len(slaves[1].lines(": model ")) == 0
    # 50 changes/s made the slave miss 34 % of its periods: now at most 3 points more than the slave beside it that
    # gets none (one change a second; formed at once, ~17 ms, it cost 1.7 %, and on a busy machine far more while
    # the loop caught up; now ~0.3 ms a period over ~30 periods and ~1 ms in the first)
    assert loop["missed_pct"] <= ref["missed_pct"] + 3.0, (loop, ref)
