"""Memory over a long run at long delays: slave + netem + master for 10 minutes at 30 s and at 60 s one way.

Per delay: the three nodes as separate processes on loopback (as ``teleop
demo``: the slave listens on A, netem joins A and listens on B with
``--delay D``, the master connects to B; the paper scenario's operator,
commands and states at 100 Hz), run ``--minutes`` of wall time, the resident
set size (``VmRSS`` from ``/proc/PID/status``) of each process sampled every
``--sample-s``. The buffers that grow with the delay -- netem's delay lines
(``delay x rate`` messages per channel), the master's table of commands sent
and the virtual model's history (``round trip x rate``) -- fill during the first
round trip (2 D) and should then stay full and no larger: memory is flat once
``t > 2 D + 30 s``. Printed per delay, one JSON line: RSS of each node at the
first sample after the fill and at the end, the growth after the fill (least
squares slope, MiB per hour, and end minus fill in MiB), the peak, netem's
largest queue per channel against ``delay x rate`` (and its queue limit), and
the round trip the master measured at the end (2 D if the system still works).

The code that runs is a snapshot of the source tree taken at start (copied to
a temporary directory), so editing the tree meanwhile does not change the run.
Not part of ``make test`` (20 minutes with the defaults)::

    .venv/bin/python bench/bench_memory.py                       # 30 s and 60 s, 10 minutes each
    .venv/bin/python bench/bench_memory.py --delays 30 --minutes 3
    .venv/bin/python bench/bench_memory.py --record              # also with --record on every node
    .venv/bin/python bench/bench_memory.py --delays 30 --record --record-chunk-s 1e9   # series all in memory
    .venv/bin/python bench/bench_memory.py --delays 5 --minutes 4 --master-arg=--no-vision   # attribute growth
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _nodes import ROOT, emit, free_ports, machine

PACKAGES = ("common", "master", "slave", "netem")


def snapshot() -> Path:
    d = Path(tempfile.mkdtemp(prefix="teleop-bench-memory-src-"))
    for p in PACKAGES:
        shutil.copytree(ROOT / p, d / p, ignore=shutil.ignore_patterns("__pycache__"))
    return d


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def slope_mib_per_h(ts: list[float], ys_kib: list[float]) -> float | None:
    n = len(ts)
    if n < 3:
        return None
    mt, my = sum(ts) / n, sum(ys_kib) / n
    sxx = sum((t - mt) ** 2 for t in ts)
    if sxx == 0:
        return None
    sxy = sum((t - mt) * (y - my) for t, y in zip(ts, ys_kib))
    return round(sxy / sxx * 3600.0 / 1024.0, 2)


def run_delay(delay_s: float, minutes: float, sample_s: float, src: Path, record: bool,
              master_args: list[str] = (), chunk_s: float | None = None) -> dict:
    wd = Path(tempfile.mkdtemp(prefix=f"teleop-bench-memory-{delay_s:g}s-"))
    pa, pb = free_ports(2)
    ep_a, ep_b = f"tcp/127.0.0.1:{pa}", f"tcp/127.0.0.1:{pb}"
    robot = f"mem{int(delay_s)}-{os.getpid()}"
    run_s = minutes * 60.0
    backstop = f"{run_s + 120:g}"
    rec = ["--record", str(wd / "rec")] if record else []
    chunk = ["--record-chunk-s", f"{chunk_s:g}"] if record and chunk_s is not None else []
    if not record:
        chunk = ["--no-record"]  # slave and master record by default
    argv = {
        "slave": ["slave", "--robot", robot, "--listen", ep_a, "--duration", backstop, "--status-every", "10",
                  *chunk],
        "netem": ["netem", "--robot", robot, "--slave-connect", ep_a, "--master-listen", ep_b, "--delay",
                  f"{delay_s:g}", "--duration", backstop, "--status-every", "10"],
        "master": ["master", "--robot", robot, "--connect", ep_b, "--duration", backstop, "--status-every", "10",
                   *chunk, *master_args],
    }
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    samples: list[dict] = []
    try:
        for role in ("slave", "netem", "master"):
            logs[role] = open(wd / f"{role}.log", "w")
            procs[role] = subprocess.Popen(
                [sys.executable, "-m", "common.app.cli", *argv[role], *rec, "--stats", str(wd / f"{role}.json")],
                cwd=src, stdout=logs[role], stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env=dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(src)))
            end = time.monotonic() + 60
            while "running" not in (wd / f"{role}.log").read_text(errors="replace"):
                if procs[role].poll() is not None or time.monotonic() > end:
                    raise RuntimeError(f"{role} did not start: {(wd / f'{role}.log').read_text()[-2000:]}")
                time.sleep(0.05)
        t0 = time.monotonic()
        while (t := time.monotonic() - t0) < run_s:
            for role, p in procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{role} exited: {(wd / f'{role}.log').read_text()[-2000:]}")
            samples.append({"t_s": round(t, 1), **{role: rss_kib(p.pid) for role, p in procs.items()}})
            time.sleep(max(0.0, sample_s - (time.monotonic() - t0 - t)))
        stats = {}
        for role in ("master", "netem", "slave"):
            procs[role].send_signal(signal.SIGINT)
            try:
                procs[role].wait(timeout=60)
            except subprocess.TimeoutExpired:
                procs[role].kill()
            try:
                stats[role] = json.loads((wd / f"{role}.json").read_text())
            except (OSError, ValueError):
                stats[role] = {}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()
    fill_s = 2 * delay_s + 30.0
    after = [s for s in samples if s["t_s"] >= fill_s] or samples[-2:]
    out: dict = {"bench": "memory", "delay_s": delay_s, "minutes": minutes, "record": record,
                 "master_args": list(master_args),
                 "samples": len(samples), "fill_s": fill_s, "workdir": str(wd)}
    for role in ("slave", "netem", "master"):
        ts = [s["t_s"] for s in after if s[role] is not None]
        ys = [s[role] for s in after if s[role] is not None]
        allv = [s[role] for s in samples if s[role] is not None]
        out[role] = {
            "rss_start_mib": round(allv[0] / 1024, 1) if allv else None,
            "rss_after_fill_mib": round(ys[0] / 1024, 1) if ys else None,
            "rss_end_mib": round(ys[-1] / 1024, 1) if ys else None,
            "growth_after_fill_mib": round((ys[-1] - ys[0]) / 1024, 2) if ys else None,
            "slope_after_fill_mib_per_h": slope_mib_per_h(ts, ys),
            "rss_peak_mib": round(max(allv) / 1024, 1) if allv else None,
        }
    ns = stats.get("netem", {})
    sh = ns.get("shapers", {})
    cfg = ns.get("config", {})
    rates = {"m2s.cmd": 100.0, "s2m.state": 100.0}
    out["netem_queues"] = {k: {"max_held": v.get("max_held"), "expected_delay_x_rate": round(delay_s * rates[k])
                               if k in rates else None,
                               "queue_limit": None if k not in cfg else _limit(cfg[k])}
                           for k, v in sh.items() if v.get("offered")}
    ml = stats.get("master", {})
    out["master_rtt_s"] = (ml.get("link") or {}).get("rtt_s")
    out["master_states"] = (ml.get("link") or {}).get("states")
    out["master_loop_missed_pct"] = (ml.get("loop") or {}).get("missed_pct")
    out["slave_loop_missed_pct"] = (stats.get("slave", {}).get("loop") or {}).get("missed_pct")
    out["slave_cmd_rx"] = (stats.get("slave", {}).get("counts") or {}).get("cmd_rx")
    (wd / "samples.json").write_text(json.dumps(samples))
    return out


def _limit(c: dict) -> int:
    sys.path.insert(0, str(ROOT))
    from netem.shaper import ShapeConfig

    return ShapeConfig(**c).effective_queue_limit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delays", type=float, nargs="+", default=[30.0, 60.0], help="one-way delays, s")
    ap.add_argument("--minutes", type=float, default=10.0, help="wall time per delay (default 10)")
    ap.add_argument("--sample-s", type=float, default=5.0, help="RSS sampling period (default 5 s)")
    ap.add_argument("--record", action="store_true", help="run every node with --record too")
    ap.add_argument("--record-chunk-s", type=float, metavar="S",
                    help="with --record: the slave's and master's --record-chunk-s (default theirs, 60; a huge value "
                         "keeps the whole series in memory, as before the spill existed)")
    ap.add_argument("--master-arg", action="append", default=[], metavar="ARG",
                    help="an extra argument for the master (repeatable), e.g. --master-arg=--no-vision")
    a = ap.parse_args()
    src = snapshot()
    try:
        emit({"bench": "memory", "scenario": "machine", **machine(), "source_snapshot": str(src)})
        for d in a.delays:
            emit(run_delay(d, a.minutes, a.sample_s, src, a.record, a.master_arg, a.record_chunk_s))
    finally:
        shutil.rmtree(src, ignore_errors=True)


if __name__ == "__main__":
    main()
