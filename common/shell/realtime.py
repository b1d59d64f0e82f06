"""Real-time scheduling for a node's 1 kHz loop: SCHED_FIFO, locked memory, a CPU, a paced garbage collector.

Imperative shell: this module changes how the kernel schedules the process and
when Python collects garbage. What it does (``apply``), in order, each step on
its own (a refused step costs that step, never the run):

1. the loop's thread (the caller) runs under ``SCHED_FIFO`` at ``priority``
   (1..99; default 80, below the kernel's own threads at 99 and franka_ros's
   98), with ``SCHED_RESET_ON_FORK``: processes and threads it starts later
   (the camera and vision workers, the console) run at normal priority, as
   they should (they do seconds of work at a time);
2. the process's other threads already running -- Zenoh's runtime, which
   runs the subscriber callbacks and so takes the GIL, and the node's Python
   helper threads -- run under ``SCHED_FIFO`` at ``priority - 1``: a CPU hog
   cannot preempt a thread that holds the GIL the loop is waiting for
   (priority inversion through the GIL), and they never preempt the loop.
   Measured (bench_loops, 1 kHz state + frames, 2 hogs): promoting Zenoh's
   threads alone left the master missing 1.6 % of its periods, promoting
   every thread 0.25 % (the real-time bare loop: 0.14 %);
3. ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (ctypes): no page of the process is
   paged out, so no major fault stalls a period;
4. ``cpu``: the loop's thread alone is pinned to that CPU (``sched_setaffinity``);
5. the collector: ``gc.freeze()`` is done by ``rt.prepare_process`` at the
   end of set-up; here automatic collection is switched off and a
   :class:`GcPacer` given to the loop (``PeriodicLoop.idle``) collects a
   generation only when the period has slack left after its work, and at once
   only when garbage piles up far past the thresholds (bounded memory comes
   before a period).

It needs root, or ``CAP_SYS_NICE`` (FIFO) and ``CAP_IPC_LOCK`` or a large
enough ``ulimit -l`` (mlockall), or ``ulimit -r`` ≥ the priority for an
unprivileged user. The kernel's RT throttling (``/proc/sys/kernel/
sched_rt_runtime_us``, default 950000 of every 1000000 µs) still leaves the
rest of the system 5 % of each CPU, so a runaway loop cannot lock a machine up.

A refused step is one line in the report (``RealtimeReport.refused``) and the
node runs as without ``--realtime``; the nodes' ``--stats`` carry
``report.as_dict()``: which policy actually ran.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import threading
import time
from dataclasses import asdict, dataclass, field

__all__ = ["RealtimePolicy", "RealtimeReport", "GcPacer", "apply", "policy_from", "start", "finish", "SYSTEM"]

MCL_CURRENT, MCL_FUTURE = 1, 2
DEFAULT_PRIORITY = 80


@dataclass(frozen=True)
class RealtimePolicy:
    """What was asked for. ``enabled=False``: nothing is changed (the default run)."""

    enabled: bool = False
    priority: int = DEFAULT_PRIORITY
    cpu: int | None = None
    lock_memory: bool = True
    pace_gc: bool = True


@dataclass
class RealtimeReport:
    """What ran: ``policy`` is the loop thread's scheduling policy after ``apply``."""

    requested: bool = False
    policy: str = "SCHED_OTHER"
    priority: int = 0
    threads_promoted: int = 0
    memory_locked: bool = False
    cpu: int | None = None
    gc: str = "automatic"
    refused: list[str] = field(default_factory=list)
    gc_pacer: dict | None = None

    def as_dict(self) -> dict:
        return asdict(self)

    def line(self, who: str) -> str:
        """One status line for the node's log."""
        if not self.requested:
            return f"{who}: scheduling SCHED_OTHER (no --realtime)"
        parts = [f"{self.policy}" + (f" priority {self.priority}" if self.policy == "SCHED_FIFO" else ""),
                 "memory locked" if self.memory_locked else "memory not locked",
                 f"cpu {self.cpu}" if self.cpu is not None else "any cpu", f"gc {self.gc}"]
        s = f"{who}: real-time: {', '.join(parts)}"
        if self.refused:
            s += "; refused: " + "; ".join(self.refused) + " (running without it)"
        return s


class _System:
    """The calls ``apply`` makes, behind one object so a test can stand in a refusing system."""

    def __init__(self) -> None:
        self._libc = None

    def set_fifo(self, tid: int, priority: int, reset_on_fork: bool) -> None:
        pol = os.SCHED_FIFO | (os.SCHED_RESET_ON_FORK if reset_on_fork else 0)
        os.sched_setscheduler(tid, pol, os.sched_param(priority))

    def policy(self, tid: int) -> int:
        return os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)

    def threads(self) -> list[tuple[int, str]]:
        """(tid, name) of this process's threads."""
        out = []
        for t in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{t}/comm") as f:
                    out.append((int(t), f.read().strip()))
            except OSError:  # the thread ended meanwhile
                pass
        return out

    def mlockall(self, flags: int) -> None:
        if self._libc is None:
            self._libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        if self._libc.mlockall(ctypes.c_int(flags)) != 0:
            e = ctypes.get_errno()
            raise OSError(e, os.strerror(e))

    def pin(self, tid: int, cpu: int) -> None:
        os.sched_setaffinity(tid, {cpu})


SYSTEM = _System()


def _why(e: OSError) -> str:
    return e.strerror or str(e) or type(e).__name__


