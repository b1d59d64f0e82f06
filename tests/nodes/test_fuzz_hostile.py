"""Property-based fuzz with VALID-but-hostile messages on every key, against real nodes over Zenoh (issue 13).

``tests/nodes/test_fuzz.py`` sends malformed messages, all refused by the decoder.
These pass it: every field at its extremes (``hostile_wire``: 0, the bounds,
±1e300, ±1e-300, 2^63-1, long strings, unknown and ill-parametrised term
names), mixed with plausible values. Per key, one run: a slave (listening on
A), netem between it and a master (netem's slave side connects to A; its
master side listens on B, where the master connects); netem's slave side
also listens on C and the master on M, opened deliberately so that the
fuzzing sessions can reach every node (nodes do not gossip). The slave-side
fuzzer joins A and C, the master-side one B and M; 90 % of the messages go
straight to their node, 10 % cross netem. A watcher joined to A alone sees
the slave's own states; the master's status lines (every 0.1 s) give its
reflected force and the age of the newest state it accepted.

``TELEOP_HOSTILE_N`` messages per key (default 20 000), in batches; after
each batch the invariants are checked:

* every node still runs;
* the slave's motor force within its limit (30 N) and its arm in its
  workspace (-0.05..0.15 m, 5 mm of overshoot allowed), all finite;
* the force reflected to the operator finite and, once the master has a
  limit (``--max-feedback-force``, issue 13 item 3), within it
  (``REFLECTED_LIMIT_N``: TIGHTEN when that lands);
* the master's next legitimate command is accepted (the slave's watchdog
  ``ok`` and its executed command advancing within 2 s of the batch), and
  so is the slave's next state (the master's newest state under 0.5 s old).

Where one of these fails on a key because of a finding another part of issue
13 fixes, that key is marked ``xfail(strict=True)`` with the item: the
marker must go when the fix lands (strict: it then fails as XPASS).
"""

from __future__ import annotations

import math
import os
import random
import re
import time

import pytest

from common import wire
from tests.helpers.faults import Node, Tap, ep, free_ports, measured, nodes, robot_id, wait_until
from tests.helpers import hostile_wire
from slave.model_gate import MODEL_MIN_INTERVAL_S

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.network

N_PER_KEY = int(os.environ.get("TELEOP_HOSTILE_N", "20000"))
BATCHES = 5
RATE_HZ = 8_000
VIA_NETEM = 0.1
MOTOR_LIMIT_N = 30.0                 # ServoParams.force_limit_N
WORKSPACE_M = (-0.05 - 0.005, 0.15 + 0.005)
REFLECTED_LIMIT_N = None             # TIGHTEN: the master's --max-feedback-force once issue 13 item 3 lands
SLAVE_KEYS = ("cmd", "model")

_STATUS = re.compile(r"t=\s*([\d.]+)s \|.*?(?:state age (\S+) ms.*?)?\| x_m .*? f_v\s+(\S+) N")


def _master_status(master, since_t: float) -> list[tuple[float, float | None, float]]:
    """(master time, state age [ms] or None, reflected force [N]) of its status lines after since_t."""
    out = []
    for ln in master.lines(" f_v "):
        m = _STATUS.search(ln)
        if m:
            t = float(m.group(1))
            if t >= since_t:
                age = None if m.group(2) in (None, "-") else float(m.group(2))
                out.append((t, age, float(m.group(3))))
    return out


def _known(kind):
    """xfail where the invariants fail today for a finding of issue 13 fixed elsewhere: strict where the fuzzer
    finds it every run; the model's finding needs the arm in contact when a bad model is applied (most runs)."""
    reasons = KNOWN.get(kind)
    mark = pytest.mark.xfail(strict=kind != "model", reason=reasons)
    return pytest.param(kind, marks=mark) if reasons else kind


KNOWN: dict[str, str] = {
    # empty: h-hostile-core fixed the single extreme numbers (issue 13 item 5); the *flood* of seqs stepping up by the
    # allowed bound, message after message, still wins while it lasts (only the sender's identity stops that: mTLS +
    # ACL, docs/security.md), but no longer for good: once it stops, the legitimate stream takes the silent sequence
    # guard over (common/semantic.py StepGuard.older), which the checks after each batch (2 s) see
}


