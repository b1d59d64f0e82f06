"""Claims about run recordings (common/shell/recording.py): MCAP that Foxglove opens,
that survives SIGKILL and a full disk, and that exports to CSV."""

from __future__ import annotations

import base64
import datetime as dt
import errno
import io
import json
import logging
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from mcap.reader import make_reader

from common.shell.recording import COMPRESSED_IMAGE_SCHEMA_NAME, Recorder, export_csv, read_recording, recording_info
from common.shell.recording import _info_from_scan  # the path taken for truncated files

STATE = "teleop/r1/state"
CMD = "teleop/r1/cmd"
FRAME = "teleop/r1/frame"


def state_msg(k: int) -> dict:
    return {
        "v": 1,
        "seq": k,
        "echo_seq": k - 3,
        "x_s_m": 0.001 * k,
        "f_e_N": -0.25 * k,
        "contact": k % 7 == 0,
        "theta": [0.5 * k, 1.5, -2.0],
        "mode": "track",
        "contact_x_m": None,
    }


def cmd_msg(k: int) -> dict:
    return {"seq": k, "x_m_m": 0.002 * k, "gains": {"kp": 400.0, "kd": 20.0}}


def record_run(target, n: int = 300, flush_interval_s: float = 0.5, **kw) -> list[tuple[str, float, dict]]:
    """Records n steps of 1 ms of virtual time; returns what was written."""
    written = []
    with Recorder(target, node="slave", clock="virtual", flush_interval_s=flush_interval_s, **kw) as rec:
        for k in range(n):
            t = k * 1e-3
            rec.write(STATE, t, state_msg(k))
            written.append((STATE, t, state_msg(k)))
            if k % 4 == 0:
                rec.write(CMD, t, cmd_msg(k))
                written.append((CMD, t, cmd_msg(k)))
    assert rec.failed is None
    return written


# ----------------------------------------------------------------------------
# round trip and what Foxglove needs
# ----------------------------------------------------------------------------


def test_what_is_recorded_reads_back_unchanged_in_order(tmp_path):
    path = tmp_path / "run.mcap"
    written = record_run(path)
    records = list(read_recording(path))
    assert [(r.topic, r.msg) for r in records] == [(topic, msg) for topic, _, msg in written]
    assert all(abs(r.t_s - t) < 1e-9 for r, (_, t, _) in zip(records, written))
    assert isinstance(records[0].msg["seq"], int) and isinstance(records[0].msg["contact"], bool)


def test_reading_can_be_restricted_to_topics(tmp_path):
    path = tmp_path / "run.mcap"
    written = record_run(path, n=40)
    records = list(read_recording(path, topics=[CMD]))
    assert [r.msg for r in records] == [m for topic, _, m in written if topic == CMD]


def test_each_topic_is_one_json_channel_with_a_json_schema_inferred_from_its_first_message(tmp_path):
    path = tmp_path / "run.mcap"
    record_run(path, n=20)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {STATE, CMD}
    for channel in channels.values():
        assert channel.message_encoding == "json"
        assert summary.schemas[channel.schema_id].encoding == "jsonschema"
    schema = json.loads(summary.schemas[channels[STATE].schema_id].data)
    assert schema["type"] == "object"
    props = schema["properties"]
    assert props["x_s_m"] == {"type": "number"}
    assert props["seq"] == {"type": "integer"}
    assert props["contact"] == {"type": "boolean"}
    assert props["mode"] == {"type": "string"}
    assert props["theta"] == {"type": "array", "items": {"type": "number"}}
    assert props["contact_x_m"] == {"type": "number"}  # None: a float not known yet
    cmd_schema = json.loads(summary.schemas[channels[CMD].schema_id].data)
    assert cmd_schema["properties"]["gains"]["type"] == "object"


def test_log_and_publish_time_are_the_node_clock_in_nanoseconds(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, node="master", clock="monotonic") as rec:
        rec.write(STATE, 12345.678901234, {"a": 1.0})
    with open(path, "rb") as f:
        [(_, _, message)] = list(make_reader(f).iter_messages())
    assert message.log_time == message.publish_time == 12345678901234


