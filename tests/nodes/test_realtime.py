"""--realtime (common.shell.realtime): what runs is what the report says, a refusal costs only that step.

Nothing here makes the test process itself real-time: the real system calls run in child processes.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.app import scenario as scenario_mod
from common.shell import runtime as rt
from common.shell import realtime

ROOT = Path(__file__).resolve().parents[2]


class RefusingSystem:
    """A system without the privileges: every call fails as Linux fails it for an unprivileged user."""

    def set_fifo(self, tid, priority, reset_on_fork):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    def threads(self):
        return [(os.getpid(), "python")]

    def mlockall(self, flags):
        raise OSError(errno.ENOMEM, "Cannot allocate memory")

    def pin(self, tid, cpu):
        raise OSError(errno.EINVAL, "Invalid argument")


class FakeGc:
    def __init__(self, count=(0, 0, 0)):
        self.count = list(count)
        self.collected: list[int] = []
        self.enabled = True

    def get_threshold(self):
        return (700, 10, 10)

    def get_count(self):
        return tuple(self.count)

    def collect(self, gen):
        self.collected.append(gen)
        self.count = [0, self.count[1] + 1 if gen == 0 else 0, self.count[2] + 1 if gen == 1 else 0]

    def disable(self):
        self.enabled = False


def test_a_refused_realtime_request_is_one_line_and_a_normal_run():
    g = FakeGc()
    rep = realtime.apply(realtime.RealtimePolicy(enabled=True, priority=80, cpu=3), system=RefusingSystem(),
                         gc_module=g)
    assert rep.policy == "SCHED_OTHER" and not rep.memory_locked and rep.cpu is None
    assert len(rep.refused) == 3  # FIFO, mlockall, the CPU: each said once
    line = rep.line("slave r1")
    assert "\n" not in line and "refused" in line and "SCHED_FIFO" in line and "CAP_SYS_NICE" in line
    assert rep.gc == "paced" and not g.enabled  # the collector is paced whatever the kernel allowed
    assert rep.as_dict()["policy"] == "SCHED_OTHER"


def test_without_the_flag_nothing_changes():
    g = FakeGc()
    rep = realtime.apply(realtime.RealtimePolicy(enabled=False), system=RefusingSystem(), gc_module=g)
    assert rep.policy == "SCHED_OTHER" and rep.refused == [] and g.enabled and rep.gc == "automatic"


def test_a_priority_outside_1_to_99_is_refused_not_clamped():
    rep = realtime.apply(realtime.RealtimePolicy(enabled=True, priority=120, lock_memory=False, pace_gc=False),
                         system=RefusingSystem(), gc_module=FakeGc())
    assert rep.policy == "SCHED_OTHER" and "outside 1..99" in rep.refused[0]


def test_the_flags_override_the_scenario_key():
    sc = scenario_mod.load("paper", {"realtime.enabled": True, "realtime.priority": 70, "realtime.cpu": 1})
    assert realtime.policy_from(None, None, None, sc.realtime) == realtime.RealtimePolicy(True, 70, 1)
    assert realtime.policy_from(None, 90, 0, sc.realtime) == realtime.RealtimePolicy(True, 90, 0)
    assert realtime.policy_from(None, None, None, scenario_mod.load("paper").realtime).enabled is False


def test_the_pacer_collects_only_in_slack_and_at_once_only_when_garbage_piles_up():
    g = FakeGc(count=(800, 0, 0))
    pacer = realtime.GcPacer(0.0005, gc_module=g)
    pacer(0.0002)  # less slack than asked: wait
    assert g.collected == []
    pacer(0.0008)
    assert g.collected == [0]
    pacer(0.0008)  # nothing above the threshold now
    assert g.collected == [0]
    g.count = [800, 10, 0]  # ten generation-0 passes since the last generation-1 one: CPython's rule picks gen 1
    pacer(0.0008)
    assert g.collected == [0, 1]
    g.count = [700 * 20, 0, 0]  # twenty thresholds' worth: collected even without slack
    pacer(0.0)
    assert g.collected == [0, 1, 0] and pacer.forced == 1
    assert pacer.summary()["collections"] == [2, 1, 0]


def test_the_loop_hands_its_slack_to_idle_after_the_work_before_the_deadline():
    loop = rt.PeriodicLoop(0.002, spin_s=0.0)
    seen: list[float] = []
    loop.idle = seen.append
    loop.start()
    for _ in range(20):
        loop.wait()
    # the first wait has no work behind it; every slack handed over is a time before a deadline, at most a period
    assert len(seen) >= 15 and all(0.0 < s <= 0.002 + 1e-9 for s in seen)


_CHILD = r"""
import json, os, sys
sys.path.insert(0, {root!r})
from common.shell import realtime
rep = realtime.apply(realtime.RealtimePolicy(enabled=True, priority=10, cpu=0))
status = open("/proc/self/status").read()
lck = next(int(l.split()[1]) for l in status.splitlines() if l.startswith("VmLck:"))
print(json.dumps({{"rep": rep.as_dict(), "kernel_policy": os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK,
                  "fifo": os.SCHED_FIFO, "prio": os.sched_getparam(0).sched_priority, "vmlck_kb": lck,
                  "affinity": sorted(os.sched_getaffinity(0))}}))
"""


def test_what_the_report_says_is_what_the_kernel_runs():
    out = subprocess.run([sys.executable, "-c", _CHILD.format(root=str(ROOT))], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    d = json.loads(out)
    rep = d["rep"]
    if rep["policy"] == "SCHED_FIFO":
        assert d["kernel_policy"] == d["fifo"] and d["prio"] == 10
    else:  # no privilege here: refused, said so, and the process is a normal one
        assert rep["refused"] and d["kernel_policy"] != d["fifo"]
    assert rep["memory_locked"] == (d["vmlck_kb"] > 0)
    if rep["cpu"] == 0:
        assert d["affinity"] == [0]


@pytest.mark.network
def test_a_slave_run_with_realtime_says_in_its_stats_which_policy_ran(tmp_path):
    stats = tmp_path / "slave.json"
    p = subprocess.run([sys.executable, "-m", "common.app.cli", "slave", "--robot", "rtt", "--listen",
                        "tcp/127.0.0.1:0", "--realtime", "--duration", "1.5", "--no-record", "--status-every", "0",
                        "--stats", str(stats)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(stats.read_text())["realtime"]
    assert d["requested"] and d["gc"] == "paced" and d["gc_pacer"] is not None
    assert ("real-time: " + d["policy"]) in p.stderr
    assert d["policy"] == "SCHED_FIFO" or d["refused"]
