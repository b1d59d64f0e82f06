"""Watchdog reaction: time from the last command to zero commanded motion, per fault.

A real slave (``teleop slave``, state at 1 kHz, watchdog gap ``--gap``) and,
per trial, commands that stop arriving, in four ways:

* ``pause``: the bench itself plays the master (liveliness token + ``cmd`` at
  100 Hz, free motion) and stops publishing;
* ``master-SIGKILL`` / ``master-SIGSTOP``: a real ``teleop master`` through a
  real ``teleop netem`` (no delay), killed (a new one is started for the next
  trial) or stopped (then continued);
* ``link-cut``: the same, netem's run-time ``cut m2s`` (then ``pass m2s``).

Per trial, from the slave's own 1 kHz ``state`` messages: ``cmd_age_s`` of
the first ``hold`` state, i.e. on the slave's clock the time from the period
that applied the newest command (at most one period after it arrived) to the
period that switched to hold, where the reference stops (``x_ref`` = the
measured position, zero velocity) and the force limit drops to the hold limit;
and, for ``pause``, on the bench's clock the time from sending the last
command to receiving that first hold state (both loopback transits included).
Also the largest motor force while holding. Printed: one JSON line per fault
with p50/p99/max and the bound (gap + one period).

    .venv/bin/python bench/bench_watchdog.py [--trials 30] [--faults 5] [--gap 0.1]
"""

from __future__ import annotations

import argparse
import math
import signal
import statistics
import subprocess
import sys
import threading
import time

from _nodes import ROOT, Node, emit, free_ports, machine, wait_running, workdir

import zenoh  # noqa: E402

from common import wire  # noqa: E402
from common.shell.zenoh_session import make_config  # noqa: E402