def test_the_teleop_metadata_record_names_the_node_the_clock_and_the_start(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, node="slave", clock="virtual", metadata={"robot": "r1"}) as rec:
        rec.write(STATE, 0.0, {"a": 1.0})
    meta = recording_info(path)["metadata"]["teleop"]
    assert meta["node"] == "slave" and meta["clock"] == "virtual" and meta["robot"] == "r1"
    assert dt.datetime.fromisoformat(meta["started"]).tzinfo is not None


def test_an_explicit_channel_schema_is_used_as_given(tmp_path):
    path = tmp_path / "run.mcap"
    schema = {"title": "teleop.State", "type": "object", "properties": {"x_s_m": {"type": "number"}}}
    with Recorder(path, node="slave") as rec:
        rec.add_channel(STATE, schema)
        rec.write(STATE, 1.0, {"x_s_m": 0.5, "extra": 1})
        with pytest.raises(ValueError):
            rec.add_channel(STATE, schema)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    [s] = summary.schemas.values()
    assert s.name == "teleop.State" and json.loads(s.data) == schema
    assert [r.msg for r in read_recording(path)] == [{"x_s_m": 0.5, "extra": 1}]


def test_nan_and_infinity_are_stored_as_null_so_the_json_is_standard(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, node="slave") as rec:
        rec.write(STATE, 0.0, {"a": math.nan, "b": [1.0, math.inf, -math.inf], "name": "NaN"})
    with open(path, "rb") as f:
        [(_, _, message)] = list(make_reader(f).iter_messages())

    def reject(token):
        raise AssertionError(f"non-standard JSON token {token}")

    assert json.loads(message.data, parse_constant=reject) == {"a": None, "b": [1.0, None, None], "name": "NaN"}


def test_numpy_values_are_recorded_as_plain_numbers(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, node="slave") as rec:
        rec.write(STATE, 0.0, {"a": np.float32(0.5), "n": np.int64(3), "v": np.array([1.0, 2.0]), "f": np.float64(2.5)})
    [r] = read_recording(path)
    assert r.msg == {"a": 0.5, "n": 3, "v": [1.0, 2.0], "f": 2.5}


