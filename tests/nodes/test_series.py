"""The 1 kHz series a node keeps for its report: bounded memory on long runs, readable after a kill;
and every node run leaves a recording unless told not to.

``common.shell.series.SeriesLog`` spills full chunks to a folder from a writer thread
and writes the ``.npz`` column by column at exit; a node killed meanwhile
leaves whole chunks that ``read_spill`` reads back; a spill that fails (a full
disk) is said once and later rows are dropped and counted, never kept in
memory and never raised into the loop.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from common.shell.series import SeriesLog, read_spill
from tests.helpers.nodes import ROOT, Proc, free_ports, processes, read_json, robot_id

COLS = ("t", "x", "f")


def _fill(s, n, k0=0):
    for k in range(k0, k0 + n):
        s.add(k * 1e-3, np.sin(k * 1e-3), -float(k))


def test_chunks_spill_to_disk_memory_stays_one_chunk_and_the_npz_is_what_was_added(tmp_path):
    spill = tmp_path / "x.spill"
    s = SeriesLog(COLS, spill_dir=spill, chunk_rows=1000)
    ref = SeriesLog(COLS)  # everything in memory: the reference
    most_in_memory = 0
    for k in range(10_500):
        s.add(k * 1e-3, np.sin(k * 1e-3), -float(k))
        ref.add(k * 1e-3, np.sin(k * 1e-3), -float(k))
        most_in_memory = max(most_in_memory, len(s._cols[0]))
    assert most_in_memory == 999  # a full chunk leaves memory the period it fills
    s._flush()
    assert s.rows_spilled == 10_000 and len(s) == 10_500 and len(list(spill.glob("*.f64"))) == 10
    s.save_npz(tmp_path / "x.npz", dt_s=0.001, name="run")
    z = np.load(tmp_path / "x.npz")
    want = ref.arrays()
    for c in COLS:
        assert np.array_equal(z[c], want[c]), c
    assert float(z["dt_s"]) == 0.001 and str(z["name"]) == "run"
    assert not spill.exists()  # removed once the npz is complete
    # the same file numpy's own writer would give, read the same way
    np.savez_compressed(tmp_path / "y.npz", **want, dt_s=0.001, name="run")
    y = np.load(tmp_path / "y.npz")
    assert sorted(y.files) == sorted(z.files)


def test_a_killed_nodes_spill_folder_reads_back_its_whole_chunks(tmp_path):
    spill = tmp_path / "k.spill"
    s = SeriesLog(COLS, spill_dir=spill, chunk_rows=500)
    _fill(s, 1800)
    s._flush()  # as if the node were killed now: 3 whole chunks on disk, 300 rows in memory lost
    last = sorted(spill.glob("*.f64"))[-1]
    with open(spill / "000004.f64", "wb") as f:  # and a chunk the kill cut short
        f.write(last.read_bytes()[:1234])
    r = read_spill(spill)
    assert len(r["t"]) == 1500 and np.array_equal(r["t"], np.arange(1500) * 1e-3)
    assert np.array_equal(r["f"], -np.arange(1500.0))


def test_a_spill_that_fails_is_said_once_and_later_rows_are_counted_not_kept(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the spill folder should go")
    lines = []
    s = SeriesLog(COLS, spill_dir=blocker / "x.spill", chunk_rows=100, log=lines.append)
    _fill(s, 1050)
    s._flush()
    assert s.failed and len(lines) == 1 and "could not spill" in lines[0], lines
    assert s.dropped == 1000 and len(s._cols[0]) == 50  # bounded: nothing kept beyond one chunk
    s.save_npz(tmp_path / "rest.npz")  # what is still in memory is saved, its t says when
    z = np.load(tmp_path / "rest.npz")
    assert np.array_equal(z["t"], np.arange(1000, 1050) * 1e-3)


@pytest.mark.network  # starts slave node processes (not for make test-fast)
def test_a_slave_recording_for_seconds_spills_and_its_npz_is_continuous_and_a_killed_one_leaves_whole_chunks(
        tmp_path):
    pa, pb = free_ports(2)
    with processes() as ps:
        a = Proc("slave", ["--robot", robot_id("sa"), "--listen", f"tcp/127.0.0.1:{pa}", "--record",
                           str(tmp_path / "a"), "--record-chunk-s", "0.5", "--duration", "3", "--status-every", "0",
                           "--stats", str(tmp_path / "a.json")], tmp_path, name="a")
        b = Proc("slave", ["--robot", robot_id("sb"), "--listen", f"tcp/127.0.0.1:{pb}", "--record",
                           str(tmp_path / "b"), "--record-chunk-s", "0.5", "--status-every", "0"], tmp_path, name="b")
        ps += [a, b]
        a.wait_for("running")
        b.wait_for("running")
        assert a.proc.wait(timeout=30) == 0
        time.sleep(max(0.0, b.t_start + 3.5 - time.monotonic()))
        b.proc.send_signal(signal.SIGKILL)
        b.proc.wait(timeout=10)
    z = np.load(tmp_path / "a" / "slave_log.npz")
    t = z["t"]
    st = read_json(tmp_path / "a.json")
    # every period once, in order, across chunks: as many rows as the loop ticked (its stats), each 1 ms after the
    # one before, up to the end of its --duration; more than two 0.5 s chunks whatever its set-up took (the first
    # tick comes after it: 0.3-0.6 s beside CPU hogs)
    assert len(t) == st["loop"]["ticks"] and len(t) > 1000 and abs(t[-1] - 3.0) < 1e-6, (len(t), st["loop"], t[-1])
    assert np.allclose(np.diff(t), 1e-3, atol=1e-9)
    assert not (tmp_path / "a" / "slave_log.spill").exists()
    assert st["recording"]["series_failed"] is None and st["recording"]["series_dropped_rows"] == 0
    # the killed one: no npz, but its whole chunks (500 rows each) read back, continuous
    assert not (tmp_path / "b" / "slave_log.npz").exists()
    r = read_spill(tmp_path / "b" / "slave_log.spill")
    # at least two whole chunks in its 3.5 s (how many more depends on how long its start-up took on this machine)
    assert len(r["t"]) >= 1000 and len(r["t"]) % 500 == 0 and np.allclose(np.diff(r["t"]), 1e-3, atol=1e-9)


@pytest.mark.network  # starts slave node processes (not for make test-fast)
def test_a_node_run_without_record_still_leaves_a_recording_and_no_record_leaves_none(tmp_path):
    runs = tmp_path / "runs"  # what Proc gives as TELEOP_RUNS_DIR
    blocked = tmp_path / "blocked"
    blocked.write_text("a file, so no folder can be made under it")
    pa, pb, pc, pd = free_ports(4)
    r1, r2 = robot_id("d1"), robot_id("d2")
    common = ["--status-every", "0", "--duration", "1.5"]
    with processes() as ps:
        a = Proc("slave", ["--robot", r1, "--listen", f"tcp/127.0.0.1:{pa}", *common], tmp_path, name="a")
        b = Proc("slave", ["--robot", r2, "--listen", f"tcp/127.0.0.1:{pb}", "--no-record", *common], tmp_path,
                 name="b")
        ps += [a, b]
        assert a.proc.wait(timeout=30) == 0 and b.proc.wait(timeout=30) == 0
        # an explicit --record that cannot be made: one line, exit 2
        c = Proc("slave", ["--robot", r1, "--listen", f"tcp/127.0.0.1:{pc}", "--record", str(blocked / "x"), *common],
                 tmp_path, name="c")
        ps.append(c)
        assert c.proc.wait(timeout=30) == 2
    made = sorted(runs.glob(f"slave-{r1}-*"))
    assert len(made) == 1, made
    assert (made[0] / "slave.mcap").stat().st_size > 0 and (made[0] / "slave_log.npz").exists()
    assert f"recording to {made[0]}" in a.text()
    assert not list(runs.glob(f"slave-{r2}-*")) and "recording to" not in b.text()
    err = [ln for ln in c.text().splitlines() if "error" in ln]
    assert len(err) == 1 and "--record" in err[0] and "Not a directory" in err[0], c.text()[-500:]
    # a default folder that cannot be made costs the recording, not the run
    p = subprocess.run([sys.executable, "-m", "common.app.cli", "slave", "--robot", r2, "--listen",
                        f"tcp/127.0.0.1:{pd}", *common], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, TELEOP_RUNS_DIR=str(blocked / "runs")))
    assert p.returncode == 0, p.stderr[-800:]
    assert "cannot record to" in p.stderr and "running without a recording" in p.stderr


def test_teleop_export_series_writes_the_npz_or_a_killed_nodes_spill_folder_as_csv(tmp_path):
    run = tmp_path / "run"
    s = SeriesLog(COLS, spill_dir=run / "slave_log.spill", chunk_rows=400)
    _fill(s, 1000)
    s._flush()  # killed here: 2 whole chunks on disk, no npz
    m = SeriesLog(COLS)
    _fill(m, 300)
    m.save_npz(run / "master_log.npz", dt_s=0.001, sent_t=np.arange(3.0))
    p = subprocess.run([sys.executable, "-m", "common.app.cli", "export", str(run), "--series"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    slave = np.genfromtxt(run / "csv" / "slave_log.csv", delimiter=",", names=True)
    master = np.genfromtxt(run / "csv" / "master_log.csv", delimiter=",", names=True)
    assert len(slave) == 800 and np.allclose(slave["t"], np.arange(800) * 1e-3) and slave.dtype.names == COLS
    assert len(master) == 300 and np.allclose(master["f"], -np.arange(300.0)) and master.dtype.names == COLS
