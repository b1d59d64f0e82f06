"""Fuzz: over 100 000 bad messages on every key every node subscribes to, through real Zenoh.

Slave, netem and master run as real processes (slave listens on A, netem joins
A and listens on B, the master connects to B, all tracking as usual). Two
fuzzing sessions of the test join the two networks: one on the slave's side,
one on the master's side, and each publishes bad payloads on all five keys --
``cmd`` and ``model`` (the slave's inputs: straight to it from the slave side,
through netem from the master side), ``state``, ``params`` and ``frame`` (the
master's: through netem from the slave side, straight from the master side).
netem's own five subscriptions see everything that crosses it. Most go
straight to the node (``DIRECT``); a tenth crosses netem's forwarding loop.
netem forwards ``model`` and ``params`` with congestion control *block*
(nothing lost) but ``cmd``, ``state`` and ``frame`` with *drop* (only the
newest matters): of those, a burst on a loaded machine may lose a few on the
way, which the test bounds (at most 5 %) instead of requiring exact counts.

The payloads: hypothesis draws a corpus of valid messages of every kind and
breaks each one in a way it chooses (a nan or inf float, a wrong type, a
missing field, a value out of range, the wrong kind, a newer version, an
oversized field or payload, a container over 256 entries, a non-str key, an
extension type, invalid UTF-8, trailing bytes, not a map); each broken message
is then varied cheaply (truncated, bytes flipped, floats overwritten with nan
or inf in place, trailing garbage). Every payload is checked with
``wire.decode`` before it is sent and only the rejected ones are sent (their
fault counted), so the test knows how many each node must reject and for what.

Published with congestion control *block* (none is lost on the way), paced so
that a node's inbox absorbs it. What must hold: no node exits, no traceback in
any log, each node's ``--stats`` counts every payload sent to it as rejected
(the slave and the master by fault; the master's frames go to its vision
worker, newest first: each is either rejected or overwritten by a newer one,
and all are counted), netem forwarded everything it received, and the servo
kept its period during the fuzz (its loop statistics, reset when the fuzz
starts).
"""

from __future__ import annotations

import os
import random
import signal
import time
from collections import Counter

import msgpack
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from common import wire
from tests.helpers.faults import Node, ReferenceLoops, Tap, ep, free_ports, measured, nodes, robot_id, wait_until
from tests.helpers.nodes import read_json

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.network

N_TOTAL = int(os.environ.get("TELEOP_FUZZ_N", "100000"))
RATE_HZ = 6_000       # payloads per second, both sessions together (the nodes' inboxes absorb ~50 000/s)
VIA_NETEM = 0.1       # the share that crosses netem's forwarding loop
P50_SLACK_MS = 0.5      # see the median wake-up check
LOSSY = {"cmd", "state", "frame"}  # what netem forwards with congestion control drop
SEED_BATCH = 40       # hypothesis draws this many broken messages per example
VARIANTS = 24         # cheap variants of each drawn message
SLAVE_KEYS = ("cmd", "model")
MASTER_KEYS = ("state", "params", "frame")
SHARE = {"cmd": 0.3, "model": 0.15, "state": 0.3, "params": 0.2, "frame": 0.05}
NAN, INF = float("nan"), float("inf")

# ------------------------------------------------------------------------------------------- valid messages

finite = st.floats(-1e3, 1e3, allow_nan=False)
seq = st.integers(0, 2**40)
term = st.sampled_from(["mass", "damping", "stiffness", "coulomb(v_s=0.002)", "hunt_crossley(n=1.5)", "preload"])


