"""Round trip through our stack against a bare zenoh-python ping-pong, same machine, same run.

Three measurements, one after the other in one run (the bare one first and
last, to bracket drift of this shared machine), each over loopback TCP with
two processes:

* ``bare``: zenoh-python as in its examples: ``ping`` publishes 64 bytes at
  100 Hz, the other process's subscriber callback puts them back on ``pong``,
  and the round trip is measured in ``ping``'s callback.
* ``stack``: the same through our transport layer: ``common.shell.zenoh_session``'s
  configuration and publishers (QoS as the nodes publish), a ``cmd``
  ``wire.encode``'d, ``wire.decode``'d by the ponger, answered with an encoded
  ``state`` echoing its ``seq``, decoded by the pinger.
* ``nodes``: the real thing: ``teleop master`` and ``teleop slave`` (state at
  1 kHz, commands at 100 Hz); the round trip is the master's own measure,
  ``t_rx - t_sent(cmd_seq) - cmd_age_s`` (protocol §4), from its recording.
  It includes each loop's wait for its next period (0-1 ms at each end: a
  command waits in Zenoh's queue until the slave's loop takes it at the start
  of a period, a state likewise at the master), which no ping-pong has. (Until
  2026-12-22 a ``nodes_less_servo_wait`` line took the slave's wait out from
  its recording; since the loops take their messages from Zenoh's queues, the
  recorded arrival time is the period that took it, so that wait is no longer
  in any recording.)

Prints one JSON line per measurement and the ratios.

    .venv/bin/python bench/bench_rtt.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

from _nodes import ROOT, Node, emit, free_ports, machine, wait_running, workdir

PONG = r"""
import sys, time, threading, zenoh
sys.path.insert(0, {root!r})
mode, ep = sys.argv[1], sys.argv[2]
from common.shell.zenoh_session import make_config, Inbox, publisher
from common import wire
if mode == "bare":
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"'); conf.insert_json5("listen/endpoints", '["%s"]' % ep)
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as s:
        pub = s.declare_publisher("bench/pong")
        sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload))
        print("running", flush=True)
        sys.stdin.read()
else:
    with zenoh.open(make_config(listen=[ep])) as s:
        pub = publisher(s, "bench/state", channel="state")
        seq = [0]
        def answer(smp):
            m = wire.decode(smp.payload.to_bytes(), "cmd")
            pub.put(wire.encode("state", seq=seq[0], t=m["t"], x_s=m["x_m"], xd_s=0.0, f_s=0.0, motor_N=0.0,
                                cmd_seq=m["seq"], cmd_age_s=0.0, in_contact=False, contact_position_m=None,
                                watchdog="ok", limits=0))
            seq[0] += 1
        sub = s.declare_subscriber("bench/cmd", answer)
        print("running", flush=True)
        sys.stdin.read()
"""


def ping_pong(mode: str, seconds: float, rate_hz: float = 100.0) -> np.ndarray:
    import zenoh

    from common import wire
    from common.shell.zenoh_session import make_config, publisher

    (port,) = free_ports(1)
    ep = f"tcp/127.0.0.1:{port}"
    p = subprocess.Popen([sys.executable, "-c", PONG.format(root=str(ROOT)), mode, ep], cwd=ROOT,
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    rtts: list[float] = []
    try:
        assert p.stdout.readline().strip() == "running"
        sent: dict[int, float] = {}
        if mode == "bare":
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("connect/endpoints", f'["{ep}"]')
            conf.insert_json5("scouting/multicast/enabled", "false")
        else:
            conf = make_config(connect=[ep])
        with zenoh.open(conf) as s:
            if mode == "bare":
                def on_pong(smp):
                    t = time.monotonic()
                    k = int.from_bytes(smp.payload.to_bytes()[:8], "little")
                    if k in sent:
                        rtts.append(t - sent[k])
                s.declare_subscriber("bench/pong", on_pong)
                pub = s.declare_publisher("bench/ping")
            else:
                def on_state(smp):
                    t = time.monotonic()
                    k = wire.decode(smp.payload.to_bytes(), "state")["cmd_seq"]
                    if k in sent:
                        rtts.append(t - sent[k])
                s.declare_subscriber("bench/state", on_state)
                pub = publisher(s, "bench/cmd", channel="cmd")
            time.sleep(1.0)
            period = 1.0 / rate_hz
            n = int(seconds * rate_hz)
            t0 = time.monotonic()
            for k in range(n):
                target = t0 + k * period
                now = time.monotonic()
                if target > now:
                    time.sleep(target - now)
                if mode == "bare":
                    sent[k] = time.monotonic()
                    pub.put(k.to_bytes(8, "little") + bytes(56))
                else:
                    now = time.monotonic()
                    sent[k] = now
                    pub.put(wire.encode("cmd", seq=k, t=now, x_m=0.0, xd_m=0.0))
            time.sleep(0.5)
    finally:
        p.stdin.close()
        p.kill()
        p.wait()
    return np.asarray(rtts)


def nodes_rtt(seconds: float, spin_us: float = 250.0) -> tuple[np.ndarray, np.ndarray]:
    from common.shell.recording import read_recording

    wd = workdir("rtt")
    (port,) = free_ports(1)
    ep = f"tcp/127.0.0.1:{port}"
    rec = wd / "rec"
    ns = []
    try:
        ns.append(Node("slave", ["--robot", "rtt", "--listen", ep, "--state-rate", "1000", "--status-every", "0",
                                 "--record", str(wd / "srec"), "--spin-us", f"{spin_us:g}"], wd))
        ns.append(Node("master", ["--robot", "rtt", "--connect", ep, "--status-every", "0", "--record", str(rec),
                                  "--spin-us", f"{spin_us:g}"], wd))
        wait_running(ns)
        time.sleep(seconds + 1.5)
        for n in ns[::-1]:
            n.stop()
    finally:
        for n in ns:
            n.kill()
    log = np.load(rec / "master_log.npz")
    sent_t = log["sent_t"]
    out = []
    for r in read_recording(rec / "master.mcap", ["teleop/rtt/state"]):
        k = int(r.msg["cmd_seq"])
        if 0 <= k < len(sent_t) and r.t_s > 1.5:
            out.append(r.t_s - sent_t[k] - r.msg["cmd_age_s"])
    return np.asarray(out)


def summary(name: str, x: np.ndarray) -> dict:
    ms = x * 1e3
    return {"bench": "rtt", "path": name, "n": int(len(x)), "p50_ms": round(float(np.median(ms)), 4),
            "mean_ms": round(float(ms.mean()), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "max_ms": round(float(ms.max()), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--spin-us", type=float, default=250.0, help="the nodes' --spin-us (default theirs, 250)")
    a = ap.parse_args()
    emit({"bench": "rtt", "path": "machine", **machine()})
    bare1 = ping_pong("bare", a.seconds)
    stack = ping_pong("stack", a.seconds)
    nodes = nodes_rtt(a.seconds, a.spin_us)
    bare2 = ping_pong("bare", a.seconds)
    bare = np.concatenate([bare1, bare2])
    for name, x in (("bare", bare), ("bare_first", bare1), ("bare_last", bare2), ("stack", stack),
                    ("nodes", nodes)):
        emit(summary(name, x))
    b = float(np.median(bare))
    emit({"bench": "rtt", "path": "ratios", "stack_over_bare_p50": round(float(np.median(stack)) / b, 3),
          "nodes_over_bare_p50": round(float(np.median(nodes)) / b, 3)})


if __name__ == "__main__":
    main()
