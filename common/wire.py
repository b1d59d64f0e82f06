"""Wire schema: key expressions, message kinds, validation, encode/decode.

Plain code with no clock, no socket and no thread: the deterministic simulator
and the networked nodes call exactly the same functions. ``docs/protocol.md``
is the human-readable contract a third-party client codes against; this module
is its executable form and the two must agree.

Every message is a msgpack map with an envelope ``v`` (schema version),
``kind``, ``seq`` (per sender, per key) and ``t`` (sender's monotonic clock, s;
clocks of different hosts are never compared). :func:`decode` checks the size
*before* unpacking, unpacks with tight limits, then validates every field
(type, finiteness, range). Extra fields are ignored and stripped from the
result, so a newer sender may add optional fields without breaking receivers.

Typical use::

    payload = wire.encode("cmd", seq=k, t=now_s, x_m=x, xd_m=xd)
    try:
        msg = wire.decode(payload, "state")
    except wire.WireError as err:
        line = rejects.record(key, err, now_s)   # rate-limited log line or None
"""

from __future__ import annotations

import re
from typing import Any, Callable, NamedTuple

import msgpack

from common.control import LIMIT_FORCE, LIMIT_POSITION, LIMIT_VELOCITY

__all__ = [
    "SCHEMA_VERSION",
    "KINDS",
    "CHANNELS",
    "LIVELINESS_ROLES",
    "FAULTS",
    "MAX_PAYLOAD_BYTES",
    "MAX_JPEG_BYTES",
    "MAX_MODEL_TERMS",
    "MAX_PARAMS",
    "MAX_TERM_LEN",
    "MAX_REASON_LEN",
    "MAX_IMAGE_SIDE",
    "SEQ_MAX",
    "WATCHDOG_STATES",
    "LIMIT_POSITION",
    "LIMIT_VELOCITY",
    "LIMIT_FORCE",
    "WireError",
    "encode",
    "decode",
    "key",
    "alive_key",
    "parse_key",
    "is_valid_robot_id",
    "check_robot_id",
    "RejectCounter",
]

SCHEMA_VERSION = 1

# --------------------------------------------------------------------------
# Key expressions
# --------------------------------------------------------------------------

KEY_PREFIX = "teleop"
CHANNELS = ("cmd", "state", "params", "frame", "model")
LIVELINESS_ROLES = ("master", "slave")
_ALIVE_CHANNELS = tuple(f"alive/{r}" for r in LIVELINESS_ROLES)
_ROBOT_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")


def is_valid_robot_id(robot: object) -> bool:
    """True for a str of 1..64 characters from ``[A-Za-z0-9_-]``."""
    return type(robot) is str and _ROBOT_RE.fullmatch(robot) is not None


def check_robot_id(robot: object) -> str:
    """Return ``robot`` or raise ``ValueError`` naming what is wrong."""
    if not is_valid_robot_id(robot):
        raise ValueError(f"robot id {robot!r} must be 1..64 characters of [A-Za-z0-9_-]")
    return robot  # type: ignore[return-value]


def key(robot: str, channel: str) -> str:
    """``key("r1", "state") -> "teleop/r1/state"``.

    ``channel`` is one of :data:`CHANNELS` or ``"alive/master"`` /
    ``"alive/slave"`` (the liveliness tokens).
    """
    check_robot_id(robot)
    if channel not in CHANNELS and channel not in _ALIVE_CHANNELS:
        raise ValueError(f"channel {channel!r} must be one of {CHANNELS + _ALIVE_CHANNELS}")
    return f"{KEY_PREFIX}/{robot}/{channel}"


def alive_key(robot: str, role: str) -> str:
    """Liveliness token key: ``alive_key("r1", "slave") -> "teleop/r1/alive/slave"``."""
    if role not in LIVELINESS_ROLES:
        raise ValueError(f"role {role!r} must be one of {LIVELINESS_ROLES}")
    return key(robot, f"alive/{role}")


