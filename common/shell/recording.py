"""Recording of runs in MCAP, reading them back, and CSV export.

A node records what it publishes and receives: ``Recorder.write(topic, t_s,
msg)`` stores a plain dict as JSON on one MCAP channel per Zenoh key (with a
JSON Schema inferred from the topic's first message), ``write_image`` stores a
camera frame as ``foxglove.CompressedImage``, so a recording opens in Foxglove
as it is.  ``read_recording`` yields the messages back, also from a file cut
short by a crash; ``recording_info`` summarises a file; ``export_csv`` writes
one CSV per topic for numpy, pandas or a spreadsheet.

Time: ``t_s`` is the node's own clock in seconds (monotonic, or virtual time in
lock-step simulation).  It is stored as MCAP log_time = publish_time = t_s in
ns, and the recorder never reads a clock itself, except the wall time written
once as metadata (``teleop`` record: node, started, clock).

Durability: messages are grouped in chunks; a chunk is closed and handed to
the OS (``flush``, no fsync) whenever ``t_s`` has advanced by
``flush_interval_s`` since the last flush, and on ``flush()``.  A process killed
with SIGKILL therefore leaves a file whose complete chunks, i.e. all but the
last ``flush_interval_s`` of data, ``read_recording`` reads back.  A power cut
is another matter (no fsync).

Failure: an ``OSError`` while writing (a full disk, above all) never reaches
the caller's control loop.  The recorder stops, ``failed`` says why in one
line, the reason is logged once, and later writes are counted in ``dropped``.

Threads: ``write``/``write_image``/``flush``/``close`` may be called from
several threads (a control loop and Zenoh callbacks); a lock serialises them.
"""

from __future__ import annotations

import base64
import csv
import datetime as _dt
import errno
import json
import logging
import math
import threading
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

__all__ = [
    "COMPRESSED_IMAGE_SCHEMA",
    "COMPRESSED_IMAGE_SCHEMA_NAME",
    "Record",
    "Recorder",
    "export_csv",
    "infer_json_schema",
    "read_recording",
    "recording_info",
]

log = logging.getLogger(__name__)

COMPRESSED_IMAGE_SCHEMA_NAME = "foxglove.CompressedImage"

# The Foxglove JSON Schema of foxglove.CompressedImage (required fields only;
# see foxglove/schemas, schemas/jsonschema/CompressedImage.json).  In JSON
# encoding ``data`` is a base64 string.
COMPRESSED_IMAGE_SCHEMA: dict[str, Any] = {
    "title": COMPRESSED_IMAGE_SCHEMA_NAME,
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of image",
        },
        "frame_id": {"type": "string", "description": "Frame of reference for the image"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format: jpeg, png, webp, avif"},
    },
    "required": ["timestamp", "frame_id", "data", "format"],
}

METADATA_NAME = "teleop"
_CLOCKS = ("monotonic", "virtual")
_NS_PER_S = 1_000_000_000
_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
# mcap-python gained Writer.flush() (close the open chunk on demand) in 1.6;
# with an older mcap we write unchunked records and flush the file instead.
_WRITER_CAN_CLOSE_CHUNK = callable(getattr(Writer, "flush", None))


# ----------------------------------------------------------------------------
# JSON encoding and schema inference
# ----------------------------------------------------------------------------


def _json_default(obj: Any) -> Any:
    """numpy scalars and arrays (and anything else with ``tolist``/``item``)."""
    tolist = getattr(obj, "tolist", None)
    if tolist is not None:
        return tolist()
    item = getattr(obj, "item", None)
    if item is not None:
        return item()
    raise TypeError(f"{type(obj).__name__} is not JSON-able: {obj!r}")


_ENCODER = json.JSONEncoder(separators=(",", ":"), default=_json_default)