def apply(policy: RealtimePolicy, *, system=SYSTEM, gc_module=gc) -> RealtimeReport:
    """Apply ``policy`` to the calling thread (the loop's) and its process; never raises on a refusal."""
    rep = RealtimeReport(requested=policy.enabled)
    if not policy.enabled:
        return rep
    if not 1 <= int(policy.priority) <= 99:
        rep.refused.append(f"priority {policy.priority} is outside 1..99")
    else:
        me = threading.get_native_id()  # the loop's thread (the caller)
        try:
            system.set_fifo(0, int(policy.priority), True)
            rep.policy, rep.priority = "SCHED_FIFO", int(policy.priority)
        except (OSError, AttributeError) as e:
            rep.refused.append(f"SCHED_FIFO: {_why(e) if isinstance(e, OSError) else e} (needs root or "
                               f"CAP_SYS_NICE, or ulimit -r >= {policy.priority})")
        if rep.policy == "SCHED_FIFO":
            for tid, _name in system.threads():
                if tid in (os.getpid(), me):
                    continue  # the loop itself
                try:
                    system.set_fifo(tid, max(1, int(policy.priority) - 1), False)
                    rep.threads_promoted += 1
                except OSError:
                    pass  # a thread that ended meanwhile
    if policy.lock_memory:
        try:
            system.mlockall(MCL_CURRENT | MCL_FUTURE)
            rep.memory_locked = True
        except OSError as e:
            rep.refused.append(f"mlockall: {_why(e)} (needs root, CAP_IPC_LOCK or a larger ulimit -l)")
    if policy.cpu is not None:
        try:
            system.pin(0, int(policy.cpu))
            rep.cpu = int(policy.cpu)
        except (OSError, ValueError) as e:
            rep.refused.append(f"cpu {policy.cpu}: {_why(e) if isinstance(e, OSError) else e}")
    if policy.pace_gc:
        gc_module.disable()
        rep.gc = "paced"
    return rep


class GcPacer:
    """``PeriodicLoop.idle``: collects a generation only in a period's slack.

    Called with the seconds left until the next deadline after the period's
    work. Collects the oldest generation whose count passed its threshold
    (CPython's own rule, ``gc.get_threshold()``), when at least ``min_slack_s``
    is left; regardless of slack once generation 0 holds ``force_factor``
    times its threshold (garbage must not grow without bound on a loop that
    never has slack). ``summary()``: collections, forced ones, the longest.
    """

    def __init__(self, min_slack_s: float, *, gc_module=gc, clock=time.perf_counter, force_factor: int = 20):
        if not min_slack_s >= 0:
            raise ValueError(f"min_slack_s must be >= 0, got {min_slack_s!r}")
        self.gc = gc_module
        self.clock = clock
        self.min_slack_s = float(min_slack_s)
        self.thresholds = tuple(max(1, int(t)) for t in gc_module.get_threshold())
        self.force_factor = int(force_factor)
        self.collections = [0, 0, 0]
        self.forced = 0
        self.max_s = 0.0

    def __call__(self, slack_s: float) -> None:
        c = self.gc.get_count()
        t0, t1, t2 = self.thresholds
        if c[0] < t0:
            return
        forced = c[0] >= self.force_factor * t0
        if slack_s < self.min_slack_s and not forced:
            return
        gen = 2 if c[2] >= t2 and c[1] >= t1 else 1 if c[1] >= t1 else 0
        start = self.clock()
        self.gc.collect(gen)
        took = self.clock() - start
        self.collections[gen] += 1
        if forced and slack_s < self.min_slack_s:
            self.forced += 1
        if took > self.max_s:
            self.max_s = took

    def summary(self) -> dict:
        return {"collections": list(self.collections), "forced": self.forced, "max_ms": round(self.max_s * 1e3, 4),
                "min_slack_ms": round(self.min_slack_s * 1e3, 4)}


# ---------------------------------------------------------------------------------------------------------------
# what the nodes call (their flags are in common/app/node_cmds.py)

def policy_from(enabled: bool | None, priority: int | None, cpu: int | None, section=None) -> RealtimePolicy:
    """The flags (None: not given) over the scenario's ``[realtime]`` section (its dataclass, or None)."""
    if enabled is None:
        enabled = bool(getattr(section, "enabled", False))
    if priority is None:
        priority = int(getattr(section, "priority", DEFAULT_PRIORITY))
    if cpu is None:
        sc = getattr(section, "cpu", -1)
        cpu = None if sc is None or int(sc) < 0 else int(sc)
    return RealtimePolicy(enabled=bool(enabled), priority=int(priority), cpu=cpu)


def start(policy: RealtimePolicy, loop, who: str, log=None) -> RealtimeReport:
    """In a node, right after ``runtime.prepare_process()``: apply the policy, give ``loop`` (or None) its GC pacer,
    log one line. Returns the report for the node's stats (:func:`finish` adds the pacer's figures)."""
    rep = apply(policy)
    if rep.gc == "paced" and loop is not None:
        loop.idle = GcPacer(0.5 * loop.period_s)  # half a period left after the work: room for a collection
    if log is not None and rep.requested:
        log(rep.line(who))
    return rep


def finish(rep: RealtimeReport, loop) -> dict:
    """The report as a dict for the stats, with the pacer's figures (``loop``: the loop, or the pacer itself)."""
    pacer = loop if isinstance(loop, GcPacer) else getattr(loop, "idle", None)
    if isinstance(pacer, GcPacer):
        rep.gc_pacer = pacer.summary()
    return rep.as_dict()