class States:
    def __init__(self, session, robot):
        self.lock = threading.Lock()
        self.items: list = []
        self.sub = session.declare_subscriber(wire.key(robot, "state"), self._cb)

    def _cb(self, sample):
        m = wire.decode(sample.payload.to_bytes(), "state")
        with self.lock:
            self.items.append((time.monotonic(), m))

    def since(self, t):
        with self.lock:
            return [(tt, m) for tt, m in self.items if tt >= t]

    def wait(self, pred, since, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for tt, m in self.since(since):
                if pred(m):
                    return tt, m
            time.sleep(0.002)
        raise RuntimeError("timed out waiting for a state")


def hold_after(states: States, t_from: float) -> dict:
    t_hold, first = states.wait(lambda m: m["watchdog"] == "hold", t_from)
    return {"t_rx": t_hold, "cmd_age_s": first["cmd_age_s"], "cmd_seq": first["cmd_seq"]}


def summarise(name: str, ages: list[float], extra: dict, gap: float) -> dict:
    s = sorted(ages)
    n = len(s)
    return {"bench": "watchdog", "fault": name, "trials": n,
            "last_cmd_to_hold_ms_p50": round(1e3 * statistics.median(s), 3),
            "last_cmd_to_hold_ms_p99": round(1e3 * s[min(n - 1, math.ceil(0.99 * n) - 1)], 3),
            "last_cmd_to_hold_ms_max": round(1e3 * s[-1], 3), "bound_ms": round(1e3 * (gap + 0.001), 3),
            "within_bound": all(a <= gap + 0.001 + 1e-9 for a in s), **extra}


def bench_pause(wd, gap: float, trials: int) -> dict:
    (pa,) = free_ports(1)
    robot = "wdp"
    slave = Node("slave", ["--robot", robot, "--listen", f"tcp/127.0.0.1:{pa}", "--state-rate", "1000", "--watchdog",
                           f"{gap:g}", "--status-every", "0"], wd, name="slave-pause")
    ages, e2e, hold_force = [], [], []
    try:
        wait_running([slave])
        with zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{pa}"])) as s:
            states = States(s, robot)
            pub = s.declare_publisher(wire.key(robot, "cmd"), express=True,
                                      congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME)
            tok = s.liveliness().declare_token(wire.alive_key(robot, "master"))
            t0 = time.monotonic()
            seq = 0
            for _ in range(trials):
                # 0.4 s of commands at 100 Hz (a slow sine, free motion), then nothing
                t_start = time.monotonic()
                k = 0
                last_sent = None
                while time.monotonic() < t_start + 0.4:
                    target = t_start + k * 0.01
                    time.sleep(max(0.0, target - time.monotonic()))
                    t = time.monotonic() - t0
                    pub.put(wire.encode("cmd", seq=seq, t=t, x_m=0.02 + 0.005 * math.sin(t), xd_m=0.005 * math.cos(t)))
                    last_sent = time.monotonic()
                    seq += 1
                    k += 1
                h = hold_after(states, last_sent)
                ages.append(h["cmd_age_s"])
                e2e.append(h["t_rx"] - last_sent)
                time.sleep(0.15)
                hold_force.append(max(abs(m["motor_N"]) for _, m in states.since(h["t_rx"]) if m["watchdog"] == "hold"))
            tok.undeclare()
    finally:
        slave.stop()
    e = sorted(e2e)
    return summarise("pause", ages, {"last_sent_to_hold_seen_ms_p50": round(1e3 * statistics.median(e), 3),
                                     "last_sent_to_hold_seen_ms_max": round(1e3 * e[-1], 3),
                                     "max_hold_force_N": round(max(hold_force), 3)}, gap)


def bench_real(wd, gap: float, fault: str, trials: int) -> dict:
    pa, pb = free_ports(2)
    robot = "wdr"
    slave = Node("slave", ["--robot", robot, "--listen", f"tcp/127.0.0.1:{pa}", "--state-rate", "1000", "--watchdog",
                           f"{gap:g}", "--status-every", "0"], wd, name=f"slave-{fault}")
    log = open(wd / f"netem-{fault}.log", "w")
    netem = subprocess.Popen([sys.executable, "-m", "common.app.cli", "netem", "--robot", robot, "--slave-connect",
                              f"tcp/127.0.0.1:{pa}", "--master-listen", f"tcp/127.0.0.1:{pb}", "--control", "-",
                              "--status-every", "0"], cwd=ROOT, stdin=subprocess.PIPE, stdout=log,
                             stderr=subprocess.STDOUT, text=True)
    masters: list = []
    ages, hold_force = [], []

    def new_master(i):
        m = Node("master", ["--robot", robot, "--connect", f"tcp/127.0.0.1:{pb}", "--status-every", "0"], wd,
                 name=f"master-{fault}-{i}")
        masters.append(m)
        return m

    try:
        wait_running([slave])
        with zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{pa}"])) as s:
            states = States(s, robot)
            master = new_master(0)
            for i in range(trials):
                states.wait(lambda m: m["watchdog"] == "ok", time.monotonic(), timeout=60.0)
                time.sleep(0.5)
                t_fault = time.monotonic()
                if fault == "master-SIGKILL":
                    master.proc.send_signal(signal.SIGKILL)
                elif fault == "master-SIGSTOP":
                    master.proc.send_signal(signal.SIGSTOP)
                else:
                    netem.stdin.write("cut m2s\n")
                    netem.stdin.flush()
                h = hold_after(states, t_fault - 0.05)
                ages.append(h["cmd_age_s"])
                time.sleep(0.3)
                hold_force.append(max(abs(m["motor_N"]) for _, m in states.since(h["t_rx"]) if m["watchdog"] == "hold"))
                if fault == "master-SIGKILL":
                    master.proc.wait()
                    master = new_master(i + 1)
                elif fault == "master-SIGSTOP":
                    master.proc.send_signal(signal.SIGCONT)
                else:
                    netem.stdin.write("pass m2s\n")
                    netem.stdin.flush()
    finally:
        for m in masters:
            m.kill()
        netem.kill()
        netem.wait()
        log.close()
        slave.stop()
    return summarise(fault, ages, {"max_hold_force_N": round(max(hold_force), 3)}, gap)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30, help="trials of the bench's own commands stopping")
    ap.add_argument("--faults", type=int, default=5, help="trials of each real-process fault")
    ap.add_argument("--gap", type=float, default=0.1, help="the slave's watchdog gap, s")
    a = ap.parse_args()
    wd = workdir("watchdog")
    emit({"bench": "watchdog", "scenario": "machine", **machine(), "gap_s": a.gap})
    emit(bench_pause(wd, a.gap, a.trials))
    for fault in ("master-SIGKILL", "master-SIGSTOP", "link-cut"):
        if a.faults > 0:
            emit(bench_real(wd, a.gap, fault, a.faults))


if __name__ == "__main__":
    main()