def _finite(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _encode(msg: Mapping[str, Any]) -> bytes:
    """Compact JSON; NaN and ±inf become null (Foxglove's JSON.parse rejects them)."""
    s = _ENCODER.encode(msg)
    if "NaN" in s or "Infinity" in s:  # rare; may also be inside a string, then harmless
        s = _ENCODER.encode(_finite(json.loads(s)))
    return s.encode()


def _schema_of(value: Any, where: str) -> dict[str, Any]:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float) or value is None:
        # None: most often a float not yet known (NaN is stored as null too).
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, dict):
        return {
            "type": "object",
            "properties": {str(k): _schema_of(v, f"{where}.{k}") for k, v in value.items()},
        }
    if isinstance(value, list):
        if value and isinstance(value[0], list):
            log.warning("%s is a list of lists: Foxglove cannot display nested arrays", where)
        return {"type": "array", "items": _schema_of(value[0], f"{where}[0]") if value else {"type": "number"}}
    return {}


def infer_json_schema(msg: Mapping[str, Any], title: str = "") -> dict[str, Any]:
    """JSON Schema of a message, restricted to the types Foxglove understands.

    bool -> boolean, int -> integer, float or None -> number, str -> string,
    dict -> object, list -> array of the first element's type (number if empty).
    """
    schema = _schema_of(json.loads(_encode(msg)), title or "message")
    if title:
        schema = {"title": title, **schema}
    return schema


# ----------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------


def _failure_line(exc: OSError, where: str) -> str:
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"disk full: {where}: {reason} (recording stopped)"
    return f"write error: {where}: {reason} (recording stopped)"