@st.composite
def valid_message(draw, kind: str) -> dict:
    m = {"v": 1, "kind": kind, "seq": draw(seq), "t": draw(finite)}
    if kind == "cmd":
        m.update(x_m=draw(finite), xd_m=draw(finite))
    elif kind == "state":
        m.update(x_s=draw(finite), xd_s=draw(finite), f_s=draw(finite), motor_N=draw(finite),
                 cmd_seq=draw(st.integers(-1, 2**40)), cmd_age_s=draw(st.floats(0, 10)),
                 in_contact=draw(st.booleans()), contact_position_m=draw(st.none() | finite),
                 watchdog=draw(st.sampled_from(["idle", "ok", "hold"])), limits=draw(st.integers(0, 7)))
    elif kind == "params":
        terms = draw(st.lists(st.sampled_from(["mass", "damping", "stiffness"]), min_size=1, max_size=3))
        n = len(terms)
        m.update(model_id=draw(st.integers(0, 5)), terms=terms, theta=draw(st.lists(finite, min_size=n, max_size=n)),
                 stderr=[-1.0] * n, valid=draw(st.booleans()), reason=draw(st.text(max_size=20)),
                 cond=draw(st.floats(0, 1e6)), n_samples=draw(st.integers(0, 1500)), window=1500)
    elif kind == "model":
        m.update(model_id=draw(st.integers(0, 100)), terms=draw(st.lists(term, max_size=5)))
    elif kind == "frame":
        m.update(jpeg=draw(st.binary(min_size=1, max_size=64)), width=draw(st.integers(1, 640)),
                 height=draw(st.integers(1, 480)), quality=draw(st.integers(1, 100)), capture_t=draw(finite),
                 x_s=draw(finite), f_s=draw(finite), px_per_m=draw(st.none() | st.floats(1, 1e4)))
    return m


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


# ------------------------------------------------------------------------------------------- ways to break one

WRONG_TYPES = [True, "x", b"\x00", [1.0], {"a": 1}, None, 1.5, 7]


@st.composite
def broken(draw, kind: str) -> bytes:
    m = draw(valid_message(kind))
    fields = [k for k in m if k not in ("v", "kind")]
    how = draw(st.sampled_from(["nonfinite", "wrong_type", "missing", "out_of_range", "wrong_kind", "newer_version",
                                "oversize_field", "oversize_payload", "big_container", "nonstr_key", "ext_type",
                                "bad_utf8", "trailing", "not_a_map", "truncated", "garbage"]))
    if kind == "frame" and how.startswith("oversize") and draw(st.integers(0, 99)):
        how = "nonfinite"  # a frame over the limit is over 2 MiB: keep those to about 1 in 800 frames
    if how == "nonfinite":
        floats = [k for k, v in m.items() if isinstance(v, float)] or ["t"]
        m[draw(st.sampled_from(floats))] = draw(st.sampled_from([NAN, INF, -INF]))
        if kind == "params" and draw(st.booleans()):
            m["theta"] = [NAN] * len(m["theta"])
    elif how == "wrong_type":
        k = draw(st.sampled_from(fields + ["v", "kind"]))
        m[k] = draw(st.sampled_from([w for w in WRONG_TYPES if type(w) is not type(m[k])]))
    elif how == "missing":
        del m[draw(st.sampled_from(fields + ["v", "kind"]))]
    elif how == "out_of_range":
        k = draw(st.sampled_from(["seq", "v"] + [f for f in ("cmd_seq", "limits", "watchdog", "model_id", "width",
                                                                "quality", "terms", "cmd_age_s", "n_samples")
                                                       if f in m]))
        m[k] = {"seq": -1, "v": 0, "cmd_seq": -2, "limits": 2**33, "watchdog": "panic", "model_id": -5,
                "width": 10**5, "quality": 0, "terms": ["x"] * 17, "cmd_age_s": -1.0, "n_samples": -3}[k]
    elif how == "wrong_kind":
        m["kind"] = draw(st.sampled_from([k for k in wire.KINDS if k != kind] + ["nope"]))
    elif how == "newer_version":
        m["v"] = draw(st.integers(2, 10**6))
    elif how == "oversize_field":
        m["pad"] = "x" * (wire.MAX_PAYLOAD_BYTES[kind] + draw(st.integers(1, 100)))
    elif how == "oversize_payload":
        if kind == "frame":  # a few megabytes each: rare
            m["jpeg"] = b"\xff" * (wire.MAX_JPEG_BYTES + 1)
        else:
            m["pad"] = b"\x00" * wire.MAX_PAYLOAD_BYTES[kind]
    elif how == "big_container":
        m["extra"] = list(range(draw(st.integers(257, 400))))
    elif how == "nonstr_key":
        m[draw(st.integers(0, 9))] = 1
    elif how == "ext_type":
        m["extra"] = msgpack.ExtType(draw(st.integers(0, 127)), b"\x01\x02")
    elif how == "bad_utf8":
        b = pack({**m, "kind": "KIND"})
        return b.replace(b"\xa4KIND", b"\xa4\xff\xfe\xfd\xfc", 1)
    elif how == "trailing":
        return pack(m) + draw(st.binary(min_size=1, max_size=8))
    elif how == "not_a_map":
        return pack(draw(st.sampled_from([[1, 2, 3], 42, "cmd", None, 1.5, [m["seq"]]])))
    elif how == "truncated":
        b = pack(m)
        return b[:draw(st.integers(0, len(b) - 1))]
    elif how == "garbage":
        return draw(st.binary(min_size=0, max_size=300))
    return pack(m)


