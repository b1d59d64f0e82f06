"""Shared by the node benchmarks: start `teleop` nodes and bare loops as processes."""

from __future__ import annotations

import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from common.app.processes import NodeProcess, free_ports  # noqa: E402,F401  (free_ports: for the benchmarks)


def emit(d: dict) -> None:
    print(json.dumps(d), flush=True)


def machine() -> dict:
    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "load1": round(os.getloadavg()[0], 2)}


class Node(NodeProcess):
    """A node for a benchmark: ``--stats`` to ``workdir/NAME.json``, no recording unless asked."""

    def __init__(self, role: str, args: list[str], workdir: Path, name: str | None = None):
        name = name or role
        self.stats_path = workdir / f"{name}.json"
        if role in ("slave", "master") and "--record" not in args:
            args = [*args, "--no-record"]  # the nodes record by default; the figures here are without, unless asked
        super().__init__(role, [*args, "--stats", str(self.stats_path)], workdir / f"{name}.log", name=name, cwd=ROOT)

    def running(self) -> bool:
        return "running" in self.text()

    def reset_stats(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)

    def stop(self) -> dict:
        """SIGINT, wait (30 s), then its ``--stats`` summary (or the log's tail as ``error``)."""
        super().stop(timeout_s=30.0)
        try:
            return json.loads(self.stats_path.read_text())
        except (OSError, ValueError):
            return {"error": self.text()[-2000:]}


BARE_LOOP = r"""
import json, signal, sys, time
sys.path.insert(0, {root!r})
from common.shell import runtime as rt
rt.prepare_process()
stop = rt.StopFlag().install()
loop = rt.PeriodicLoop(0.001, spin_s={spin!r}, catch_up={catch_up!r})
if {realtime!r}:  # the nodes' --realtime, the same calls (common.shell.realtime)
    from common.shell import realtime
    print(realtime.start(realtime.RealtimePolicy(enabled=True), loop, "bare").line("bare"), flush=True)
print("running", flush=True)
loop.start()
while not stop:
    loop.wait()
    if stop.reset_requested:
        stop.reset_requested = False
        loop.reset_stats()
json.dump(loop.summary(), open({out!r}, "w"))
"""


class BareLoop(Node):
    """A 1 kHz PeriodicLoop doing no work, same sleep+spin policy as the nodes."""

    def __init__(self, workdir: Path, name: str = "bare", spin_s: float = 0.00025, catch_up: bool = True,
                 realtime: bool = False):
        self.name = name
        self.stats_path = workdir / f"{name}.json"
        self.log_path = workdir / f"{name}.log"
        self._log = open(self.log_path, "w")
        code = BARE_LOOP.format(root=str(ROOT), spin=spin_s, catch_up=catch_up, out=str(self.stats_path),
                                realtime=realtime)
        self.proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def wait_running(nodes, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if all(n.running() for n in nodes):
            return
        for n in nodes:
            if n.proc.poll() is not None:
                raise RuntimeError(f"{n.name} exited: {n.log_path.read_text()[-2000:]}")
        time.sleep(0.1)
    raise RuntimeError("nodes did not start")


def workdir(tag: str) -> Path:
    return Path(tempfile.mkdtemp(prefix=f"teleop-bench-{tag}-"))


def loop_fields(summary: dict) -> dict:
    keys = ("ticks", "p50_ms", "p99_ms", "p999_ms", "max_ms", "missed", "missed_pct", "work_max_ms", "cpu_pct", "window_s")
    return {k: summary.get(k) for k in keys}