class Recorder:
    """Records one node's messages into an MCAP file.

    ``with Recorder("runs/slave.mcap", node="slave", clock="monotonic") as rec:
    rec.write("teleop/r1/state", t_s, {"x_s_m": 0.1, ...})``

    :param path: file to create (overwritten), or a binary stream to write to
        (it is flushed, not closed).
    :param node: node name, stored in the ``teleop`` metadata record.
    :param clock: what ``t_s`` counts: ``"monotonic"`` or ``"virtual"``.
    :param flush_interval_s: close the open chunk and hand it to the OS when
        ``t_s`` has advanced this much since the last flush; bounds what a
        SIGKILL loses.
    :param compression: chunk compression, ``"zstd"`` (default), ``"lz4"`` or
        ``"none"``.
    :param metadata: further string pairs for the ``teleop`` metadata record
        (robot, scenario, version ...).
    :param started: the ``started`` metadata (ISO 8601); default: wall time
        now, UTC.  Give it for byte-identical files from a deterministic run.
    :param chunk_size: a chunk is also closed when it grows past this many
        (uncompressed) bytes.  Closing a chunk is the one slow step of a write
        (message index, compression: ~0.3 ms per 64 KiB in pure Python), so
        small chunks keep that pause short whatever the message rate, for ~5 %
        more file than 4 MiB chunks.
    """

    def __init__(
        self,
        path: str | Path | IO[bytes],
        node: str,
        *,
        clock: str = "monotonic",
        flush_interval_s: float = 0.5,
        compression: str = "zstd",
        metadata: Mapping[str, str] | None = None,
        chunk_size: int = 64 * 1024,
        started: str | None = None,
    ) -> None:
        if clock not in _CLOCKS:
            raise ValueError(f"clock must be one of {_CLOCKS}, got {clock!r}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if compression not in _COMPRESSIONS:
            raise ValueError(f"compression must be one of {tuple(_COMPRESSIONS)}, got {compression!r}")
        self.node = node
        self.clock = clock
        self.flush_interval_s = float(flush_interval_s)
        self.failed: str | None = None
        """None while recording works; else one line saying why it stopped."""
        self.dropped = 0
        """Messages not recorded because the recorder had failed or was closed."""
        self.message_count = 0
        self._lock = threading.Lock()
        self._closed = False
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._last_flush_t_s: float | None = None

        if isinstance(path, (str, Path)):
            self.path: Path | None = Path(path)
            self._where = str(self.path)
            self._stream: IO[bytes] = open(self.path, "wb")  # errors here are configuration errors: raise
            self._owns_stream = True
        else:
            self.path = None
            self._where = getattr(path, "name", None) or type(path).__name__
            self._stream = path
            self._owns_stream = False

        self._chunked = _WRITER_CAN_CLOSE_CHUNK
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_size,
            compression=_COMPRESSIONS[compression],
            use_chunking=self._chunked,
        )
        if started is None:
            started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")
        meta = {"node": node, "started": started, "clock": clock,
                "flush_interval_s": repr(self.flush_interval_s)}
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self.started = started
        with self._lock:
            try:
                self._writer.start(profile="", library="teleop-vpm common.shell.recording")
                self._writer.add_metadata(METADATA_NAME, meta)
                self._stream.flush()  # a file killed right away still has a valid head
            except OSError as exc:
                self._fail(exc)

    # -- lifetime ------------------------------------------------------------

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Writes the summary and footer and closes the file; never raises OSError."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.failed is None:
                try:
                    self._writer.finish()
                    self._stream.flush()
                except OSError as exc:
                    self._fail(exc)
            if self._owns_stream:
                try:
                    self._stream.close()
                except OSError as exc:  # the buffered tail of a failed write
                    if self.failed is None:
                        self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        # caller holds the lock
        if self.failed is None:
            self.failed = _failure_line(exc, self._where)
            log.error("recorder %s: %s", self.node, self.failed)

    # -- channels ------------------------------------------------------------

    def add_channel(self, topic: str, schema: Mapping[str, Any], schema_name: str | None = None) -> int:
        """Declares ``topic`` with an explicit JSON Schema; returns the channel id."""
        with self._lock:
            return self._add_channel_locked(topic, schema, schema_name)

    def _add_channel_locked(self, topic: str, schema: Mapping[str, Any], schema_name: str | None) -> int:
        if topic in self._channels:
            raise ValueError(f"channel {topic!r} already exists")
        name = schema_name or str(schema.get("title") or topic)
        if self.failed is not None or self._closed:
            self._channels[topic] = 0  # never written
            return 0
        try:
            schema_id = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            channel_id = self._writer.register_channel(topic, "json", schema_id, {"node": self.node})
        except OSError as exc:
            self._fail(exc)
            channel_id = 0
        self._channels[topic] = channel_id
        self._sequence[channel_id] = 0
        return channel_id

    # -- writing -------------------------------------------------------------

    def write(self, topic: str, t_s: float, msg: Mapping[str, Any]) -> None:
        """Records ``msg`` (a dict of JSON-able values) on ``topic`` at node time ``t_s``.

        Never raises OSError (see ``failed``).  A value that is not JSON-able
        raises TypeError and a negative ``t_s`` ValueError: caller bugs.
        """
        if self.failed is not None or self._closed:
            self.dropped += 1
            return
        data = _encode(msg)
        self._add(topic, t_s, data, None)

    def write_image(
        self,
        topic: str,
        t_s: float,
        jpeg: bytes,
        frame_id: str,
        extra: Mapping[str, Any] | None = None,
        *,
        format: str = "jpeg",
    ) -> None:
        """Records a compressed camera frame as ``foxglove.CompressedImage`` (JSON)."""
        if self.failed is not None or self._closed:
            self.dropped += 1
            return
        t_ns = _to_ns(t_s)
        msg: dict[str, Any] = dict(extra) if extra else {}
        msg.pop("data", None)
        msg["timestamp"] = {"sec": t_ns // _NS_PER_S, "nsec": t_ns % _NS_PER_S}
        msg["frame_id"] = frame_id
        msg["format"] = format
        # the image's base64 text is JSON as it is (A-Z a-z 0-9 + / =: nothing to escape), so it is put in after
        # the rest is encoded: run through the encoder, 60 kB of it took 0.36 ms holding the GIL (the master's
        # vision thread, beside its 1 kHz loop), and _encode's NaN check found "NaN" in about one frame in three
        # of random-looking text and encoded the whole message a second time
        head = _encode(msg)
        data = b"".join((head[:-1], b',"data":"', base64.b64encode(jpeg), b'"}'))
        self._add(topic, t_s, data, extra or {})

    def _add(self, topic: str, t_s: float, data: bytes, image_extra: Mapping[str, Any] | None) -> None:
        # image_extra is None for a plain message, the extra fields for an image
        t_ns = _to_ns(t_s)
        with self._lock:
            if self.failed is not None or self._closed:
                self.dropped += 1
                return
            channel_id = self._channels.get(topic)
            if channel_id is None:
                if image_extra is None:
                    schema = infer_json_schema(json.loads(data), title=topic)
                    channel_id = self._add_channel_locked(topic, schema, topic)
                else:
                    schema = dict(COMPRESSED_IMAGE_SCHEMA)
                    extra_props = infer_json_schema(image_extra)["properties"]
                    schema["properties"] = {**extra_props, **COMPRESSED_IMAGE_SCHEMA["properties"]}
                    channel_id = self._add_channel_locked(topic, schema, COMPRESSED_IMAGE_SCHEMA_NAME)
                if self.failed is not None:
                    self.dropped += 1
                    return
            seq = self._sequence[channel_id]
            self._sequence[channel_id] = seq + 1
            try:
                self._writer.add_message(channel_id, t_ns, data, t_ns, seq & 0xFFFFFFFF)
                self.message_count += 1
                last = self._last_flush_t_s
                if last is None or t_s < last:  # first message, or the clock restarted
                    self._last_flush_t_s = t_s
                elif t_s - last >= self.flush_interval_s:
                    self._flush_locked()
                    self._last_flush_t_s = t_s
            except OSError as exc:
                self._fail(exc)

    def flush(self) -> None:
        """Closes the open chunk and hands everything written so far to the OS (no fsync)."""
        with self._lock:
            if self.failed is not None or self._closed:
                return
            try:
                self._flush_locked()
            except OSError as exc:
                self._fail(exc)

    def _flush_locked(self) -> None:
        if self._chunked:
            self._writer.flush()  # finishes the chunk, writes it, flushes the stream
        else:
            self._stream.flush()


def _to_ns(t_s: float) -> int:
    t_ns = round(t_s * 1e9)
    if t_ns < 0:
        raise ValueError(f"t_s must be >= 0, got {t_s!r}")
    return t_ns


# ----------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Record:
    """One recorded message: Zenoh key, node time in s, decoded dict.

    For ``foxglove.CompressedImage`` channels ``msg["data"]`` holds the image
    bytes (base64-decoded); ``jpeg`` gives them directly.
    """

    topic: str
    t_s: float
    msg: dict[str, Any]
    schema: str = ""
    log_time_ns: int = field(default=0, repr=False)

    @property
    def is_image(self) -> bool:
        return self.schema == COMPRESSED_IMAGE_SCHEMA_NAME

    @property
    def jpeg(self) -> bytes | None:
        return self.msg.get("data") if self.is_image else None


class _Truncated(McapError):
    """The file ends inside a record."""


class _StrictStream:
    """Turns every short read into ``_Truncated``, so that a record cut by a
    crash is never half-parsed (mcap's reader would hand out a short Message)."""

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw

    def read(self, n: int = -1) -> bytes:
        data = self._raw.read(n)
        if n is not None and n >= 0 and len(data) < n:
            raise _Truncated()
        return data


@dataclass
class _Scan:
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = True
    error: str | None = None


def _open(source: str | Path | IO[bytes]) -> tuple[IO[bytes], bool]:
    if isinstance(source, (str, Path)):
        return open(source, "rb"), True
    return source, False


def _scan_messages(source: str | Path | IO[bytes], scan: _Scan) -> Iterator[tuple[Channel, Message]]:
    """Yields (channel, message) of every complete record, in file order.

    Stops quietly at the end of the valid part: ``scan.truncated`` is False
    only when the footer and the closing magic were read."""
    stream, owned = _open(source)
    try:
        head = stream.read(8)
        if len(head) < 8:
            if not _MAGIC.startswith(head):
                raise ValueError(f"not an MCAP file: {source!r}")
            return  # killed before the first flush: empty and truncated
        if head != _MAGIC:
            raise ValueError(f"not an MCAP file: {source!r}")
        reader = StreamReader(_StrictStream(stream), skip_magic=True, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    channel = scan.channels.get(record.channel_id)
                    if channel is not None:
                        yield channel, record
                elif isinstance(record, Channel):
                    scan.channels[record.id] = record
                elif isinstance(record, Schema):
                    scan.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    scan.metadata[record.name] = dict(record.metadata)
            # the loop ends after the footer and the closing magic
            scan.truncated = False
        except _Truncated:
            pass
        except Exception as exc:  # CRC mismatch, zstd or struct errors: a damaged tail (power cut)
            scan.error = f"{type(exc).__name__}: {exc}"
    finally:
        if owned:
            stream.close()


_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])


