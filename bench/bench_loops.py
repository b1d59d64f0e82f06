"""Master and slave loop lateness at 1 kHz while state (and frames) stream, next to bare loops.

One run, everything at the same time on this machine: a slave and a master
node talking directly over loopback Zenoh, a bare ``common.shell.runtime.PeriodicLoop``
doing no work (same sleep-then-spin policy and catch-up mode as the nodes),
and with ``--busy`` also a pure busy-wait loop (spins the whole period; it
takes most of a core, which on a 2-core machine makes everything else late,
so it is not in the default run). After all are up the
bench starts every loop's statistics at once (SIGUSR1), waits ``--seconds``,
stops them and prints one JSON line per loop per scenario:

* ``state100``: state at 100 Hz, commands at 100 Hz (the defaults);
* ``state1k_frames30``: state at 1 kHz and 30 camera frames/s (the slave's
  ``--frames 30``: 640x480 JPEG, rendered in a child process).

Lateness: wake-up time minus deadline, per tick; missed: deadlines reached a
period or more late. Goal (issue 3): node p99 within 1.25x of the bare
loop's, and no more missed periods than it.

Under load (``--load N``, issue 15): N CPU-bound hog processes (``while 1:
pass``, normal priority) run beside everything, and each scenario runs twice
in the same invocation, first as is, then with ``--realtime`` for the slave,
the master and the bare loop (SCHED_FIFO 80, locked memory, paced collector:
``common.shell.realtime``). Each JSON line says ``load`` and ``realtime``;
the nodes' lines add ``missed_pct_minus_bare`` (percentage points) and
``p99_vs_bare``, and one ``goal`` line per scenario says whether, with
``--realtime``, both nodes missed at most 0.2 points more periods than the
real-time bare loop and had a p99 at most 1.25x its.

    .venv/bin/python bench/bench_loops.py [--seconds 20]
    .venv/bin/python bench/bench_loops.py --load 2 --scenario state100 --seconds 30
    .venv/bin/python bench/bench_loops.py --load 2 --repeat 5 --seconds 20

With ``--repeat R`` each scenario's pair of runs (plain, then
``--realtime``) is made R times, one line per loop per run (``repeat``),
then one line per loop with the medians over the R runs (``median_of``; a
figure missing in any run makes its median null), and the goal line judged on
the medians of each run's own node-against-bare figures (``p99_vs_bare``,
``missed_pct_minus_bare``: paired run by run, ``met``), with ``met_in_runs``
(in how many runs the goal was met run by run) and
``p99_within_a_bin_in_runs`` (the p99 is the upper edge of a 1 µs histogram
bin: against a bare p99 of 1 µs, 1.25x leaves no room for one bin more). With ``--realtime`` the loops'
p99 is a few microseconds, where one run's figure moves by several
microseconds from run to run (the bare loop's too): one run does not decide.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from _nodes import BareLoop, Node, emit, free_ports, loop_fields, machine, wait_running, workdir

SCENARIOS = {
    "state100": {"slave": [], "master": []},
    "state1k_frames30": {"slave": ["--state-rate", "1000", "--frames", "30"], "master": []},
}


# a CPU hog that dies with the bench (PR_SET_PDEATHSIG = 1: SIGKILL when its parent ends, also when the bench
# itself is killed; two hogs left over from a killed bench once loaded every later run)
# (and one whose parent ended before it set that up leaves at once)
HOG = ("import ctypes, os, signal; ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))\n"
       "if os.getppid() != {parent}: raise SystemExit\nwhile 1: pass")


def start_hogs(n: int) -> list:
    """n CPU-bound processes at normal priority (one per core: every core is busy all the time)."""
    hog = HOG.format(parent=os.getpid())
    return [subprocess.Popen([sys.executable, "-c", hog], stdin=subprocess.DEVNULL) for _ in range(n)]


def stop_hogs(hogs: list) -> None:
    for h in hogs:
        h.kill()
    for h in hogs:
        h.wait()


def run_one(name: str, seconds: float, busy: bool = False, realtime: bool = False, load: int = 0) -> list[dict]:
    wd = workdir("loops")
    (port,) = free_ports(1)
    ep = f"tcp/127.0.0.1:{port}"
    extra = SCENARIOS[name]
    rt_flag = ["--realtime"] if realtime else []
    nodes = []
    hogs = start_hogs(load)
    try:
        nodes.append(Node("slave", ["--robot", "bl", "--listen", ep, "--status-every", "0"] + extra["slave"] + rt_flag,
                          wd))
        nodes.append(Node("master", ["--robot", "bl", "--connect", ep, "--status-every", "0"] + extra["master"]
                          + rt_flag, wd))
        nodes.append(BareLoop(wd, "bare", catch_up=True, realtime=realtime))
        if busy:
            nodes.append(BareLoop(wd, "busy", spin_s=0.002, catch_up=True))
        wait_running(nodes)
        time.sleep(2.0)  # let connections settle and the operator start moving
        for n in nodes:
            n.reset_stats()
        time.sleep(seconds)
        results = {n.name: n.stop() for n in nodes}
    finally:
        for n in nodes:
            n.kill()
        stop_hogs(hogs)
    out = []
    bare = results["bare"]
    for who in ("slave", "master", "bare", "busy") if busy else ("slave", "master", "bare"):
        r = results[who]
        s = r.get("loop", r)
        d = {"bench": "loops", "scenario": name, "loop": who, "load": load, "realtime": realtime, **loop_fields(s)}
        if who in ("slave", "master"):
            d["policy"] = (r.get("realtime") or {}).get("policy")
            d["refused"] = (r.get("realtime") or {}).get("refused")
        if who in ("slave", "master") and bare.get("p99_ms"):
            d["p99_vs_bare"] = round(s["p99_ms"] / bare["p99_ms"], 2) if s.get("p99_ms") is not None else None
            d["missed_minus_bare"] = s["missed"] - bare["missed"]
            d["missed_pct_minus_bare"] = round(s["missed_pct"] - bare["missed_pct"], 4)
        if who == "slave":
            d["frames_sent"] = r.get("counts", {}).get("frames_sent")
            d["states_sent"] = r.get("counts", {}).get("states_sent")
        if who == "master":
            d["states_received"] = r.get("link", {}).get("states")
        out.append(d)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--scenario", choices=list(SCENARIOS), action="append")
    ap.add_argument("--busy", action="store_true", help="also run a pure busy-wait reference loop")
    ap.add_argument("--load", type=int, default=None, metavar="N",
                    help="N CPU-bound hog processes beside the loops; each scenario then runs without and with "
                         "--realtime (same invocation)")
    ap.add_argument("--repeat", type=int, default=1, metavar="R",
                    help="with --load: each scenario's pair of runs R times, then per loop the medians over the "
                         "repeats and the goal judged on them (a p99 of a few us moves by several us run to run)")
    a = ap.parse_args()
    if a.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {a.repeat}")
    if a.repeat > 1 and a.load is None:
        ap.error("--repeat needs --load (it repeats the pair of runs without and with --realtime)")
    emit({"bench": "loops", "scenario": "machine", **machine()})
    for name in a.scenario or list(SCENARIOS):
        if a.load is None:
            for d in run_one(name, a.seconds, a.busy):
                emit(d)
            continue
        rows: dict = {}
        for r in range(a.repeat):  # plain and --realtime alternate: each pair sees the same machine
            for realtime in (False, True):
                for d in run_one(name, a.seconds, a.busy, realtime=realtime, load=max(0, a.load)):
                    d["repeat"] = r
                    rows.setdefault((realtime, d["loop"]), []).append(d)
                    emit(d)
        met_runs = {who: sum(goal_met(rows[(True, who)][r], rows[(True, "bare")][r]) for r in range(a.repeat))
                    for who in ("slave", "master")}
        if a.repeat > 1:
            for (realtime, who), ds in rows.items():
                keys = MEDIAN_KEYS + (PAIRED_KEYS if who in ("slave", "master") else ())
                emit({"bench": "loops", "scenario": name, "loop": who, "load": a.load, "realtime": realtime,
                      "median_of": len(ds), **{k: median([d.get(k) for d in ds]) for k in keys}})
        # the goal on the medians of each run's own comparison with its bare loop (paired, run by run)
        paired = {who: {k: median([d.get(k) for d in rows[(True, who)]]) for k in PAIRED_KEYS}
                  for who in ("slave", "master")}
        emit({"bench": "loops", "scenario": name, "loop": "goal", "load": a.load, "repeats": a.repeat,
              "goal": "realtime nodes: missed_pct <= bare + 0.2 points and p99 <= 1.25x bare"
                      + (" (medians over the repeats of each run's node - bare and node / bare)" if a.repeat > 1
                         else ""),
              "met": {who: paired_met(paired[who]) for who in ("slave", "master")},
              "met_in_runs": met_runs,
              # p99 is the upper edge of a 1 us bin (common.shell.runtime.LatenessStats): a bare p99 of 1 us leaves
              # 1.25x no room for one bin more; within one bin of the bare loop's p99 (or 1.25x it), run by run
              "p99_within_a_bin_in_runs": {who: sum(within_a_bin(rows[(True, who)][r], rows[(True, "bare")][r])
                                                    for r in range(a.repeat)) for who in ("slave", "master")},
              "load1_end": machine()["load1"]})


MEDIAN_KEYS = ("p50_ms", "p99_ms", "p999_ms", "max_ms", "missed_pct", "work_max_ms")
PAIRED_KEYS = ("p99_vs_bare", "missed_pct_minus_bare")  # each run's node against its own bare loop
BIN_MS = 0.001  # the lateness histogram's bin
GOAL_MISSED_POINTS, GOAL_P99_RATIO = 0.2, 1.25  # issue 15: node missed <= bare + 0.2 points, p99 <= 1.25x bare


def median(xs: list) -> float | None:
    """The median, or None when any run lacks the value (a run without ticks does not drop out)."""
    if not xs or any(x is None for x in xs):
        return None
    xs = sorted(xs)
    n = len(xs)
    return round(xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2]), 4)


def goal_met(node: dict, bare: dict) -> bool:
    """Issue 15's goal for a --realtime node against the --realtime bare loop of the same run."""
    return bool(node["missed_pct"] is not None and bare["missed_pct"] is not None
                and node["missed_pct"] <= bare["missed_pct"] + GOAL_MISSED_POINTS
                and node["p99_ms"] is not None and bare["p99_ms"] and node["p99_ms"] <= GOAL_P99_RATIO * bare["p99_ms"])


def paired_met(p: dict) -> bool:
    """The goal on the medians of the runs' paired figures (None, i.e. a run without them: not met)."""
    return bool(p["missed_pct_minus_bare"] is not None and p["missed_pct_minus_bare"] <= GOAL_MISSED_POINTS
                and p["p99_vs_bare"] is not None and p["p99_vs_bare"] <= GOAL_P99_RATIO)


def within_a_bin(node: dict, bare: dict) -> bool:
    return bool(node["p99_ms"] is not None and bare["p99_ms"]
                and node["p99_ms"] <= max(GOAL_P99_RATIO * bare["p99_ms"], bare["p99_ms"] + BIN_MS + 1e-9))


if __name__ == "__main__":
    main()