def variants(payload: bytes, rng: random.Random, n: int):
    """Cheap variations of one payload (plain Python, no hypothesis): most stay invalid."""
    out = [payload]
    nan_bytes = (b"\x7f\xf8\x00\x00\x00\x00\x00\x00", b"\x7f\xf0\x00\x00\x00\x00\x00\x00",
                 b"\xff\xf0\x00\x00\x00\x00\x00\x00")
    L = len(payload)
    for _ in range(n):
        r = rng.random()
        if r < 0.3 and L > 1:
            out.append(payload[:rng.randrange(L)])                                  # truncated
        elif r < 0.55 and L > 0:
            b = bytearray(payload)
            for _ in range(rng.randint(1, 3)):
                b[rng.randrange(L)] = rng.randrange(256)                             # bytes flipped
            out.append(bytes(b))
        elif r < 0.75 and b"\xcb" in payload:
            i = payload.find(b"\xcb", rng.randrange(L))
            i = payload.find(b"\xcb") if i < 0 else i
            if i + 9 <= L:                                                            # a float64 made nan/inf
                out.append(payload[:i + 1] + rng.choice(nan_bytes) + payload[i + 9:])
        elif r < 0.9:
            out.append(payload + bytes(rng.randrange(256) for _ in range(rng.randint(1, 6))))  # trailing bytes
        else:
            out.append(bytes(rng.randrange(256) for _ in range(rng.randint(0, 40))))          # noise
    return out


# ------------------------------------------------------------------------------------------- the test


def corpus(target: dict[str, int]) -> tuple[list[tuple[str, bytes, str]], int]:
    """(kind, payload, fault) for at least target[kind] rejected payloads per kind, kinds mixed; and how many
    variants turned out valid (never sent)."""
    out: list[tuple[str, bytes, str]] = []
    skipped = 0
    for kind in SHARE:
        rng = random.Random(kind)
        mine: list = []

        @settings(max_examples=10, database=None, deadline=None, phases=[Phase.generate],
                  suppress_health_check=list(HealthCheck))
        @given(st.lists(broken(kind), min_size=SEED_BATCH, max_size=SEED_BATCH))
        def draw(batch):
            nonlocal skipped
            for b in batch:
                for p in variants(b, rng, VARIANTS if len(b) < 100_000 else 0):
                    try:
                        wire.decode(p, kind)
                    except wire.WireError as e:
                        mine.append((kind, p, e.fault))
                    else:
                        skipped += 1  # a variant that happens to be valid: never sent
        while len(mine) < target[kind]:
            draw()
        out += mine[:target[kind]]
    random.Random(7).shuffle(out)
    return out, skipped


def _loop_windows(node) -> list[tuple[float, int]]:
    """(node time, missed periods) of each status window of a node's log."""
    out = []
    for ln in node.lines(" t="):
        if "missed" in ln and "|" in ln:
            out.append((float(ln.split(" t=")[1].split("s")[0]), int(ln.rsplit("missed", 1)[1].split()[0])))
    return out