def parse_key(key_expr: str) -> tuple[str, str]:
    """``"teleop/r1/state" -> ("r1", "state")``; ``ValueError`` if not ours."""
    parts = str(key_expr).split("/")
    if len(parts) == 3:
        prefix, robot, channel = parts
        ok = channel in CHANNELS
    elif len(parts) == 4:
        prefix, robot, channel = parts[0], parts[1], f"{parts[2]}/{parts[3]}"
        ok = channel in _ALIVE_CHANNELS
    else:
        ok = False
    if not ok or prefix != KEY_PREFIX or not is_valid_robot_id(robot):
        raise ValueError(f"{key_expr!r} is not a teleop key expression")
    return robot, channel


# --------------------------------------------------------------------------
# Faults
# --------------------------------------------------------------------------

OVERSIZE = "oversize"  # payload larger than the kind's limit (checked before unpacking)
UNDECODABLE = "undecodable"  # not msgpack, truncated, trailing bytes, over unpack limits
NOT_A_MAP = "not_a_map"  # top-level object is not a map
MISSING_FIELD = "missing_field"
WRONG_TYPE = "wrong_type"
NONFINITE = "nonfinite"  # nan or +-inf where a float is required
OUT_OF_RANGE = "out_of_range"  # right type, value outside the documented range
NEWER_VERSION = "newer_version"  # v > SCHEMA_VERSION: drop, do not guess
WRONG_KIND = "wrong_kind"  # kind differs from what this key carries
UNKNOWN_FIELD = "unknown_field"  # encode only (typo guard); decode ignores extra fields

FAULTS = (
    OVERSIZE,
    UNDECODABLE,
    NOT_A_MAP,
    MISSING_FIELD,
    WRONG_TYPE,
    NONFINITE,
    OUT_OF_RANGE,
    NEWER_VERSION,
    WRONG_KIND,
    UNKNOWN_FIELD,
)


class WireError(ValueError):
    """A rejected message: ``fault`` is a short code from :data:`FAULTS`,
    ``detail`` one line naming what is wrong (``"state.f_s is nan"``)."""

    def __init__(self, fault: str, detail: str):
        super().__init__(fault, detail)
        self.fault = fault
        self.detail = detail

    def __str__(self) -> str:
        return f"{self.fault}: {self.detail}"


# --------------------------------------------------------------------------
# Limits
# --------------------------------------------------------------------------

MAX_JPEG_BYTES = 2 * 1024 * 1024
MAX_MODEL_TERMS = 16  # term specs in a model message
MAX_PARAMS = 32  # entries of params.theta / params.stderr (a term may own two, e.g. hunt_crossley)
MAX_TERM_LEN = 64  # characters per term spec / parameter name
MAX_REASON_LEN = 200  # characters
MAX_IMAGE_SIDE = 8192  # pixels
SEQ_MAX = 2**63 - 1  # int64 so that every client language can hold it
_U32_MAX = 2**32 - 1

# Whole-payload limits, checked before unpacking. About 10x the largest valid
# message of each kind, leaving room for fields added by later minor revisions.
MAX_PAYLOAD_BYTES = {
    "cmd": 1024,
    "state": 4096,
    "params": 16384,
    "model": 8192,
    "frame": MAX_JPEG_BYTES + 64 * 1024,
}
KINDS = tuple(MAX_PAYLOAD_BYTES)

# Containers (arrays and maps) one message may hold: the richest valid message (params) has one map and four
# arrays. Without a count, 2 MiB of nested empty arrays (each one byte) unpacked into two million lists in one
# call holding the interpreter lock: 1.4 s of the master's loop with the vision worker in a thread (issue 13, 9).
MAX_CONTAINERS = 64
_COUNT_CONTAINERS_ABOVE = 4096  # bytes: a smaller payload holds at most this many (0.3 ms); not worth 3 us a call

# Unpack limits. The payload size already bounds strings and binaries, but an
# array or map header makes the unpacker pre-allocate its claimed length, and
# containers nest up to the unpacker's stack depth: without a tight
# max_array_len a 2 MiB frame of nested 5-byte headers could ask for
# gigabytes. No field needs more than MAX_PARAMS entries.
_MAX_CONTAINER_LEN = 256

