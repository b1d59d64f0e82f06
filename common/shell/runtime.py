"""A real-time periodic loop on the monotonic clock, with lateness statistics.

Imperative shell, not core: this is the one place that reads the clock for a
node's control loop. The decision cores get the tick's time as an argument.

Waiting for a deadline (:meth:`PeriodicLoop.wait`) sleeps most of the way
(``time.sleep`` overshoots by ~0.1 ms, sometimes by milliseconds) and spins the
last ``spin_s`` on ``time.monotonic()``, so the wake-up is precise without
burning a whole core: at 1 kHz with the default 0.25 ms spin a loop costs
about a quarter of a core in spinning. The spin yields on every turn
(``os.sched_yield()``: it releases the GIL and lets any runnable thread have
the CPU), so Zenoh's threads are never shut out by a spinning loop.

Deadlines are ``t0 + k·period`` (the loop never drifts). A deadline the loop
reaches more than a period late is a *missed period*. What happens then
depends on who owns time:

* ``catch_up=False`` (a loop driving real hardware): the deadlines that
  passed are skipped, no work is done for them (a servo does not replay old
  periods); the tick returned is the newest deadline.
* ``catch_up=True`` (a loop whose world is simulated in tick time: the
  simulated arm, the simulated operator and the virtual model advance one
  fixed period per tick): every deadline gets its tick, the late ones back to
  back until the loop has caught up, so the simulation sees uniform periods
  exactly as ``teleop sim`` does (a skipped period would be a 2 ms step that
  the fixed-period derivative filters take for a velocity spike). Behind by
  more than ``max_behind_s`` (a long stall), it skips as above.

Either way the count of missed periods is the same for the same wake-ups. Lateness (wake time minus deadline) of
every tick goes into a 1 µs histogram (exact max, p50/p99/p99.9), plus a
window that :meth:`window_summary` returns and resets, for status lines.

Typical use::

    loop = PeriodicLoop(0.001)
    while not stop:
        t = loop.wait()          # seconds since the loop started, the tick's deadline
        ... one period of work at time t ...
    print(loop.summary())        # {"ticks":..., "p50_ms":..., "p99_ms":..., "max_ms":..., "missed":...}
"""

from __future__ import annotations

import gc
import json
import math
import sys
import time
from array import array
from pathlib import Path

from common import wire
from common.shell.series import SeriesLog

__all__ = ["PeriodicLoop", "LatenessStats", "prepare_process", "bare_loop", "busy_loop"]

_HIST_US = 20_000  # 1 µs bins up to 20 ms; later wake-ups are kept exactly
_OVER_MAX = 10_000  # ... the first 10 000 of them (then only max, count and sum): memory stays bounded
_WIN_MAX = 100_000  # a status window holds at most this many lateness samples (100 s at 1 kHz)
_sched_yield = getattr(__import__("os"), "sched_yield", lambda: time.sleep(0))


class LatenessStats:
    """Histogram of lateness (s) with exact max and overflow values."""

    __slots__ = ("hist", "over", "n", "max_s", "missed", "sum_s")

    def __init__(self) -> None:
        self.hist = [0] * _HIST_US
        self.over: list[float] = []
        self.n = 0
        self.max_s = 0.0
        self.sum_s = 0.0
        self.missed = 0

    def add(self, late_s: float) -> None:
        i = int(late_s * 1e6)
        if i < _HIST_US:
            self.hist[i if i > 0 else 0] += 1
        elif len(self.over) < _OVER_MAX:
            self.over.append(late_s)
        else:  # counted in the top bin: a percentile that falls there reads 20 ms, a lower bound
            self.hist[_HIST_US - 1] += 1
        self.n += 1
        self.sum_s += late_s
        if late_s > self.max_s:
            self.max_s = late_s

    def percentile_s(self, q: float) -> float:
        """Upper edge of the 1 µs bin holding the q-th percentile (q in 0..100)."""
        if self.n == 0:
            return math.nan
        rank = math.ceil(q / 100.0 * self.n)
        rank = min(max(rank, 1), self.n)
        acc = 0
        for i, c in enumerate(self.hist):
            acc += c
            if acc >= rank:
                return min((i + 1) * 1e-6, self.max_s)
        over = sorted(self.over)
        return over[rank - acc - 1]

    def summary(self, period_s: float) -> dict:
        n = self.n
        total = n + self.missed
        return {
            "ticks": n,
            "p50_ms": _ms(self.percentile_s(50)),
            "p99_ms": _ms(self.percentile_s(99)),
            "p999_ms": _ms(self.percentile_s(99.9)),
            "max_ms": _ms(self.max_s) if n else None,
            "mean_ms": _ms(self.sum_s / n) if n else None,
            "missed": self.missed,
            "missed_pct": round(100.0 * self.missed / total, 4) if total else 0.0,
            "period_ms": round(period_s * 1e3, 6),
        }


def _ms(s: float) -> float | None:
    return None if s is None or not math.isfinite(s) else round(s * 1e3, 4)