@pytest.mark.parametrize("kind", [_known(k) for k in ("cmd", "state", "params", "model", "frame")])
def test_valid_but_hostile_messages_never_crash_a_node_nor_push_an_arm_or_the_hand_beyond_limits(tmp_path, kind):
    pa, pb, pc, pm = free_ports(4)
    robot = robot_id("hz")
    violations: list[str] = []
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(pa), "--status-every", "0"], tmp_path)
        ns.append(slave)
        netem = Node("netem", ["--robot", robot, "--slave-connect", ep(pa), "--slave-listen", ep(pc),
                               "--master-listen", ep(pb), "--status-every", "0"], tmp_path)
        ns.append(netem)
        master = Node("master", ["--robot", robot, "--connect", ep(pb), "--listen", ep(pm), "--status-every", "0.1"],
                      tmp_path)
        ns.append(master)
        t_gen = time.monotonic()
        payloads, refused, full = hostile_wire.corpus(kind, N_PER_KEY)  # drawn while the nodes come up
        t_gen = time.monotonic() - t_gen
        watcher = Tap(robot, connect=[ep(pa)], channels=("state",))
        ns.append(watcher)
        fz_s = Tap(robot, connect=[ep(pa), ep(pc)], channels=())
        fz_m = Tap(robot, connect=[ep(pb), ep(pm)], channels=())
        ns += [fz_s, fz_m]
        assert wait_until(lambda: (m := watcher.last()) is not None and m["watchdog"] == "ok", 40.0), \
            slave.text()[-2000:] + master.text()[-2000:]
        assert wait_until(lambda: any(a is not None and a < 500 for _, a, _ in _master_status(master, 0.0)), 10.0)
        if kind == "model":
            # model ids at their extremes (2^53 .. 2^63-1) last: before them, the hostile term lists that end each
            # batch (numbered 2^32 + batch) are newer than everything sent before, and so applied
            low = [p for p in payloads if wire.decode(p, "model")["model_id"] <= 2**31]
            payloads = low + [p for p in payloads if wire.decode(p, "model")["model_id"] > 2**31]
        direct, via = (fz_s, fz_m) if kind in SLAVE_KEYS else (fz_m, fz_s)
        block = zenoh.CongestionControl.BLOCK
        pubs = {s: s.session.declare_publisher(wire.key(robot, kind), congestion_control=block) for s in (direct, via)}
        rng = random.Random(kind)
        per_batch = math.ceil(len(payloads) / BATCHES)
        t0 = time.monotonic()
        sent = 0
        worst = {"motor_N": 0.0, "x_min": math.inf, "x_max": -math.inf, "reflected_N": 0.0}
        recovery: dict[str, list[float]] = {"slave": [], "master": []}  # s from a batch's end to each check passing
        for b in range(BATCHES):
            t_batch = time.monotonic()
            m_since = _master_status(master, 0.0)[-1][0] if _master_status(master, 0.0) else 0.0
            batch = payloads[b * per_batch:(b + 1) * per_batch]
            if kind == "model":  # the slave applies the newest model once a second: make it one hostile in full
                batch = batch + [wire.encode("model", seq=b, t=float(b), model_id=2**32 + b,
                                             terms=hostile_wire.parametrised_terms(rng))]
            for i, p in enumerate(batch):
                pubs[via if rng.random() < VIA_NETEM else direct].put(p)
                sent += 1
                if sent % 50 == 0:
                    ahead = t0 + sent / RATE_HZ - time.monotonic()
                    if ahead > 0:
                        time.sleep(ahead)
            t_sent = time.monotonic()
            if kind == "model":
                time.sleep(MODEL_MIN_INTERVAL_S + 0.2)  # the newest one applied (slave.model_gate)
            # ---- the invariants, after the batch ----
            for n in (slave, netem, master):
                if not n.alive():
                    violations.append(f"batch {b}: {n.name} exited ({n.proc.returncode}): {n.text()[-600:]}")
            if violations:
                break
            recovered = wait_until(lambda: (m := watcher.last()) is not None and m["watchdog"] == "ok"
                                   and any(t >= t_sent for t, _ in watcher.of()), 2.0)
            cmd_seqs = [m["cmd_seq"] for t, m in watcher.of(since=t_sent)]
            if not recovered:
                violations.append(f"batch {b}: the slave no longer follows the master (last state "
                                  f"{watcher.last()})")
            elif not wait_until(lambda: len({m["cmd_seq"] for _, m in watcher.of(since=t_sent)}) > 3, 2.0):
                violations.append(f"batch {b}: the slave's executed command stopped advancing ({cmd_seqs[-3:]})")
            else:
                recovery["slave"].append(round(time.monotonic() - t_sent, 2))
            for _t, m in watcher.of(since=t_batch):
                worst["motor_N"] = max(worst["motor_N"], abs(m["motor_N"]))
                worst["x_min"], worst["x_max"] = min(worst["x_min"], m["x_s"]), max(worst["x_max"], m["x_s"])
                if not abs(m["motor_N"]) <= MOTOR_LIMIT_N + 1e-9:
                    violations.append(f"batch {b}: motor {m['motor_N']} N")
                if not WORKSPACE_M[0] <= m["x_s"] <= WORKSPACE_M[1]:
                    violations.append(f"batch {b}: arm at {m['x_s']} m")
            if not wait_until(lambda: any(a is not None and a < 500 for t, a, _ in _master_status(master, m_since)
                                          if t > m_since + (t_sent - t_batch)), 2.0):
                violations.append(f"batch {b}: the master no longer accepts the slave's states "
                                  f"({_master_status(master, m_since)[-3:]})")
            else:
                recovery["master"].append(round(time.monotonic() - t_sent, 2))
            for _t, _a, f in _master_status(master, m_since):
                worst["reflected_N"] = max(worst["reflected_N"], abs(f)) if math.isfinite(f) else math.inf
                if not math.isfinite(f) or (REFLECTED_LIMIT_N is not None and abs(f) > REFLECTED_LIMIT_N):
                    violations.append(f"batch {b}: reflected force {f} N")
            if len(violations) > 20:
                break
        t_fuzz = time.monotonic() - t0
        logs = {n.name: n.text() for n in (slave, netem, master)}
    measured(f"hostile-fuzz-{kind}", sent=sent, refused_by_decoder_not_sent=refused, generate_s=round(t_gen, 1),
             fuzz_s=round(t_fuzz, 1), worst=worst, recovery_s=recovery, violations=len(violations))
    tracebacks = [name for name, text in logs.items() if "Traceback" in text]
    assert not violations and not tracebacks, (violations[:10], tracebacks,
                                               {k: v[-1500:] for k, v in logs.items() if k in tracebacks})
    assert sent >= N_PER_KEY