WATCHDOG_STATES = ("idle", "ok", "hold")
# state.limits bits: the servo law's own (common.control, one definition): 1 position clamped, 2 velocity clamped,
# 4 motor force (torque) saturated

_FMAX = 1.7976931348623157e308  # lo <= x <= hi with |lo|,|hi| <= _FMAX also rejects nan and inf


# --------------------------------------------------------------------------
# Field checks
# --------------------------------------------------------------------------


def _tname(x: object) -> str:
    return "nil" if x is None else type(x).__name__


def _float_fault(where: str, x: float, lo: float, hi: float) -> WireError:
    """The fault for a float that failed ``lo <= x <= hi``."""
    if x != x:
        return WireError(NONFINITE, f"{where} is nan")
    if x in (float("inf"), float("-inf")):
        return WireError(NONFINITE, f"{where} is {x}")
    if lo == 0.0 and hi == _FMAX:
        return WireError(OUT_OF_RANGE, f"{where}={x!r} must be >= 0")
    return WireError(OUT_OF_RANGE, f"{where}={x!r} outside [{lo!r}, {hi!r}]")


def _as_float(where: str, x: object) -> float:
    """Slow path for a float field whose value is not exactly a float.

    An integer is accepted (some msgpack encoders, e.g. JavaScript's, write
    integral numbers as ints) and converted; bool never is.
    """
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise WireError(WRONG_TYPE, f"{where} must be float, got {_tname(x)}")
    try:
        return float(x)
    except OverflowError:
        raise WireError(OUT_OF_RANGE, f"{where} integer is too large for float64") from None


def _check_float(where: str, x: object, lo: float = -_FMAX, hi: float = _FMAX) -> float:
    if type(x) is not float:
        x = _as_float(where, x)
    if not lo <= x <= hi:  # type: ignore[operator]
        raise _float_fault(where, x, lo, hi)  # type: ignore[arg-type]
    return x  # type: ignore[return-value]


def _check_str(where: str, x: object, max_len: int, min_len: int = 0) -> str:
    if type(x) is not str:
        raise WireError(WRONG_TYPE, f"{where} must be str, got {_tname(x)}")
    if not min_len <= len(x) <= max_len:
        raise WireError(OUT_OF_RANGE, f"{where} has {len(x)} characters, allowed {min_len}..{max_len}")
    return x


def _check_list(where: str, x: object, max_len: int) -> list:
    if type(x) is not list:
        raise WireError(WRONG_TYPE, f"{where} must be a list, got {_tname(x)}")
    if len(x) > max_len:
        raise WireError(OUT_OF_RANGE, f"{where} has {len(x)} entries, at most {max_len}")
    return x


def _check_names(where: str, x: object, max_len: int) -> list:
    names = _check_list(where, x, max_len)
    for s in names:
        if type(s) is not str or not 1 <= len(s) <= MAX_TERM_LEN:
            _check_str(f"{where}[{names.index(s)}]", s, MAX_TERM_LEN, 1)
    return names


def _check_float_list(where: str, x: object, n: int, what_n: str, stderr: bool = False) -> list:
    """Check a list of floats; returns it, or a converted copy if some entry
    was an int (the caller's list is never modified)."""
    vals = _check_list(where, x, MAX_PARAMS)
    if len(vals) != n:
        raise WireError(OUT_OF_RANGE, f"{where} has {len(vals)} entries, {what_n} has {n}")
    copied = False
    for i, e in enumerate(vals):
        if type(e) is not float or not -_FMAX <= e <= _FMAX:
            e = _check_float(f"{where}[{i}]", e)
            if not copied:
                vals, copied = list(vals), True
            vals[i] = e
        if stderr and e < 0.0 and e != -1.0:
            raise WireError(OUT_OF_RANGE, f"{where}[{i}]={e!r} must be >= 0, or -1 for unknown")
    return vals


def _get(obj: dict, kind: str, name: str) -> Any:
    try:
        return obj[name]
    except KeyError:
        raise WireError(MISSING_FIELD, f"{kind}.{name} is missing") from None