def test_camera_frames_round_trip_as_foxglove_compressed_image(tmp_path):
    path = tmp_path / "run.mcap"
    frames = [bytes([0xFF, 0xD8, 0xFF]) + os.urandom(500 + k) + bytes([0xFF, 0xD9]) for k in range(5)]
    with Recorder(path, node="slave") as rec:
        for k, jpeg in enumerate(frames):
            rec.write_image(FRAME, 10.0 + 0.04 * k, jpeg, frame_id="camera", extra={"seq": k})
            rec.write(STATE, 10.0 + 0.04 * k, {"x": 1.0})
    images = [r for r in read_recording(path) if r.topic == FRAME]
    assert [r.jpeg for r in images] == frames
    assert all(r.is_image and r.msg["format"] == "jpeg" and r.msg["frame_id"] == "camera" for r in images)
    assert [r.msg["seq"] for r in images] == list(range(5))
    assert images[1].msg["timestamp"] == {"sec": 10, "nsec": 40_000_000}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        [(schema, channel, message)] = [m for m in reader.iter_messages(topics=[FRAME])][:1]
    assert schema.name == COMPRESSED_IMAGE_SCHEMA_NAME
    assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
    props = json.loads(schema.data)["properties"]
    assert props["data"] == {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"}
    assert {"timestamp", "frame_id", "format"} <= set(props)
    assert base64.b64decode(json.loads(message.data)["data"]) == frames[0]  # base64 in the file itself
    assert COMPRESSED_IMAGE_SCHEMA_NAME in {s.name for s in summary.schemas.values()}


def test_a_frame_whose_base64_spells_nan_round_trips_with_the_frames_extra_fields_made_finite(tmp_path):
    """The image's base64 text goes into the JSON as it is, after the rest is encoded (one frame in three of a
    camera's held "NaN" somewhere in its base64, which sent the whole message through the encoder twice); the
    NaN check still makes the frame's own fields finite, and an extra field named "data" does not replace the
    image."""
    jpeg = base64.b64decode("NaN" * 4 + "AAAA")   # its base64 text is "NaNNaNNaNNaNAAAA"
    path = tmp_path / "run.mcap"
    with Recorder(path, node="master") as rec:
        rec.write_image(FRAME, 1.0, jpeg, "camera", extra={"err_px": float("nan"), "data": "not the image", "k": 2})
    [r] = read_recording(path)
    assert r.jpeg == jpeg and r.msg["data"] == jpeg
    assert r.msg["err_px"] is None and r.msg["k"] == 2 and r.msg["format"] == "jpeg"
    with open(path, "rb") as f:
        [(_, _, message)] = list(make_reader(f).iter_messages(topics=[FRAME]))
    raw = json.loads(message.data)
    assert raw["data"] == "NaNNaNNaNNaNAAAA" and raw["err_px"] is None


# ----------------------------------------------------------------------------
# durability: truncation, flush interval, SIGKILL
# ----------------------------------------------------------------------------


def _recording_with_flush_marks():
    """An in-memory recording with frequent flushes, the full record list, and
    (bytes written, messages written) at each point where bytes reached the
    file: a cut at or after that byte must still yield those messages."""
    buf = io.BytesIO()
    marks = []
    with Recorder(buf, node="slave", clock="virtual", flush_interval_s=0.01) as rec:
        size = buf.tell()  # header and metadata
        for k in range(120):
            t = k * 1e-3
            for topic, msg in [(STATE, state_msg(k))] + ([(CMD, cmd_msg(k))] if k % 5 == 0 else []):
                rec.write(topic, t, msg)
                if buf.tell() != size:  # this write flushed: every message so far is in the file
                    size = buf.tell()
                    marks.append((size, rec.message_count))
    data = buf.getvalue()
    full = list(read_recording(io.BytesIO(data)))
    assert len(full) == rec.message_count and len(marks) >= 10
    return data, full, marks


_CUT = _recording_with_flush_marks()


def _check_cut(offset: int) -> None:
    data, full, marks = _CUT
    got = list(read_recording(io.BytesIO(data[:offset])))  # must not raise
    flushed = max([n for size, n in marks if size <= offset], default=0)
    assert len(got) >= flushed, f"cut at {offset}: {len(got)} < {flushed} flushed"
    assert [(r.topic, r.t_s, r.msg) for r in got] == [(r.topic, r.t_s, r.msg) for r in full[: len(got)]]


def test_a_recording_cut_at_every_byte_of_its_first_chunks_reads_up_to_its_last_flush():
    data, _, marks = _CUT
    for offset in range(0, marks[3][0] + 1):  # header, metadata, four chunks and their indexes
        _check_cut(offset)


@pytest.mark.slow  # ~3000 cuts, each read to the end: a few seconds
def test_a_recording_cut_at_every_byte_of_its_closing_records_still_yields_every_message():
    data, full, marks = _CUT
    last_flush = marks[-1][0]  # then close(): the last chunk, summary, footer, magic
    for offset in range(last_flush - 200, len(data) + 1):
        _check_cut(offset)
    assert len(list(read_recording(io.BytesIO(data[:-1])))) == len(full)
    assert recording_info(io.BytesIO(data[:-1]))["truncated"] is True
    assert recording_info(io.BytesIO(data))["truncated"] is False


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_a_recording_cut_at_random_offsets_reads_up_to_its_last_flush(draw):
    _check_cut(draw.draw(st.integers(min_value=0, max_value=len(_CUT[0]))))


def test_with_an_mcap_that_cannot_close_a_chunk_on_demand_records_are_unchunked_and_still_survive_a_cut(monkeypatch):
    import common.shell.recording as recording

    monkeypatch.setattr(recording, "_WRITER_CAN_CLOSE_CHUNK", False)  # mcap-python < 1.6
    buf = io.BytesIO()
    written = record_run(buf, n=60, flush_interval_s=0.01)
    data = buf.getvalue()
    assert [r.msg for r in read_recording(io.BytesIO(data))] == [m for _, _, m in written]
    previous = 0
    for offset in range(0, len(data), 7):
        got = list(read_recording(io.BytesIO(data[:offset])))
        assert [r.msg for r in got] == [m for _, _, m in written[: len(got)]]
        assert len(got) >= previous  # a longer prefix never yields less
        previous = len(got)


def test_a_deterministic_run_gives_a_byte_identical_file():
    files = []
    for _ in range(2):
        buf = io.BytesIO()
        with Recorder(buf, node="slave", clock="virtual", started="2025-01-01T00:00:00+00:00") as rec:
            for k in range(50):
                rec.write(STATE, k * 1e-3, state_msg(k))
        files.append(buf.getvalue())
    assert files[0] == files[1]


def test_an_empty_or_headless_file_reads_as_an_empty_truncated_recording(tmp_path):
    for content in (b"", b"\x89MC"):
        p = tmp_path / "cut.mcap"
        p.write_bytes(content)
        assert list(read_recording(p)) == []
        info = recording_info(p)
        assert info["truncated"] is True and info["message_count"] == 0


def test_a_file_that_is_not_mcap_is_refused(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("hello, this is not a recording")
    with pytest.raises(ValueError):
        list(read_recording(p))


def test_the_recorder_flushes_each_flush_interval_of_node_time_even_in_virtual_time(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, node="slave", clock="virtual", flush_interval_s=0.5) as rec:
        for k in range(500):  # t = 0 .. 0.499 s: less than one interval
            rec.write(STATE, k * 1e-3, {"k": k})
        assert list(read_recording(path)) == []  # still in the open chunk
        rec.write(STATE, 0.5, {"k": 500})
        assert len(list(read_recording(path))) == 501
        rec.write(STATE, 0.6, {"k": 501})
        rec.flush()
        assert len(list(read_recording(path))) == 502
        assert recording_info(path)["truncated"] is True  # open file: no footer yet
    assert recording_info(path)["truncated"] is False


_CHILD = r"""
import mmap, struct, sys
from common.shell.recording import Recorder
path, progress = sys.argv[1], sys.argv[2]
with open(progress, "r+b") as f:
    shared = mmap.mmap(f.fileno(), 8)
with Recorder(path, node="slave", clock="virtual", flush_interval_s=0.5) as rec:
    k = 0
    while True:
        t = k * 1e-3  # 1 kHz of virtual time, as fast as the CPU goes
        rec.write("teleop/r1/state", t, {"seq": k, "x_s_m": 1e-3 * k, "f_e_N": 0.5, "contact": False,
                                         "theta": [1.0, 2.0, 3.0]})
        if k % 33 == 0:
            rec.write("teleop/r1/params", t, {"seq": k, "theta": [0.1, 0.2]})
        shared[:8] = struct.pack("<d", t)  # the last write that returned
        k += 1
"""


@pytest.mark.slow
@pytest.mark.parametrize("kill_at_s", [1.3, 4.77, 9.05])
def test_a_recorder_killed_with_sigkill_loses_at_most_one_second(tmp_path, kill_at_s):
    path = tmp_path / "killed.mcap"
    progress = tmp_path / "progress"
    progress.write_bytes(struct.pack("<d", -1.0))
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), str(progress)])
    try:
        deadline = time.monotonic() + 60
        while struct.unpack("<d", progress.read_bytes())[0] < kill_at_s:
            assert child.poll() is None, "recording process died by itself"
            assert time.monotonic() < deadline, "recording process too slow"
            time.sleep(0.001)
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(timeout=10) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    last_written_s = struct.unpack("<d", progress.read_bytes())[0]
    records = list(read_recording(path))  # must not raise
    last_read_s = max(r.t_s for r in records if r.topic == STATE)
    assert last_written_s - last_read_s <= 1.0
    assert last_written_s - last_read_s <= 0.5 + 2e-3  # one flush interval, one message
    seqs = [r.msg["seq"] for r in records if r.topic == STATE]
    assert seqs == list(range(len(seqs)))  # nothing lost before the cut
    info = recording_info(path)
    assert info["truncated"] is True and info["metadata"]["teleop"]["node"] == "slave"