def test_over_100000_malformed_messages_on_every_key_are_all_rejected_and_counted_and_no_node_falters(tmp_path):
    pa, pb, pc, pm = free_ports(4)
    robot = robot_id("fz")
    target = {k: int(N_TOTAL * SHARE[k]) + 1 for k in SHARE}
    sent: dict[tuple[str, str], int] = Counter()   # (path, key) -> payloads sent; path "direct" or "netem"
    faults: dict[tuple[str, str], Counter] = {(p, k): Counter() for p in ("direct", "netem") for k in SHARE}
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "1", "--stats",
                               str(tmp_path / "slave.json")], tmp_path)
        ns.append(slave)
        slave.wait_for("running")
        netem = Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--master-listen", ep(pb),
                               "--slave-listen", ep(pc),
                               "--status-every", "1", "--stats", str(tmp_path / "netem.json")], tmp_path)
        ns.append(netem)
        netem.wait_for("running")
        # nodes do not gossip: the fuzzing sessions reach netem's slave side (pc) and the master (pm) only where
        # those listen, opened here deliberately
        master = Node("master", ["--robot", robot, "--connect", ep(pb), "--listen", ep(pm), "--status-every", "1",
                                 "--stats",
                                 str(tmp_path / "master.json")], tmp_path)
        ns.append(master)
        t_gen = time.monotonic()
        payloads, skipped_valid = corpus(target)  # drawn while the nodes come up
        t_gen = time.monotonic() - t_gen
        fz_s = Tap(robot, connect=[ep(pa), ep(pc)], channels=("state",))   # on the slave's network (and watching it)
        ns.append(fz_s)
        fz_m = Tap(robot, connect=[ep(pb), ep(pm)], channels=())           # on the master's network
        ns.append(fz_m)
        block = zenoh.CongestionControl.BLOCK
        # the slave's keys straight from the slave's network or through netem from the master's, and the other way
        # round for the master's keys
        side_of = {("direct", k): fz_s if k in SLAVE_KEYS else fz_m for k in SHARE}
        side_of.update({("netem", k): fz_m if k in SLAVE_KEYS else fz_s for k in SHARE})
        pubs = {pk: t.session.declare_publisher(wire.key(robot, pk[1]), congestion_control=block)
                for pk, t in side_of.items()}
        refs = ReferenceLoops(tmp_path)  # what the machine's load alone does to a 1 kHz loop meanwhile, idle or busy
        ns.append(refs)
        assert wait_until(lambda: (m := fz_s.last()) is not None and m["watchdog"] == "ok", 30.0)
        time.sleep(3.0)  # all paths up (netem's tokens mirrored, the master hearing states); 3 status windows
        for n in (slave, master, refs):  # loop statistics from here: the fuzz window
            n.signal(signal.SIGUSR1) if isinstance(n, Node) else n.reset()
        t_slave0 = _loop_windows(slave)[-1][0] if _loop_windows(slave) else 0.0
        path_rng = random.Random(1)
        t0 = time.monotonic()
        for i, (kind, p, fault) in enumerate(payloads):
            path = "netem" if path_rng.random() < VIA_NETEM else "direct"
            pubs[(path, kind)].put(p)
            sent[(path, kind)] += 1
            faults[(path, kind)][fault] += 1
            if i % 50 == 49:  # paced: RATE_HZ payloads per second, in bursts of 50
                ahead = t0 + (i + 1) / RATE_HZ - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
        t_fuzz = time.monotonic() - t0
        n_sent = sum(sent.values())
        time.sleep(2.0)  # the last ones drain
        for n in (slave, netem, master):
            assert n.alive(), n.text()[-2000:]
        windows = _loop_windows(slave)
        ref = refs.stop()
        bare_loop, busy_loop = ref["idle"], ref["busy"]
        assert master.interrupt() == 0
        assert netem.interrupt() == 0
        assert slave.interrupt() == 0
        logs = {n.name: n.text() for n in (slave, netem, master)}

    def total(kind):
        return sent[("direct", kind)] + sent[("netem", kind)]
    assert n_sent >= 100_000 or N_TOTAL < 100_000
    for name, text in logs.items():
        assert "Traceback" not in text and "Exception" not in text, (name, text[-3000:])
    ss, ms, nn = (read_json(tmp_path / f"{r}.json") for r in ("slave", "master", "netem"))

    def expect(keys):
        """(exact count, lossy count, exact faults, lossy faults) of what was sent to a node on these keys."""
        exact = [(p, k) for p in ("direct", "netem") for k in keys if not (p == "netem" and k in LOSSY)]
        lossy = [("netem", k) for k in keys if k in LOSSY]
        return (sum(sent[x] for x in exact), sum(sent[x] for x in lossy), sum((faults[x] for x in exact), Counter()),
                sum((faults[x] for x in lossy), Counter()))

    def check(rejected, keys, who):
        n_exact, n_lossy, f_exact, f_lossy = expect(keys)
        # every payload that reached the node was rejected, for the fault the test found: all those sent to it
        # but (at most 5 % of) the ones netem forwards with congestion control drop
        assert n_exact + 0.95 * n_lossy <= rejected["total"] <= n_exact + n_lossy, (who, rejected, n_exact, n_lossy)
        for f in set(f_exact) | set(f_lossy) | set(rejected["by_fault"]):
            assert f_exact[f] <= rejected["by_fault"].get(f, 0) <= f_exact[f] + f_lossy[f], (who, f, rejected)
        return n_exact + n_lossy - rejected["total"]
    lost = {"slave": check(ss["rejected"], SLAVE_KEYS, "slave"), "master": check(ms["rejected"], ("state", "params"),
                                                                                  "master")}
    # the only models decoded are the master's own, announced once a second (none of the fuzz is decodable)
    assert ss["inbox_dropped"] == 0 and ss["counts"]["cmd_rx"] > 100
    assert ss["counts"]["model_rx"] <= ms["counts"]["model_sent"], (ss["counts"], ms["counts"])
    # the master's frames go to its vision worker: each is rejected there, or overwritten in its one-frame ring by
    # a newer one (newest first); counted either way
    v = ms["vision"]
    n_frames = sent[("direct", "frame")] + sent[("netem", "frame")]
    assert 0.95 * n_frames <= v["frames_rx"] <= n_frames and v["frames_ok"] == 0
    assert v["wire_rejected"] + v["ring_dropped"] == v["frames_rx"] and v["wire_rejected"] > 0
    lost["master_frames"] = n_frames - v["frames_rx"]
    assert ms["link"]["states"] > 100 and ms["inbox_dropped"] == 0
    # netem forwarded everything it received, unchanged (it never decodes)
    crossed = sum(sent[("netem", k)] for k in SHARE)
    assert nn["counts"]["received"] == nn["counts"]["forwarded"] + sum(s["held"] for s in nn["shapers"].values())
    assert nn["counts"]["received"] >= crossed
    # the servo kept its period while it was flooded: over the fuzz window it missed at most 5 % more of its
    # periods than reference 1 kHz loops (no messages) running beside it on this machine at the same time, and it
    # wakes up on time in the median (a missed period is caught up, not skipped: the arm's simulation and the filters
    # see every period). The reference burns at least as much CPU in its period as the node does: beside other work an
    # idle loop is woken sooner than a working one (ReferenceLoops' docstring; make test on 12-24 failed on that, not
    # on a node), and it really was as busy as each node (a stall still shows: it misses periods the reference does
    # not). The two references bracket the nodes' CPU and a node is held to the worse of the two:
    loop, mloop = ss["loop"], ms["loop"]
    assert ref["cpu_pct"] >= max(loop["cpu_pct"], mloop["cpu_pct"]), (loop, mloop, busy_loop)
    ref_missed, ref_p50 = ref["missed_pct"], ref["p50_ms"]
    before = [m for t, m in windows if t <= t_slave0][-3:]
    base_pct = 100.0 * sum(before) / (1000.0 * len(before)) if before else 0.0
    assert loop["missed_pct"] <= ref_missed + 5.0, (loop, busy_loop, bare_loop)
    # median wake-up: within 1.5x the worse reference median measured beside it (beside CPU hogs every loop's median
    # is 1-6 ms; bench_loops --load 2: the nodes' medians are 0.9-1.2x the bare loop's), plus 0.5 ms: where the
    # machine is half busy the medians are a few tenths of a ms, set by which of the loops that wake at the same
    # moment on 2 cores runs first (one loop's work and spin: 0.25 + 0.25 ms), an order that changes from run to
    # run (12-24, half loaded: the master's median 0.17 ms beside the busy reference's 0.08 and the idle one's 0.23)
    assert loop["p50_ms"] <= 1.5 * ref_p50 + P50_SLACK_MS, (loop, busy_loop, bare_loop)
    # and so did the master, though the queues were flooded: a full queue holds Zenoh's receiving task back
    # (common.shell.zenoh_session.PolledInbox), and the master's blocking puts on that link must not stall its loop
    # (a stall of a few periods shows as missed periods, a stuck put as all of them); same reference and margins
    assert mloop["missed_pct"] <= ref_missed + 5.0, (mloop, busy_loop, bare_loop)
    assert mloop["p50_ms"] <= 1.5 * ref_p50 + P50_SLACK_MS, (mloop, busy_loop, bare_loop)
    measured("fuzz", sent=n_sent, by_kind={k: total(k) for k in SHARE}, via_netem={k: sent[("netem", k)] for k in SHARE},
             lost_on_the_way=lost, faults=dict(sum(faults.values(), Counter())),
             skipped_valid_variants=skipped_valid, generate_s=round(t_gen, 1), fuzz_s=round(t_fuzz, 1),
             rate_per_s=round(n_sent / t_fuzz), slave_missed_pct_before=round(base_pct, 2), bare_loop=bare_loop,
             slave_loop=loop, master_loop=ms["loop"], busy_loop=busy_loop, netem_crossed=crossed, vision=v)