class PeriodicLoop:
    """Fixed-rate loop on ``time.monotonic``: sleep, then spin to the deadline."""

    def __init__(self, period_s: float, *, spin_s: float = 0.00025, clock=time.monotonic, t0: float | None = None,
                 catch_up: bool = False, max_behind_s: float = 0.05):
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        if spin_s < 0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s!r}")
        self.period_s = float(period_s)
        self.spin_s = float(spin_s)
        self.clock = clock
        self.catch_up = bool(catch_up)
        self.max_behind_s = float(max_behind_s)
        self.t0 = clock() if t0 is None else float(t0)
        self.k = 0
        self.stats = LatenessStats()
        self._win: array = array("d")
        self._win_missed = 0
        self._work_max_s = 0.0
        self._last_wake: float | None = None
        self._stats_t0 = self.t0
        self._cpu0 = time.process_time()
        # idle(slack_s): called after a period's work when the deadline is still ahead (--realtime: the paced
        # garbage collector, common.shell.realtime.GcPacer); None: nothing
        self.idle = None

    def start(self) -> None:
        """Skip to the first deadline after now (call right before the loop, after set-up)."""
        self.k = max(self.k, math.ceil((self.clock() - self.t0) / self.period_s))
        self._last_wake = None
        self.reset_stats()

    def now(self) -> float:
        """The loop's clock: seconds since ``t0``."""
        return self.clock() - self.t0

    def wait(self) -> float:
        """Block until the next deadline; return it (seconds since ``t0``)."""
        clock = self.clock
        now = clock()
        if self._last_wake is not None:
            work = now - self._last_wake
            if work > self._work_max_s:
                self._work_max_s = work
        period = self.period_s
        deadline = self.t0 + self.k * period
        if now < deadline and self.idle is not None:
            self.idle(deadline - now)
            now = clock()
        if now < deadline:
            sleep_s = deadline - now - self.spin_s
            if sleep_s > 0.0:
                time.sleep(sleep_s)
            now = clock()
            yield_ = _sched_yield
            release_until = deadline - 20e-6
            while now < release_until:
                # sched_yield() releases the GIL and the CPU for a moment: a Zenoh thread that has a
                # message to deliver runs now (also on a 2-core machine where both cores spin), so a
                # message that arrives during the spin is in the inbox at this deadline, not the next one
                yield_()
                now = clock()
            while now < deadline:  # the last 20 µs: spin on the clock alone
                now = clock()
        late = now - deadline
        if late >= period:
            if self.catch_up and late < self.max_behind_s:
                self.stats.missed += 1  # this deadline runs now, a period or more late
                self._win_missed += 1
            else:  # skip the deadlines that passed while we were away
                skip = int(late / period)
                self.stats.missed += skip
                self._win_missed += skip
                self.k += skip
                deadline += skip * period
        self.stats.add(late)
        if len(self._win) >= _WIN_MAX:  # nobody asks for window summaries (--status-every 0): keep memory flat
            self._win = array("d")
        self._win.append(late)
        self.k += 1
        self._last_wake = now
        return deadline - self.t0

    def reset_stats(self) -> None:
        """Start the statistics afresh (the loop itself goes on)."""
        self.stats = LatenessStats()
        self._win = array("d")
        self._win_missed = 0
        self._work_max_s = 0.0
        self._stats_t0 = self.clock()
        self._cpu0 = time.process_time()

    def time_left(self) -> float:
        """Seconds until the next deadline (negative when late)."""
        return self.t0 + self.k * self.period_s - self.clock()

    def summary(self) -> dict:
        d = self.stats.summary(self.period_s)
        d["work_max_ms"] = _ms(self._work_max_s)
        d["spin_ms"] = round(self.spin_s * 1e3, 4)
        d["catch_up"] = self.catch_up
        span = self.clock() - self._stats_t0
        d["window_s"] = round(span, 3)
        d["cpu_pct"] = round(100.0 * (time.process_time() - self._cpu0) / span, 2) if span > 0 else None
        return d

    def window_summary(self) -> dict:
        """Lateness since the previous call: p50/p99/max ms and missed periods."""
        w = sorted(self._win)
        n = len(w)
        out = {"ticks": n, "missed": self._win_missed}
        if n:
            out["p50_ms"] = round(w[n // 2] * 1e3, 3)
            out["p99_ms"] = round(w[min(n - 1, int(0.99 * n))] * 1e3, 3)
            out["max_ms"] = round(w[-1] * 1e3, 3)
        self._win = array("d")
        self._win_missed = 0
        return out


def prepare_process(*, switch_interval_s: float = 0.0005) -> None:
    """Settings for a process that runs a 1 kHz loop in Python.

    * ``gc.freeze()``: objects alive after set-up (modules, cores, sessions)
      move to the permanent generation, so a full collection does not walk
      them while the loop runs (a gen-2 pass over a big heap takes ms).
    * A shorter GIL switch interval (default 5 ms): a Zenoh callback thread
      holding the GIL delays the loop's wake-up by at most this much.
    """
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(switch_interval_s)


def bare_loop(duration_s: float, period_s: float = 0.001, *, spin_s: float = 0.00025, catch_up: bool = False) -> dict:
    """A loop doing no work for ``duration_s``: the reference for benchmarks."""
    loop = PeriodicLoop(period_s, spin_s=spin_s, catch_up=catch_up)
    end = duration_s
    t = 0.0
    while t < end:
        t = loop.wait()
    return loop.summary()


def busy_loop(duration_s: float, period_s: float = 0.001) -> dict:
    """A pure busy-wait loop (spins the whole period): the tightest reference."""
    return bare_loop(duration_s, period_s, spin_s=period_s * 2)


# ---------------------------------------------------------------------------
# Node shell helpers: stop on signals, status lines, in-memory series logs


class StopFlag:
    """Set by SIGINT/SIGTERM (installed by :meth:`install`), polled by a loop.

    SIGUSR1 sets ``reset_requested`` instead: the loop then restarts its
    lateness statistics (a benchmark measures a window after start-up).
    """

    def __init__(self) -> None:
        self.set = False
        self.signal: int | None = None
        self.reset_requested = False

    def __bool__(self) -> bool:
        return self.set

    def stop(self, signum: int | None = None) -> None:
        self.set = True
        self.signal = signum

    def install(self) -> "StopFlag":
        import signal

        def handler(signum, _frame):
            self.stop(signum)

        def reset(_signum, _frame):
            self.reset_requested = True

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        if hasattr(signal, "SIGUSR1"):
            signal.signal(signal.SIGUSR1, reset)
        return self


def log(line: str) -> None:
    """One status or event line to stderr (flushed: logs are read while running)."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")
    tmp.replace(path)


def save_or_log(node: str, path: Path, save) -> bool:
    """``save(path)``; on OSError (a full disk, above all) log one line, remove the partial file, return False.

    For what a node writes at exit next to its recording: a failed write costs
    that file, never the exit status or what the node writes after it.
    """
    try:
        save(path)
        return True
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        log(f"{node}: could not write {path}: {reason} (skipped)")
        for p in (Path(path), Path(path).with_suffix(Path(path).suffix + ".tmp")):
            try:
                p.unlink(missing_ok=True)
            except OSError:
                pass
        return False


def cpu_seconds() -> float:
    """CPU time (user + system) of this process so far."""
    return time.process_time()


def child_setup(niceness: int) -> None:
    """In a worker child process: ignore SIGINT (the parent stops it by closing the pipe) and yield the CPU to
    the 1 kHz loops (``os.nice``)."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(niceness)
    except OSError:
        pass


def serve_child(conn, handle) -> None:
    """In a worker child process: ``conn.send(handle(job))`` for each job received, until EOF, ``None`` or a
    broken pipe (the parent closed it or died)."""
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        try:
            conn.send(handle(job))
        except (BrokenPipeError, OSError):
            return


def stop_child(proc, conn, join_s: float = 2.0) -> None:
    """Close a child process's pipe (it sees EOF and exits), wait ``join_s``, then kill it if it has not."""
    if conn is not None:
        try:
            conn.close()
        except OSError:
            pass
    if proc is not None:
        proc.join(timeout=join_s)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=2.0)


def decode_or_count(payload: bytes, kind: str, key: str, rejects, t_s: float, who: str):
    """``wire.decode(payload, kind)``, or ``None`` for a malformed message: counted in ``rejects`` (a
    ``wire.RejectCounter``) and logged, at most once per key per second, as one line starting with ``who``."""
    try:
        if type(payload) is not bytes and hasattr(payload, "nbytes") and not isinstance(payload, memoryview):
            # an Inbox's Oversize: a payload over its key's limit, never copied (issue 13, item 9)
            raise wire.WireError(wire.OVERSIZE, f"{kind} payload {payload.nbytes} B > "
                                                f"{wire.MAX_PAYLOAD_BYTES[kind]} B (not copied)")
        return wire.decode(payload, kind)
    except wire.WireError as e:
        line = rejects.record(key, e, t_s)
        if line:
            log(f"{who}: {line}")
        return None


def ticks(loop: "PeriodicLoop", stop: "StopFlag"):
    """``loop.start()``, then each tick's time until ``stop``; SIGUSR1 (``stop.reset_requested``, a benchmark
    starting its measuring window) restarts the loop's statistics."""
    loop.start()
    while not stop:
        t = loop.wait()
        if stop.reset_requested:
            stop.reset_requested = False
            loop.reset_stats()
        yield t


def series_log(record_dir, role: str, columns, rate_hz: float, *, chunk_s: float = 60.0, suffix: str = "log"):
    """The node's ``SeriesLog`` for a recording in ``record_dir`` (None without one): chunks of ``chunk_s`` seconds
    spill to ``record_dir/<role>_<suffix>.spill/`` so memory stays bounded on runs of hours."""
    if record_dir is None:
        return None
    rows = max(1, int(round(max(chunk_s, 1e-3) * rate_hz)))
    return SeriesLog(columns, spill_dir=Path(record_dir) / f"{role}_{suffix}.spill", chunk_rows=rows,
                     log=lambda line: log(f"{role}: {line}"))
