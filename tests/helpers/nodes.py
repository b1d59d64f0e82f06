"""Helpers for the tests that start real node processes (not a test module).

Every test uses its own free loopback ports and its own robot id, so tests
(and other Zenoh programs on the machine) cannot hear each other; every
process started is killed in a ``finally``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

from common.app.processes import NodeProcess, free_ports  # noqa: F401  (free_ports: for the tests)

ROOT = Path(__file__).resolve().parents[2]


def robot_id(tag: str) -> str:
    return f"{tag}-{uuid.uuid4().hex[:8]}"


# The demo run that tests/nodes/test_nodes.py checks against `teleop sim` and tests/nodes/test_compose.py compares
# the containers with: the paper scenario at 1 s one way for 25 s, no camera hold, no console. One run (the session
# fixture ``shared_demo`` in tests/conftest.py) serves both.
DEMO_DELAY_S = 1.0
DEMO_DURATION_S = 25.0

# What the stack adds to a round trip through netem beyond its configured delays: four loopback Zenoh hops, two
# netem forwards and the two loops' pick-up. Measured with `teleop demo --delay 1` (median round trip minus 2 s):
# 3.1 ms on an idle machine, 9.6 / 12.2 ms beside 2 / 4 CPU hogs (loops late 3.1 / 3.8 ms), 14.7 ms on the CI
# machine of 12-25 (loops late only 1.4 ms: the loops' lateness does not predict it). Bounded at twice the largest
# seen; one way (two hops) is half of it.
STACK_ROUND_TRIP_S = 0.030


def run_demo(out: Path, robot: str) -> dict:
    """`teleop demo` on that scenario into ``out`` (a process, as a user runs it); its metrics.json."""
    cmd = [sys.executable, "-m", "common.app.cli", "demo", "--delay", f"{DEMO_DELAY_S:g}", "--duration",
           f"{DEMO_DURATION_S:g}", "--out", str(out), "--quiet", "--no-plots", "--robot", robot,
           "--frames", "0", "--no-console"]  # the same run as the sim's: no camera hold (tested in test_master_vision)
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads((Path(out) / "metrics.json").read_text())


class Proc(NodeProcess):
    """A ``teleop`` subcommand in its own process, output to ``log_dir/NAME.log``, run from the checkout, its
    default recordings under ``log_dir/runs``.

    ``stdin_pipe``: a text pipe to its standard input (netem's ``--control -``);
    otherwise /dev/null. ``prefix``: what runs the command (``ip netns exec NS``).
    """

    def __init__(self, role: str, args: list[str], log_dir: Path, prefix: list[str] | None = None, name: str = "",
                 stdin_pipe: bool = False):
        super().__init__(role, args, Path(log_dir) / f"{name or role}.log", name=name, prefix=prefix,
                         stdin_pipe=stdin_pipe, cwd=ROOT, env={"TELEOP_RUNS_DIR": str(Path(log_dir) / "runs")})

    def interrupt(self, timeout_s: float = 15.0) -> int:
        """SIGINT (after SIGCONT, should the test have stopped it); its exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"{self.name} did not stop on SIGINT:\n{self.text()[-3000:]}")


@contextmanager
def processes():
    """Collects Procs; kills whatever is still running at the end."""
    started: list[Proc] = []
    try:
        yield started
    finally:
        for p in started:
            p.kill()


def read_json(path) -> dict:
    return json.loads(Path(path).read_text())


def wait_until(pred, timeout_s: float, step_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step_s)
    return bool(pred())
