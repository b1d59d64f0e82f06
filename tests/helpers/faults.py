"""Helpers for the fault, fuzz and long-delay tests (not a test module).

What they start are real ``teleop`` processes and real Zenoh sessions on
loopback, on ports and robot ids of their own; everything started is killed in
a ``finally`` (a process stopped with SIGSTOP is killed too: SIGKILL reaches a
stopped process).

* :class:`Node`: a ``teleop`` subcommand with its output in a log file and,
  for netem, a pipe to its ``--control -`` input (``cut``/``hold``/``pass``).
* :class:`Tap`: a Zenoh session of the test (peer, explicit endpoints, no
  multicast) that records decoded messages of some keys with their arrival
  time on the test's clock.
* :class:`Commander`: the test plays the master: the master's liveliness
  token and ``cmd`` messages at 100 Hz along a position profile, with the send
  time of every sequence number on the test's clock (so a test knows exactly
  how old the command a slave executes is).
* :func:`router`: a zenoh-python session in router mode, the stand-in for
  ``zenohd`` (as ``bench/bench_scale.py``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from common import wire
from common.shell.zenoh_session import make_config
from tests.helpers.nodes import ROOT, Proc, free_ports, robot_id, wait_until  # noqa: F401  (re-exported for the tests)

import zenoh


def loop_slack_s(stats_path, floor_s: float) -> float:
    """How late the node's 1 kHz loop woke at worst in this run (its ``--stats`` loop max), at least ``floor_s``.

    A reference measured in the same test for bounds in the node's tick time: a command that arrives while the
    loop is behind is drained in a catch-up tick and applied at that tick's deadline, earlier than its arrival by
    up to the loop's lateness (0.05 s at most: the catch-up limit), so a watchdog's ``cmd_age_s`` reads up to that
    much more than the gap. On an idle machine this is ``floor_s``; beside CPU hogs tens of ms.
    """
    import json

    try:
        max_ms = json.loads(Path(stats_path).read_text())["loop"]["max_ms"] or 0.0
    except (OSError, ValueError, KeyError):
        return floor_s
    return max(floor_s, min(max_ms * 1e-3, 0.05))


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Node(Proc):
    """``python -m common.app.cli ROLE ARGS`` with stdout+stderr in ``DIR/NAME.log``; ``control``: netem's input."""

    poll_s = 0.005  # reaction times are measured from when a line is seen

    def __init__(self, role: str, args: list[str], log_dir: Path, name: str = "", control: bool = False):
        super().__init__(role, list(args) + (["--control", "-"] if control else []), log_dir, name=name,
                         stdin_pipe=control)

    def wait_for(self, text: str, timeout_s: float = 30.0) -> float:
        return super().wait_for(text, timeout_s)

    def control(self, line: str) -> None:
        """A line to netem's ``--control -`` input."""
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def signal(self, sig: int) -> float:
        self.proc.send_signal(sig)
        return time.monotonic()

    def interrupt(self, timeout_s: float = 20.0) -> int:
        return super().interrupt(timeout_s)


@contextmanager
def nodes():
    """Collects Nodes (and anything with ``kill()``); kills whatever still runs at the end."""
    started: list = []
    try:
        yield started
    finally:
        for n in reversed(started):
            try:
                n.kill()
            except Exception:  # pragma: no cover - still kill the others
                pass


class Tap:
    """A test-side Zenoh session recording decoded messages ``(t_rx, kind, msg)`` of some channels."""

    def __init__(self, robot: str, *, connect=(), listen=(), channels=("state",), raw: bool = False):
        self.session = zenoh.open(make_config(connect=list(connect), listen=list(listen)))
        self.msgs: list = []
        self.raw: list = []
        self.bad: list = []
        self._lock = threading.Lock()
        self._subs = []
        for ch in channels:
            self._subs.append(self.session.declare_subscriber(wire.key(robot, ch), self._cb(ch, raw)))

    def _cb(self, ch: str, raw: bool):
        def cb(sample):
            t = time.monotonic()
            b = sample.payload.to_bytes()
            try:
                m = wire.decode(b, ch)
            except wire.WireError as e:
                with self._lock:
                    self.bad.append((t, ch, e.fault))
                return
            with self._lock:
                self.msgs.append((t, ch, m))
                if raw:
                    self.raw.append((t, ch, b))
        return cb

    def of(self, ch: str = "state", since: float = 0.0) -> list:
        with self._lock:
            return [(t, m) for t, c, m in self.msgs if c == ch and t >= since]

    def last(self, ch: str = "state"):
        with self._lock:
            for t, c, m in reversed(self.msgs):
                if c == ch:
                    return m
        return None

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.session.close()

    def kill(self) -> None:  # for nodes()
        try:
            self.close()
        except Exception:
            pass


class Commander:
    """The test as the master: token + ``cmd`` at ``rate_hz`` along ``profile(t) -> (x_m, xd_m)``.

    ``sent[seq]`` is the send time on the test's clock. ``paused`` stops
    publishing (the token stays); ``stop()`` ends the thread.
    """

    def __init__(self, session, robot: str, profile, rate_hz: float = 100.0, token: bool = True):
        self.session = session
        self.profile = profile
        self.period = 1.0 / rate_hz
        # BLOCK, not the master's DROP: ``sent`` is what the tests count, so a command must not vanish in the
        # test's own transmit queue (a catch-up burst after this thread stalled on a loaded machine)
        self.pub = session.declare_publisher(wire.key(robot, "cmd"), express=True,
                                             congestion_control=zenoh.CongestionControl.BLOCK,
                                             priority=zenoh.Priority.REAL_TIME)
        self.token = session.liveliness().declare_token(wire.alive_key(robot, "master")) if token else None
        self.sent: dict[int, float] = {}
        self.seq = 0
        self.paused = False
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            target = self.t0 + k * self.period
            now = time.monotonic()
            if target > now:
                time.sleep(target - now)
            k += 1
            if self.paused:
                continue
            t = time.monotonic() - self.t0
            x, xd = self.profile(t)
            self.sent[self.seq] = time.monotonic()
            self.pub.put(wire.encode("cmd", seq=self.seq, t=t, x_m=x, xd_m=xd))
            self.seq += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        if self.token is not None:
            try:
                self.token.undeclare()
            except Exception:
                pass
            self.token = None

    def kill(self) -> None:  # for nodes()
        self.stop()