def _extra_state(obj: dict) -> None:
    x = _get(obj, "state", "contact_position_m")
    if x is not None and (type(x) is not float or not -_FMAX <= x <= _FMAX):
        obj["contact_position_m"] = _check_float("state.contact_position_m", x)
    w = _get(obj, "state", "watchdog")
    if w not in WATCHDOG_STATES or type(w) is not str:
        if type(w) is not str:
            raise WireError(WRONG_TYPE, f"state.watchdog must be str, got {_tname(w)}")
        raise WireError(OUT_OF_RANGE, f"state.watchdog={w[:20]!r} must be one of {WATCHDOG_STATES}")


def _extra_params(obj: dict) -> None:
    # terms are term specs, as in a model message; theta and stderr hold one
    # entry per *parameter* (a term may own more than one, e.g. hunt_crossley:
    # hc_k, hc_lambda), so len(terms) <= len(theta) == len(stderr). The exact
    # count needs the term library and is the receiver's check.
    terms = _check_names("params.terms", _get(obj, "params", "terms"), MAX_MODEL_TERMS)
    theta = _get(obj, "params", "theta")
    n = len(theta) if type(theta) is list else -1
    if len(terms) <= n <= MAX_PARAMS:
        obj["theta"] = _check_float_list("params.theta", theta, n, "params.theta")
    else:
        _check_list("params.theta", theta, MAX_PARAMS)
        raise WireError(OUT_OF_RANGE, f"params.theta has {n} entries, fewer than the {len(terms)} terms")
    obj["stderr"] = _check_float_list("params.stderr", _get(obj, "params", "stderr"), n, "params.theta", stderr=True)
    _check_str("params.reason", _get(obj, "params", "reason"), MAX_REASON_LEN)
    ident = obj.get("identified")
    if ident is not None:
        _check_list("params.identified", ident, MAX_PARAMS)
        if len(ident) != n or any(type(b) is not bool for b in ident):
            raise WireError(WRONG_TYPE if any(type(b) is not bool for b in ident) else OUT_OF_RANGE,
                            f"params.identified must be {n} booleans, one per theta entry")


def _extra_model(obj: dict) -> None:
    _check_names("model.terms", _get(obj, "model", "terms"), MAX_MODEL_TERMS)


def _extra_frame(obj: dict) -> None:
    jpeg = _get(obj, "frame", "jpeg")
    if type(jpeg) is not bytes:
        raise WireError(WRONG_TYPE, f"frame.jpeg must be bin (bytes), got {_tname(jpeg)}")
    if not 1 <= len(jpeg) <= MAX_JPEG_BYTES:
        raise WireError(OUT_OF_RANGE, f"frame.jpeg has {len(jpeg)} bytes, allowed 1..{MAX_JPEG_BYTES}")
    px = obj.get("px_per_m")
    if px is not None:
        px = obj["px_per_m"] = _check_float("frame.px_per_m", px)
        if not px > 0.0:
            raise WireError(OUT_OF_RANGE, f"frame.px_per_m={px!r} must be > 0")


class _Schema(NamedTuple):
    kind: str
    ints: tuple[tuple[str, int, int], ...]  # (name, lo, hi), exact int, bool refused
    floats: tuple[tuple[str, float, float], ...]  # (name, lo, hi), finite
    bools: tuple[str, ...]
    extra: Callable[[dict], None] | None  # lists, strings, enums, optional fields
    optional: tuple[str, ...]  # may be absent or nil; decode fills None
    names: frozenset  # every field this version knows, envelope included
    max_bytes: int


_ANY = (-_FMAX, _FMAX)
_NONNEG = (0.0, _FMAX)


def _schema(kind, ints=(), floats=(), bools=(), others=(), optional=(), extra=None) -> _Schema:
    ints = (("seq", 0, SEQ_MAX),) + tuple(ints)
    floats = (("t",) + _ANY,) + tuple(floats)
    names = frozenset(
        ["v", "kind"] + [f[0] for f in ints] + [f[0] for f in floats] + list(bools) + list(others) + list(optional)
    )
    max_bytes = MAX_PAYLOAD_BYTES[kind]
    return _Schema(kind, ints, floats, tuple(bools), extra, tuple(optional), names, max_bytes)


