"""The one launcher of ``teleop`` node processes, for the demo, the tests and the benchmarks.

A :class:`NodeProcess` runs ``python -m common.app.cli ROLE ARGS`` in its own process with stdout and stderr
in a log file, and answers what its users ask of it: has a line appeared (``wait_for_line``, or
``wait_for`` which raises with the log's tail), the last status line, stop it with SIGINT and wait, kill it.
:func:`free_ports` finds loopback ports for the nodes' endpoints.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports free on 127.0.0.1 right now (all bound at once, then released)."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    """Linux: the child gets SIGTERM if its parent dies (even by SIGKILL)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


class NodeProcess:
    """One ``teleop ROLE ARGS`` process, output to ``log_path``.

    ``prefix``: what runs the command (``ip netns exec NS``); ``stdin_pipe``: a text pipe to its standard input
    (netem's ``--control -``), else /dev/null; ``env``: variables added to this process's environment;
    ``die_with_parent``: SIGTERM the child when its parent dies (the demo's nodes); ``new_session``: its own
    process group (a terminal's Ctrl-C reaches the parent only, which stops the nodes in order).
    """

    poll_s = 0.05  # how often the waits read the log

    def __init__(self, role: str, args: list[str], log_path: Path, *, name: str = "", prefix: list[str] | None = None,
                 stdin_pipe: bool = False, env: dict | None = None, cwd: Path | None = None,
                 die_with_parent: bool = False, new_session: bool = False):
        self.role = role
        self.name = name or role
        self.log_path = Path(log_path)
        self.argv = [sys.executable, "-m", "common.app.cli", role, *args]
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            (prefix or []) + self.argv, stdout=self._log, stderr=subprocess.STDOUT,
            stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL, text=True, cwd=cwd,
            start_new_session=new_session,
            preexec_fn=_die_with_parent if die_with_parent and os.name == "posix" else None,
            env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})))
        self.t_start = time.monotonic()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def lines(self, contains: str = "") -> list[str]:
        return [ln for ln in self.text().splitlines() if contains in ln]

    def wait_for_line(self, text: str, timeout_s: float) -> bool:
        """Whether ``text`` appears in the log within ``timeout_s`` (False at once if the process exits)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                return False
            if text in self.text():
                return True
            time.sleep(self.poll_s)
        return False

    def wait_for(self, text: str, timeout_s: float = 20.0) -> float:
        """Until ``text`` is in the log; the monotonic time it was first seen. Raises ``AssertionError`` with the
        log's tail if the process exits first or the time runs out."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if text in self.text():
                return time.monotonic()
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}) before '{text}':\n"
                                     f"{self.text()[-3000:]}")
            time.sleep(self.poll_s)
        raise AssertionError(f"{self.name}: no '{text}' after {timeout_s} s:\n{self.text()[-3000:]}")

    def last_line(self, prefix: str) -> str:
        """The newest log line starting with ``prefix`` (read from the log's last 4 KiB)."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(0, 2)
                f.seek(max(0, f.tell() - 4096))
                lines = f.read().decode(errors="replace").splitlines()
        except OSError:
            return ""
        for ln in reversed(lines):
            if ln.startswith(prefix):
                return ln
        return ""

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT (after SIGCONT, should it be stopped), wait ``timeout_s``, then kill; its exit status."""
        p = self.proc
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGINT)
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        self._close_files()
        return p.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:  # pragma: no cover
                pass
        self._close_files()

    def _close_files(self) -> None:
        for f in (self._log, self.proc.stdin):
            try:
                if f is not None and not f.closed:
                    f.close()
            except OSError:
                pass