ROUTER = r"""
import sys, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"router"')
conf.insert_json5("listen/endpoints", '["%s"]' % sys.argv[1])
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf) as s:
    print("running", flush=True)
    sys.stdin.read()
"""


class Router:
    """A Zenoh router (zenoh-python session in router mode) listening on ``endpoint``."""

    def __init__(self, endpoint: str):
        self.proc = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint], cwd=ROOT, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline().strip()
        if line != "running":
            self.kill()
            raise AssertionError(f"router did not start: {line}")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass


def rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def measured(what: str, **figures) -> None:
    """Print a measured figure (``pytest -s`` shows it) and append it to ``$TELEOP_MEASURED`` (JSON lines) if set:
    the numbers of docs/reliability.md come from these lines."""
    import json

    line = json.dumps({"what": what, **figures}, default=str)
    print("MEASURED " + line)
    path = os.environ.get("TELEOP_MEASURED")
    if path:
        with open(path, "a") as f:
            f.write(line + "\n")


BARE_LOOP = r"""
import json, sys, time
sys.path.insert(0, sys.argv[2])
from common.shell import runtime as rt
work_s = float(sys.argv[3])
rt.prepare_process()
stop = rt.StopFlag().install()
loop = rt.PeriodicLoop(0.001, spin_s=0.00025, catch_up=True)
print("running", flush=True)
loop.start()
while not stop:
    loop.wait()
    t_work = time.thread_time()
    while time.thread_time() - t_work < work_s:   # this thread's own CPU: as busy as a node's period
        pass
    if stop.reset_requested:
        stop.reset_requested = False
        loop.reset_stats()
json.dump(loop.summary(), open(sys.argv[1], "w"))
"""


class BareLoop:
    """A 1 kHz loop doing nothing, with the nodes' sleep+spin policy, in its own process: the reference for what
    this machine's load alone does to a loop (SIGUSR1 restarts its statistics, SIGINT writes them).

    ``work_s``: CPU time the loop burns each period after it wakes, for a reference as busy as a node. On a
    machine with more runnable work than cores the fair scheduler gives a waking thread less claim to the CPU the
    more it has used, so a node that works in its period is late more often than a loop that does nothing, with no
    fault of its own; a reference that works as much is late as often (make test, 12-24: the flooded master missed
    29 % of its periods beside an idle reference's 20 %, the slave, which works less, 20 %)."""

    def __init__(self, stats_path: Path, work_s: float = 0.0):
        self.stats_path = Path(stats_path)
        self.proc = subprocess.Popen([sys.executable, "-c", BARE_LOOP, str(stats_path), str(ROOT), repr(work_s)],
                                     cwd=ROOT,
                                     stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
        assert self.proc.stdout.readline().strip() == "running"

    def reset(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)

    def stop(self) -> dict:
        import json

        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=10)
        return json.loads(self.stats_path.read_text())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.proc.stdout.close()


# CPU a busy reference loop burns each period, to be at least as busy as a node: the nodes' processes use 20-31 % of
# a core on a quiet machine with the spin (TELEOP_MEASURED=... {slave,master}_loop.cpu_pct; the slave re-forming
# its model 50 times a second: 31 %, CI 12-25); at 0.2 ms the reference's own came out 29-37 % quiet, too close;
# at 0.3 ms, 45-48 %. The tests check that it was
BUSY_WORK_S = 0.0003


class ReferenceLoops:
    """The two reference loops a node's loop is judged against, beside it in the same window: an idle
    :class:`BareLoop` and a busy one (``work_s``). Beside other work the fair scheduler wakes the idle one sooner
    than a node that works in its period (BareLoop's docstring; CI on 12-25: a slave re-forming its model missed
    38 % of its periods beside an idle reference's 32 %, on a machine that had no time to spare), and what the
    CPU used does to a loop is not monotonic (half loaded, 12-24: the idle one missed 6.1 %, the busy one 2.9 %,
    a slave 6.4 %), so a node is held to the worse of the two. ``stop()`` gives both summaries and the worse
    figures (``missed_pct``, ``p50_ms``, ``max_ms``, and ``cpu_pct``: the busy one's)."""

    def __init__(self, directory: Path, work_s: float = BUSY_WORK_S):
        self.idle = BareLoop(Path(directory) / "bare.json")
        try:
            self.busy = BareLoop(Path(directory) / "busy.json", work_s=work_s)
        except BaseException:
            self.idle.kill()
            raise

    def reset(self) -> None:
        self.idle.reset()
        self.busy.reset()

    def stop(self) -> dict:
        idle, busy = self.idle.stop(), self.busy.stop()
        worse = {k: max(idle[k] or 0.0, busy[k] or 0.0) for k in ("missed_pct", "p50_ms", "max_ms")}
        return {"idle": idle, "busy": busy, **worse, "cpu_pct": busy["cpu_pct"] or 0.0}

    def kill(self) -> None:
        for loop in (self.idle, self.busy):
            try:
                loop.kill()
            except Exception:  # pragma: no cover - still kill the other
                pass