_SCHEMAS: dict[str, _Schema] = {
    "cmd": _schema("cmd", floats=[("x_m",) + _ANY, ("xd_m",) + _ANY]),
    "state": _schema(
        "state",
        ints=[("cmd_seq", -1, SEQ_MAX), ("limits", 0, _U32_MAX)],
        floats=[
            ("x_s",) + _ANY,
            ("xd_s",) + _ANY,
            ("f_s",) + _ANY,
            ("motor_N",) + _ANY,
            ("cmd_age_s",) + _NONNEG,
        ],
        bools=["in_contact"],
        others=["contact_position_m", "watchdog"],
        extra=_extra_state,
    ),
    "params": _schema(
        "params",
        ints=[("model_id", 0, SEQ_MAX), ("n_samples", 0, SEQ_MAX), ("window", 1, SEQ_MAX)],
        floats=[("cond",) + _NONNEG],
        bools=["valid"],
        others=["terms", "theta", "stderr", "reason"],
        optional=["identified"],
        extra=_extra_params,
    ),
    "model": _schema("model", ints=[("model_id", 0, SEQ_MAX)], others=["terms"], extra=_extra_model),
    "frame": _schema(
        "frame",
        ints=[("width", 1, MAX_IMAGE_SIDE), ("height", 1, MAX_IMAGE_SIDE), ("quality", 1, 100)],
        floats=[("capture_t",) + _ANY, ("x_s",) + _ANY, ("f_s",) + _ANY],
        others=["jpeg"],
        optional=["px_per_m"],
        extra=_extra_frame,
    ),
}
assert tuple(_SCHEMAS) == KINDS


def _schema_for(kind: object) -> _Schema:
    sch = _SCHEMAS.get(kind) if type(kind) is str else None  # type: ignore[arg-type]
    if sch is None:
        # A programming error, not a bad message: deliberately not a WireError.
        raise ValueError(f"unknown message kind {kind!r}; known: {KINDS}")
    return sch


def _validate(obj: dict, sch: _Schema) -> None:
    """Check every field of ``obj`` (a dict) in place; ints given for floats
    are converted to float. Raises WireError on the first fault found."""
    kind = sch.kind
    for name, lo, hi in sch.ints:
        try:
            x = obj[name]
        except KeyError:
            raise WireError(MISSING_FIELD, f"{kind}.{name} is missing") from None
        if type(x) is not int:
            raise WireError(WRONG_TYPE, f"{kind}.{name} must be int, got {_tname(x)}")
        if not lo <= x <= hi:
            raise WireError(OUT_OF_RANGE, f"{kind}.{name}={x} outside {lo}..{hi}")
    for name, lo, hi in sch.floats:
        try:
            x = obj[name]
        except KeyError:
            raise WireError(MISSING_FIELD, f"{kind}.{name} is missing") from None
        if type(x) is not float or not lo <= x <= hi:
            obj[name] = _check_float(f"{kind}.{name}", x, lo, hi)
    for name in sch.bools:
        try:
            x = obj[name]
        except KeyError:
            raise WireError(MISSING_FIELD, f"{kind}.{name} is missing") from None
        if type(x) is not bool:
            raise WireError(WRONG_TYPE, f"{kind}.{name} must be bool, got {_tname(x)}")
    if sch.extra is not None:
        sch.extra(obj)


# --------------------------------------------------------------------------
# Encode / decode
# --------------------------------------------------------------------------

_PLAIN = frozenset([float, int, bool, str, bytes, type(None)])