# ----------------------------------------------------------------------------
# write failures
# ----------------------------------------------------------------------------


class FillingDisk(io.RawIOBase):
    """A file that accepts capacity bytes, then fails every write with err."""

    def __init__(self, capacity: int, err: int = errno.ENOSPC) -> None:
        self.capacity = capacity
        self.err = err
        self.data = bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        room = self.capacity - len(self.data)
        if room <= 0:
            raise OSError(self.err, os.strerror(self.err))
        chunk = bytes(b[:room])
        self.data += chunk
        return len(chunk)

    def tell(self) -> int:
        return len(self.data)


def _record_until_failed(rec: Recorder, n: int = 20_000) -> int:
    for k in range(n):
        rec.write(STATE, k * 1e-3, state_msg(k))  # must never raise
        if rec.failed:
            return k
    raise AssertionError("the recorder never failed")


def test_a_full_disk_stops_the_recording_without_raising_and_says_so_once(caplog):
    disk = FillingDisk(capacity=6000)
    with caplog.at_level(logging.ERROR, logger="common.shell.recording"):
        rec = Recorder(disk, node="slave", clock="virtual", flush_interval_s=0.05)
        k = _record_until_failed(rec)
        for j in range(100):
            rec.write(STATE, 100.0 + j, state_msg(j))
            rec.write_image(FRAME, 100.0 + j, b"\xff\xd8", "camera")
        rec.flush()
        rec.close()
    assert rec.failed.startswith("disk full: ") and "\n" not in rec.failed
    assert rec.dropped >= 200
    assert len([r for r in caplog.records if r.levelno >= logging.ERROR]) == 1
    got = list(read_recording(io.BytesIO(bytes(disk.data))))  # the part that fitted
    assert 0 < len(got) <= k + 1
    assert [r.msg["seq"] for r in got] == list(range(len(got)))


