"""Helpers for the tests that start real node processes (not a test module).

Every test uses its own free loopback ports and its own robot id, so tests
(and other Zenoh programs on the machine) cannot hear each other; every
process started is killed in a ``finally``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_ports(n: int) -> list[int]:
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def robot_id(tag: str) -> str:
    return f"{tag}-{uuid.uuid4().hex[:8]}"


class Proc:
    """A ``teleop`` subcommand in its own process, output to a log file.

    ``stdin_pipe``: a text pipe to its standard input (netem's ``--control -``);
    otherwise /dev/null. ``prefix``: what runs the command (``ip netns exec NS``).
    """

    poll_s = 0.05  # how often wait_for reads the log

    def __init__(self, role: str, args: list[str], log_dir: Path, prefix: list[str] | None = None, name: str = "",
                 stdin_pipe: bool = False):
        self.role = role
        self.name = name or role
        self.log_path = Path(log_dir) / f"{self.name}.log"
        self._log = open(self.log_path, "w")
        argv = [sys.executable, "-m", "common.app.cli", role, *args]
        self.proc = subprocess.Popen((prefix or []) + argv, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL, text=True,
                                     cwd=ROOT, env=dict(os.environ, PYTHONUNBUFFERED="1",
                                                        TELEOP_RUNS_DIR=str(Path(log_dir) / "runs")))
        self.t_start = time.monotonic()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def lines(self, contains: str = "") -> list[str]:
        return [ln for ln in self.text().splitlines() if contains in ln]

    def wait_for(self, text: str, timeout_s: float = 20.0) -> float:
        """Until ``text`` is in the log; returns the test-clock time it was first seen."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if text in self.text():
                return time.monotonic()
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}) before '{text}':\n"
                                     f"{self.text()[-3000:]}")
            time.sleep(self.poll_s)
        raise AssertionError(f"{self.name}: no '{text}' after {timeout_s} s:\n{self.text()[-3000:]}")

    def alive(self) -> bool:
        return self.proc.poll() is None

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

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:  # pragma: no cover
                pass
        for f in (self._log, self.proc.stdin):
            try:
                if f is not None and not f.closed:
                    f.close()
            except OSError:
                pass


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