def _plain(x: object) -> object:
    """Numpy scalars/arrays, enums, tuples, bytearrays -> plain msgpack values."""
    t = type(x)
    if t in _PLAIN:
        return x
    if t is list or t is tuple:
        return [_plain(e) for e in x]  # type: ignore[union-attr]
    if t is bytearray or t is memoryview:
        return bytes(x)  # type: ignore[arg-type]
    if isinstance(x, int) and not isinstance(x, bool):  # IntEnum, IntFlag
        return int(x)
    if isinstance(x, float):
        return float(x)
    if isinstance(x, str):  # StrEnum
        return str.__str__(x)
    tolist = getattr(x, "tolist", None)  # numpy scalar or array
    if tolist is not None:
        return _plain(tolist())
    return x  # left for the validator to refuse with wrong_type


def encode(kind: str, /, **fields: Any) -> bytes:
    """Validate and pack one message; ``v`` and ``kind`` are filled in.

    Strict where :func:`decode` is lenient: an unknown field name raises
    ``WireError("unknown_field")`` (catches typos); an optional field given as
    None is left out. Numpy scalars and arrays are accepted and converted.
    Raises ``ValueError`` for an unknown ``kind``.
    """
    sch = _schema_for(kind)
    if not fields.keys() <= sch.names or "v" in fields or "kind" in fields:
        for name in fields:
            if name == "v" or name == "kind":
                raise WireError(UNKNOWN_FIELD, f"{kind}.{name} is set by encode, not an argument")
            if name not in sch.names:
                raise WireError(UNKNOWN_FIELD, f"{kind}.{name} is not a field of schema version {SCHEMA_VERSION}")
    msg = {"v": SCHEMA_VERSION, "kind": kind, **fields}
    for name in sch.optional:
        if name in msg and msg[name] is None:
            del msg[name]
    try:
        _validate(msg, sch)  # fast path: plain Python values
    except WireError as err:
        if err.fault != WRONG_TYPE:
            raise
        # Maybe numpy scalars/arrays, tuples or bytearrays: convert, check again.
        msg = {name: _plain(val) for name, val in msg.items()}
        _validate(msg, sch)
    payload = msgpack.packb(msg, use_bin_type=True)
    if len(payload) > sch.max_bytes:
        raise WireError(OVERSIZE, f"{kind} payload {len(payload)} B > {sch.max_bytes} B")
    return payload


def decode(payload: bytes | bytearray | memoryview, expected_kind: str) -> dict:
    """Unpack and validate one message of ``expected_kind``.

    Returns a plain dict holding exactly the fields this schema version knows
    (extra fields are dropped; optional fields absent on the wire read as
    None; integers sent for float fields read as float). Raises
    :class:`WireError` for any bad payload, and only for that;
    ``ValueError`` for an unknown ``expected_kind`` (a programming error).
    """
    sch = _schema_for(expected_kind)
    t = type(payload)
    if t is bytes or t is bytearray:
        n = len(payload)
    elif t is memoryview:
        n = payload.nbytes  # type: ignore[union-attr]
    else:
        raise WireError(UNDECODABLE, f"{expected_kind} payload is {t.__name__}, not bytes")
    if n > sch.max_bytes:  # before unpacking anything
        raise WireError(OVERSIZE, f"{expected_kind} payload {n} B > {sch.max_bytes} B")
    if n > _COUNT_CONTAINERS_ABOVE:
        count = [0]

        def container(obj, _c=count):  # each array or map once built: nested empty arrays stop at the limit
            _c[0] += 1
            if _c[0] > MAX_CONTAINERS:
                raise ValueError(f"more than {MAX_CONTAINERS} arrays and maps")
            return obj
    else:
        container = None
    try:
        # Keywords spelled out: passing them as **dict costs ~0.8 us a call.
        obj = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            max_str_len=sch.max_bytes,
            max_bin_len=sch.max_bytes,
            max_array_len=_MAX_CONTAINER_LEN,
            max_map_len=_MAX_CONTAINER_LEN,
            max_ext_len=0,  # the protocol uses no extension types
            list_hook=container,
            object_hook=container,
        )
    except Exception as e:  # msgpack raises several types; all mean the same here
        why = str(e).splitlines()[0][:80] if str(e) else ""
        raise WireError(UNDECODABLE, f"{expected_kind} payload is not valid msgpack ({type(e).__name__}: {why})") from None
    if type(obj) is not dict:
        raise WireError(NOT_A_MAP, f"{expected_kind} payload is {_tname(obj)}, not a map")
    try:
        v = obj["v"]
    except KeyError:
        raise WireError(MISSING_FIELD, f"{expected_kind}.v is missing") from None
    if type(v) is not int:
        raise WireError(WRONG_TYPE, f"{expected_kind}.v must be int, got {_tname(v)}")
    if v != SCHEMA_VERSION:
        if v > SCHEMA_VERSION:
            raise WireError(NEWER_VERSION, f"{expected_kind}.v={v} is newer than {SCHEMA_VERSION}")
        raise WireError(OUT_OF_RANGE, f"{expected_kind}.v={v} is not a schema version")
    try:
        kind = obj["kind"]
    except KeyError:
        raise WireError(MISSING_FIELD, f"{expected_kind}.kind is missing") from None
    if kind != expected_kind:
        if type(kind) is not str:
            raise WireError(WRONG_TYPE, f"{expected_kind}.kind must be str, got {_tname(kind)}")
        raise WireError(WRONG_KIND, f"kind {kind[:20]!r} where {expected_kind!r} was expected")
    _validate(obj, sch)
    for name in sch.optional:
        if name not in obj:
            obj[name] = None
    if len(obj) != len(sch.names):  # extra fields: keep only the known ones
        names = sch.names
        obj = {k: x for k, x in obj.items() if k in names}
    return obj