def _schema_name(scan: _Scan, channel: Channel) -> str:
    schema = scan.schemas.get(channel.schema_id)
    return schema.name if schema is not None else ""


def read_recording(source: str | Path | IO[bytes], topics: Iterable[str] | None = None) -> Iterator[Record]:
    """Yields the recorded messages in file order (chronological per node).

    Works on a complete file and on one cut anywhere (SIGKILL, full disk): it
    yields every message of the complete chunks and stops without raising.
    ``topics`` restricts the output to those keys.
    """
    wanted = set(topics) if topics is not None else None
    scan = _Scan()
    for channel, message in _scan_messages(source, scan):
        if wanted is not None and channel.topic not in wanted:
            continue
        if channel.message_encoding != "json":
            continue
        msg = json.loads(message.data)
        schema = _schema_name(scan, channel)
        if schema == COMPRESSED_IMAGE_SCHEMA_NAME and isinstance(msg.get("data"), str):
            msg["data"] = base64.b64decode(msg["data"])
        yield Record(channel.topic, message.log_time / 1e9, msg, schema, message.log_time)


def _info_from_summary(source: str | Path | IO[bytes]) -> dict[str, Any] | None:
    stream, owned = _open(source)
    try:
        reader = SeekingReader(stream)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        stats = summary.statistics
        counts = stats.channel_message_counts
        topics: dict[str, int] = {}
        schemas: dict[str, str] = {}
        for cid, channel in summary.channels.items():
            topics[channel.topic] = topics.get(channel.topic, 0) + counts.get(cid, 0)
            schema = summary.schemas.get(channel.schema_id)
            schemas[channel.topic] = schema.name if schema else ""
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        n = stats.message_count
        return {
            "topics": topics,
            "schemas": schemas,
            "message_count": n,
            "t_start_s": stats.message_start_time / 1e9 if n else None,
            "t_end_s": stats.message_end_time / 1e9 if n else None,
            "metadata": metadata,
            "truncated": False,
        }
    except Exception:  # no footer, or a damaged summary: scan instead
        return None
    finally:
        if owned:
            stream.close()