def test_any_other_write_error_also_stops_the_recording_without_raising():
    disk = FillingDisk(capacity=3000, err=errno.EIO)
    with Recorder(disk, node="slave", clock="virtual", flush_interval_s=0.05) as rec:
        _record_until_failed(rec)
    assert rec.failed.startswith("write error: ")


def test_writes_after_close_are_dropped_not_raised(tmp_path):
    rec = Recorder(tmp_path / "run.mcap", node="slave")
    rec.write(STATE, 0.0, {"a": 1})
    rec.close()
    rec.write(STATE, 1.0, {"a": 2})  # e.g. a Zenoh callback during shutdown
    rec.close()
    assert rec.dropped == 1 and rec.failed is None
    assert len(list(read_recording(tmp_path / "run.mcap"))) == 1


@pytest.fixture
def tiny_tmpfs():
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mount = Path(tempfile.mkdtemp(prefix="teleop-tinyfs-"))
    try:
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=128k", "tmpfs", str(mount)],
                             capture_output=True, text=True, timeout=30)
        why = res.stderr.strip() or f"mount exited {res.returncode}"
    except (OSError, subprocess.SubprocessError) as exc:  # no mount binary, ...
        res, why = None, str(exc)
    if res is None or res.returncode != 0:
        mount.rmdir()
        pytest.skip(f"cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN): {why}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)
        shutil.rmtree(mount, ignore_errors=True)


def test_a_real_full_filesystem_stops_the_recording_without_raising(tiny_tmpfs):
    path = tiny_tmpfs / "run.mcap"
    with Recorder(path, node="slave", clock="virtual", flush_interval_s=0.05) as rec:
        for k in range(5000):
            t = k * 1e-3
            rec.write(STATE, t, state_msg(k))
            rec.write_image(FRAME, t, os.urandom(2000), "camera")
            if rec.failed:
                break
    assert rec.failed is not None and rec.failed.startswith("disk full: ")
    records = list(read_recording(path))
    assert records and recording_info(path)["truncated"] is True


def test_writes_from_several_threads_are_all_recorded(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, node="master", flush_interval_s=0.01) as rec:
        def publish(topic):
            for k in range(2000):
                rec.write(topic, 1.0 + k * 1e-3, {"k": k})
        threads = [threading.Thread(target=publish, args=(f"teleop/r1/t{i}",)) for i in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    info = recording_info(path)
    assert info["topics"] == {f"teleop/r1/t{i}": 2000 for i in range(4)}


# ----------------------------------------------------------------------------
# info and CSV export
# ----------------------------------------------------------------------------


def test_recording_info_counts_messages_per_topic_and_the_time_range(tmp_path):
    path = tmp_path / "run.mcap"
    written = record_run(path, n=200)
    info = recording_info(path)
    assert info["topics"] == {STATE: 200, CMD: 50}
    assert info["message_count"] == len(written)
    assert info["t_start_s"] == 0.0 and info["t_end_s"] == pytest.approx(0.199)
    assert info["truncated"] is False
    # the summary section (complete file) and a full scan (truncated file) agree
    assert _info_from_scan(path) == info


def test_csv_export_gives_one_file_per_topic_loadable_in_one_line_with_numpy(tmp_path):
    path = tmp_path / "run.mcap"
    written = record_run(path, n=50)
    with Recorder(tmp_path / "cam.mcap", node="slave") as rec:
        rec.write_image(FRAME, 0.0, b"\xff\xd8\xff\xd9", "camera")
        rec.write(STATE, 0.0, {"x": 1.0})
    paths = export_csv(path, tmp_path / "csv")
    assert sorted(p.name for p in paths) == ["run__teleop_r1_cmd.csv", "run__teleop_r1_state.csv"]
    state = np.genfromtxt(tmp_path / "csv" / "run__teleop_r1_state.csv", delimiter=",", names=True)
    assert state.dtype.names == ("t", "v", "seq", "echo_seq", "x_s_m", "f_e_N", "contact",
                                 "theta_0", "theta_1", "theta_2", "contact_x_m")  # strings left out
    msgs = [m for topic, _, m in written if topic == STATE]
    np.testing.assert_allclose(state["t"], [t for topic, t, _ in written if topic == STATE])
    np.testing.assert_array_equal(state["x_s_m"], [m["x_s_m"] for m in msgs])
    np.testing.assert_array_equal(state["theta_0"], [m["theta"][0] for m in msgs])
    np.testing.assert_array_equal(state["contact"], [float(m["contact"]) for m in msgs])
    assert np.isnan(state["contact_x_m"]).all()  # null -> empty cell -> nan
    cmd = np.genfromtxt(tmp_path / "csv" / "run__teleop_r1_cmd.csv", delimiter=",", names=True)
    assert cmd.dtype.names == ("t", "seq", "x_m_m", "gains_kp", "gains_kd")
    assert len(cmd) == 13
    # a whole directory: every recording, image topics skipped
    paths = export_csv(tmp_path, tmp_path / "all")
    assert sorted(p.name for p in paths) == ["cam__teleop_r1_state.csv", "run__teleop_r1_cmd.csv",
                                             "run__teleop_r1_state.csv"]


def test_csv_export_of_a_killed_recording_exports_what_was_flushed(tmp_path):
    data, full, _ = _CUT
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: len(data) // 2])
    got = len([r for r in read_recording(path) if r.topic == STATE])
    [state] = [p for p in export_csv(path, tmp_path / "csv") if p.name.endswith("state.csv")]
    assert len(np.genfromtxt(state, delimiter=",", names=True)) == got > 0