# --------------------------------------------------------------------------
# Rejected-message accounting
# --------------------------------------------------------------------------


class RejectCounter:
    """Counts rejected messages per (key, fault) and rate-limits log lines.

    :meth:`record` returns a log line at most once per ``interval_s`` per key
    (the first reject on a key is reported at once; later ones within the
    interval are counted and the next line says how many were suppressed), or
    None. Time is an argument: no clock is read. At most ``max_keys`` keys are
    tracked separately (a peer publishing under many robot ids cannot grow
    memory); the rest share the key ``"<other>"``.
    """

    OTHER_KEY = "<other>"

    def __init__(self, interval_s: float = 1.0, max_keys: int = 1024):
        if not interval_s >= 0.0:
            raise ValueError(f"interval_s={interval_s!r} must be >= 0")
        self.interval_s = float(interval_s)
        self.max_keys = int(max_keys)
        self._counts: dict[tuple[str, str], int] = {}
        self._last_log_s: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.total = 0

    def _slot(self, key_expr: str) -> str:
        if key_expr in self._last_log_s or len(self._last_log_s) < self.max_keys:
            return key_expr
        return self.OTHER_KEY

    def record(self, key_expr: str, err: BaseException, now_s: float) -> str | None:
        """Count one reject; return a log line or None if rate-limited."""
        k = self._slot(str(key_expr))
        fault = getattr(err, "fault", None) or type(err).__name__
        ck = (k, fault)
        self._counts[ck] = self._counts.get(ck, 0) + 1
        self.total += 1
        last = self._last_log_s.get(k)
        if last is not None:
            elapsed = now_s - last
            if 0.0 <= elapsed < self.interval_s:  # a clock going back logs rather than hides
                self._suppressed[k] = self._suppressed.get(k, 0) + 1
                return None
        self._last_log_s[k] = now_s
        n = self._suppressed.pop(k, 0)
        line = f"rejected message on {k}: {err}"
        if n:
            line += f" (+{n} more rejected on this key since the last report)"
        return line

    def flush(self) -> list[str]:
        """Lines for keys with suppressed, not yet reported rejects (e.g. at
        shutdown); resets those suppressed counts."""
        lines = [f"{n} more rejected message(s) on {k} since the last report" for k, n in self._suppressed.items() if n]
        self._suppressed.clear()
        return lines

    def by_fault(self) -> dict[str, int]:
        """Reject counts per fault code, summed over keys."""
        out: dict[str, int] = {}
        for (_, fault), n in self._counts.items():
            out[fault] = out.get(fault, 0) + n
        return out

    def by_key(self) -> dict[tuple[str, str], int]:
        """Reject counts per (key, fault)."""
        return dict(self._counts)