def _info_from_scan(source: str | Path | IO[bytes]) -> dict[str, Any]:
    scan = _Scan()
    topics: dict[str, int] = {}
    t_min: int | None = None
    t_max: int | None = None
    n = 0
    for channel, message in _scan_messages(source, scan):
        topics[channel.topic] = topics.get(channel.topic, 0) + 1
        t = message.log_time
        t_min = t if t_min is None or t < t_min else t_min
        t_max = t if t_max is None or t > t_max else t_max
        n += 1
    for channel in scan.channels.values():
        topics.setdefault(channel.topic, 0)
    info = {
        "topics": topics,
        "schemas": {c.topic: _schema_name(scan, c) for c in scan.channels.values()},
        "message_count": n,
        "t_start_s": t_min / 1e9 if t_min is not None else None,
        "t_end_s": t_max / 1e9 if t_max is not None else None,
        "metadata": scan.metadata,
        "truncated": scan.truncated,
    }
    if scan.error:
        info["error"] = scan.error
    return info


def recording_info(source: str | Path | IO[bytes]) -> dict[str, Any]:
    """Summary of a recording.

    Keys: ``topics`` {topic: message count}, ``schemas`` {topic: schema name},
    ``message_count``, ``t_start_s``/``t_end_s`` (node time, None if empty),
    ``metadata`` {record name: {key: value}} (the recorder's is ``teleop``),
    ``truncated`` (no footer: the writer did not close the file), and
    ``error`` when the readable part ends in a damaged record.  A complete
    file is answered from its summary section without reading the data.
    """
    info = _info_from_summary(source)
    if info is None:
        if not isinstance(source, (str, Path)):
            source.seek(0)
        info = _info_from_scan(source)
    return info


# ----------------------------------------------------------------------------
# CSV export
# ----------------------------------------------------------------------------


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, bool):
        out[prefix] = 1 if value else 0
    elif isinstance(value, (int, float)) or value is None:
        out[prefix] = value
    elif isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}_{k}" if prefix else str(k), v, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _flatten(f"{prefix}_{i}", v, out)
    # strings (and bytes) are not numbers: left out of the CSV


def _flat_row(msg: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    _flatten("", msg, out)
    if "t" in out:  # the time column owns the name
        out["t_field"] = out.pop("t")
    return out


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def _t_cell(t_ns: int) -> str:
    return f"{t_ns // _NS_PER_S}.{t_ns % _NS_PER_S:09d}"


def _safe_topic(topic: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in topic.strip("/")) or "root"


def _export_one(path: Path, out_dir: Path) -> list[Path]:
    columns: dict[str, dict[str, None]] = {}  # topic -> ordered column set
    for rec in read_recording(path):
        if rec.is_image:
            continue
        cols = columns.setdefault(rec.topic, {})
        for name in _flat_row(rec.msg):
            cols.setdefault(name, None)
    written: list[Path] = []
    files: dict[str, tuple[IO[str], Any, list[str]]] = {}
    try:
        for topic, cols in columns.items():
            p = out_dir / f"{path.stem}__{_safe_topic(topic)}.csv"
            f = open(p, "w", newline="")
            w = csv.writer(f)
            names = list(cols)
            w.writerow(["t", *names])
            files[topic] = (f, w, names)
            written.append(p)
        for rec in read_recording(path):
            entry = files.get(rec.topic)
            if entry is None:
                continue
            _, w, names = entry
            row = _flat_row(rec.msg)
            w.writerow([_t_cell(rec.log_time_ns), *(_cell(row.get(n)) for n in names)])
    finally:
        for f, _, _ in files.values():
            f.close()
    return written


def export_csv(path_or_dir: str | Path, out_dir: str | Path) -> list[Path]:
    """Writes one CSV per non-image topic: ``<out_dir>/<stem>__<topic>.csv``.

    Columns: ``t`` (node time, s) then the message's numeric fields flattened
    (nested dicts ``a_b``, lists ``name_0, name_1 ...``; bools as 0/1; null,
    NaN and absent values as empty cells; strings left out).  One header row;
    ``numpy.genfromtxt(p, delimiter=",", names=True)`` or ``pandas.read_csv``
    loads it.  Given a directory, exports every ``*.mcap`` in it.
    """
    src = Path(path_or_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sources = sorted(src.glob("*.mcap")) if src.is_dir() else [src]
    written: list[Path] = []
    for p in sources:
        written.extend(_export_one(p, out))
    return written
