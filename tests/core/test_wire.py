"""The wire schema: what a receiver accepts, what it rejects and why."""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import wire
from common.wire import WireError

# One valid message per kind (fields only; encode fills v and kind).
VALID = {
    "cmd": dict(seq=7, t=12.5, x_m=0.012, xd_m=-0.003),
    "state": dict(
        seq=9,
        t=100.25,
        x_s=0.0118,
        xd_s=-0.0029,
        f_s=3.4,
        motor_N=4.1,
        cmd_seq=7,
        cmd_age_s=0.004,
        in_contact=True,
        contact_position_m=0.0105,
        watchdog="ok",
        limits=wire.LIMIT_FORCE,
    ),
    "params": dict(
        seq=3,
        t=101.0,
        model_id=2,
        terms=["mass", "damping", "stiffness", "hunt_crossley(n=1.5)"],  # hunt_crossley owns 2 parameters
        theta=[0.41, 5.2, 498.0, 1.0e4, 3.0],
        stderr=[0.02, 0.3, 4.0, -1.0, -1.0],
        valid=True,
        reason="",
        cond=1.2e3,
        n_samples=400,
        window=500,
        identified=[True, True, True, False, True],
    ),
    "model": dict(seq=1, t=5.0, model_id=2, terms=["mass", "damping", "stiffness", "hunt_crossley(n=1.5)"]),
    "frame": dict(
        seq=4,
        t=101.5,
        jpeg=b"\xff\xd8\xff\xe0" + bytes(range(256)) * 4 + b"\xff\xd9",
        width=640,
        height=480,
        quality=80,
        capture_t=101.48,
        x_s=0.0118,
        f_s=3.4,
        px_per_m=2500.0,
    ),
}


def raw(kind: str, /, drop: tuple = (), **override) -> dict:
    """A valid message of ``kind`` as a plain dict (envelope included)."""
    d = {"v": wire.SCHEMA_VERSION, "kind": kind, **VALID[kind]}
    for name in drop:
        d.pop(name)
    d.update(override)
    return d


def pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def fault_of(payload, kind: str) -> WireError:
    with pytest.raises(WireError) as exc:
        wire.decode(payload, kind)
    return exc.value


def required_fields(kind: str) -> list[str]:
    return [n for n in raw(kind) if n not in ("px_per_m", "identified")]


# --------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------


@pytest.mark.parametrize("kind", wire.KINDS)
def test_every_kind_survives_an_encode_decode_round_trip(kind):
    msg = wire.decode(wire.encode(kind, **VALID[kind]), kind)
    assert msg == raw(kind)
    assert len(wire.encode(kind, **VALID[kind])) <= wire.MAX_PAYLOAD_BYTES[kind]


def test_state_without_contact_and_without_commands_round_trips():
    fields = dict(VALID["state"], cmd_seq=-1, cmd_age_s=0.0, in_contact=False, contact_position_m=None, watchdog="idle")
    assert wire.decode(wire.encode("state", **fields), "state") == {"v": 1, "kind": "state", **fields}


def test_optional_px_per_m_is_left_off_the_wire_and_reads_as_none():
    fields = dict(VALID["frame"])
    del fields["px_per_m"]
    payload = wire.encode("frame", **fields)
    assert "px_per_m" not in msgpack.unpackb(payload)
    assert wire.decode(payload, "frame")["px_per_m"] is None
    assert wire.encode("frame", **fields, px_per_m=None) == payload


def test_floats_go_on_the_wire_as_float64_even_when_given_as_ints_or_numpy():
    payload = wire.encode("cmd", seq=0, t=np.float32(1.5), x_m=0, xd_m=np.float64(0.25))
    assert payload.count(b"\xcb") == 3  # msgpack float 64 marker for t, x_m, xd_m
    msg = msgpack.unpackb(payload)
    assert all(type(msg[n]) is float for n in ("t", "x_m", "xd_m"))


def test_numpy_arrays_and_scalars_encode_like_plain_values():
    fields = dict(VALID["params"])
    fields.update(
        theta=np.asarray(fields["theta"]),
        stderr=tuple(np.asarray(fields["stderr"], dtype=np.float64)),
        cond=np.float32(1024.0),
        model_id=np.int64(2),
        valid=np.bool_(True),
    )
    assert wire.decode(wire.encode("params", **fields), "params") == raw("params", cond=1024.0)


def test_receivers_accept_integers_for_floats_and_read_them_as_float():
    msg = wire.decode(pack(raw("state", x_s=0, f_s=3, contact_position_m=1)), "state")
    assert (msg["x_s"], msg["f_s"], msg["contact_position_m"]) == (0.0, 3.0, 1.0)
    assert type(msg["x_s"]) is float and type(msg["contact_position_m"]) is float
    msg = wire.decode(pack(raw("params", theta=[1, 2, 3, 4, 5], stderr=[0, -1, 1, 2, 3])), "params")
    assert all(type(x) is float for x in msg["theta"] + msg["stderr"])


def test_receivers_accept_float32_from_other_clients():
    body = pack(raw("cmd", x_m=0.0))
    single = msgpack.packb(raw("cmd", x_m=0.5), use_single_float=True)
    assert len(single) < len(body)
    assert wire.decode(single, "cmd")["x_m"] == 0.5


def test_extra_fields_are_ignored_and_stripped_for_forward_compatibility():
    payload = pack(raw("state", future_field=[1, 2, {"a": b"x"}], another="hello"))
    assert wire.decode(payload, "state") == raw("state")


def test_decode_accepts_bytearray_and_memoryview():
    payload = wire.encode("cmd", **VALID["cmd"])
    assert wire.decode(bytearray(payload), "cmd") == wire.decode(memoryview(payload), "cmd") == raw("cmd")


# --------------------------------------------------------------------------
# Each fault code from a crafted payload
# --------------------------------------------------------------------------


def test_a_payload_over_the_kinds_limit_is_oversize():
    for kind, limit in wire.MAX_PAYLOAD_BYTES.items():
        assert fault_of(b"\x00" * (limit + 1), kind).fault == "oversize"


def test_oversize_is_decided_before_anything_is_unpacked(monkeypatch):
    def must_not_run(*a, **k):
        raise AssertionError("unpackb called on an oversize payload")

    monkeypatch.setattr(wire.msgpack, "unpackb", must_not_run)
    payload = pack(raw("cmd", padding="x" * 2000))  # valid msgpack, too big for a cmd
    err = fault_of(payload, "cmd")
    assert err.fault == "oversize" and str(len(payload)) in err.detail


def test_a_frame_with_a_jpeg_over_2_mib_is_refused_by_encoder_and_decoder():
    big = dict(VALID["frame"], jpeg=b"\0" * (wire.MAX_JPEG_BYTES + 1))
    with pytest.raises(WireError) as exc:
        wire.encode("frame", **big)
    assert exc.value.fault == "out_of_range"
    assert fault_of(pack(raw("frame", jpeg=big["jpeg"])), "frame").fault == "out_of_range"


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",  # the one byte msgpack never uses
        b"\x85\xa1v",  # truncated map
        pack(raw("cmd")) + b"\x00",  # trailing bytes
        pack(raw("cmd"))[:-3],  # truncated float
        pack({1: 2}),  # non-string map key
        pack({"v": 1, "kind": b"\xff"}).replace(b"\xc4\x01\xff", b"\xa1\xff"),  # invalid UTF-8 str
        msgpack.packb(msgpack.ExtType(5, b"abc")),  # extension types are not part of the protocol
        b"\xdd\xff\xff\xff\xff",  # array header claiming 4 billion entries
        b"\xdc\x01\x00" * 300,  # nested arrays claiming 256 entries each, then nothing
    ],
    ids=["empty", "c1", "truncated-map", "trailing", "truncated-float", "int-key", "bad-utf8", "ext", "huge-array", "nested"],
)
def test_bytes_that_are_not_one_valid_msgpack_object_are_undecodable(payload):
    assert fault_of(payload, "cmd").fault == "undecodable"


def test_a_payload_that_is_not_bytes_is_undecodable():
    for payload in ("text", 12, None, [1, 2]):
        assert fault_of(payload, "cmd").fault == "undecodable"


def test_a_hostile_nest_of_big_array_headers_is_refused_without_allocating():
    bomb = b"\xdc\xff\xff" * 600_000  # 1.8 MB: nested headers each claiming 65535 entries
    assert fault_of(bomb, "frame").fault == "undecodable"


@pytest.mark.parametrize("obj", [[1, 2], "state", 3, None, 1.5, b"bin"])
def test_a_top_level_object_other_than_a_map_is_not_a_map(obj):
    assert fault_of(pack(obj), "state").fault == "not_a_map"


@pytest.mark.parametrize("kind,name", [(k, n) for k in wire.KINDS for n in required_fields(k)])
def test_every_required_field_missing_is_reported_by_name(kind, name):
    err = fault_of(pack(raw(kind, drop=(name,))), kind)
    assert err.fault == "missing_field"
    assert err.detail == f"{kind}.{name} is missing"


@pytest.mark.parametrize(
    "kind,name,value",
    [
        ("cmd", "x_m", "0.1"),
        ("cmd", "xd_m", None),
        ("cmd", "t", [1.0]),
        ("cmd", "seq", "7"),
        ("state", "watchdog", 1),
        ("state", "limits", 1.0),
        ("state", "contact_position_m", "none"),
        ("params", "terms", "mass"),
        ("params", "terms", ["mass", 1, "stiffness"]),
        ("params", "theta", {"mass": 1.0}),
        ("params", "reason", None),
        ("model", "terms", [b"mass"]),
        ("frame", "jpeg", "not bytes"),
        ("frame", "px_per_m", "2500"),
        ("cmd", "kind", 3),
        ("cmd", "v", "1"),
        ("cmd", "v", 1.0),
    ],
)
def test_a_value_of_the_wrong_type_is_wrong_type(kind, name, value):
    err = fault_of(pack(raw(kind, **{name: value})), kind)
    assert err.fault == "wrong_type"
    assert f"{kind}.{name}" in err.detail


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", ["t", "x_s", "xd_s", "f_s", "motor_N", "cmd_age_s", "contact_position_m"])
def test_nan_and_infinity_in_a_state_float_are_nonfinite(name, value):
    err = fault_of(pack(raw("state", **{name: value})), "state")
    assert err.fault == "nonfinite"
    assert err.detail.startswith(f"state.{name} is ")


def test_nan_reads_as_nan_in_the_message():
    assert fault_of(pack(raw("state", f_s=math.nan)), "state").args == ("nonfinite", "state.f_s is nan")


@pytest.mark.parametrize(
    "kind,override",
    [
        ("params", dict(theta=[0.41, math.nan, 498.0, 1.0, 1.0])),
        ("params", dict(stderr=[0.02, math.inf, 4.0, -1.0, -1.0])),
        ("params", dict(cond=math.inf)),
        ("frame", dict(px_per_m=math.nan)),
        ("frame", dict(capture_t=-math.inf)),
        ("cmd", dict(x_m=math.nan)),
    ],
)
def test_nan_and_infinity_anywhere_else_are_nonfinite(kind, override):
    assert fault_of(pack(raw(kind, **override)), kind).fault == "nonfinite"


@pytest.mark.parametrize(
    "kind,override",
    [
        ("cmd", dict(seq=-1)),
        ("cmd", dict(seq=2**63)),
        ("cmd", dict(v=0)),
        ("state", dict(cmd_seq=-2)),
        ("state", dict(cmd_age_s=-0.001)),
        ("state", dict(watchdog="sleeping")),
        ("state", dict(limits=-1)),
        ("params", dict(theta=[1.0, 2.0])),  # fewer parameters than terms
        ("params", dict(stderr=[0.1, 0.1, 0.1, 0.1])),  # length differs from theta
        ("params", dict(theta=[0.0] * 33, stderr=[0.0] * 33)),
        ("params", dict(terms=["mass"] * 17, theta=[0.0] * 17, stderr=[0.0] * 17)),
        ("params", dict(stderr=[0.02, -0.5, 4.0, -1.0, -1.0])),  # only -1 means unknown
        ("params", dict(reason="x" * 201)),
        ("params", dict(cond=-1.0)),
        ("params", dict(n_samples=-1)),
        ("params", dict(window=0)),
        ("params", dict(model_id=-1)),
        ("params", dict(terms=["", "damping", "stiffness", "hunt_crossley"])),
        ("model", dict(terms=["mass"] * 17)),
        ("model", dict(terms=["m" * 65])),
        ("frame", dict(width=0)),
        ("frame", dict(height=8193)),
        ("frame", dict(quality=0)),
        ("frame", dict(quality=101)),
        ("frame", dict(jpeg=b"")),
        ("frame", dict(px_per_m=0.0)),
        ("frame", dict(px_per_m=-3.0)),
    ],
)
def test_a_value_outside_its_documented_range_is_out_of_range(kind, override):
    assert fault_of(pack(raw(kind, **override)), kind).fault == "out_of_range"


def test_params_carry_term_specs_and_one_theta_per_parameter():
    msg = wire.decode(wire.encode("params", **VALID["params"]), "params")
    assert len(msg["terms"]) == 4 and len(msg["theta"]) == len(msg["stderr"]) == 5
    empty = dict(VALID["params"], terms=[], theta=[], stderr=[], identified=[], valid=False, reason="no model")
    assert wire.decode(wire.encode("params", **empty), "params")["theta"] == []


def test_params_terms_match_the_term_library_parameter_count():
    from common.terms import Model

    terms = VALID["params"]["terms"]
    assert Model(terms).n_params == len(VALID["params"]["theta"])


def test_reason_limit_counts_characters_not_bytes():
    ok = pack(raw("params", reason="é" * 200))  # 400 bytes of UTF-8, 200 characters
    assert wire.decode(ok, "params")["reason"] == "é" * 200


def test_limits_bitmask_reserves_unknown_bits_rather_than_refusing_them():
    assert wire.decode(pack(raw("state", limits=7 | 64)), "state")["limits"] == 71


def test_a_newer_schema_version_is_dropped_as_newer_version():
    assert fault_of(pack(raw("state", v=2)), "state").fault == "newer_version"


def test_a_newer_version_is_recognised_even_if_its_fields_changed_completely():
    assert fault_of(pack({"v": 2, "kind": "state", "pose": [1, 2, 3]}), "state").fault == "newer_version"
    assert fault_of(pack({"v": 2**64 - 1}), "state").fault == "newer_version"


def test_a_message_of_another_kind_is_wrong_kind():
    err = fault_of(wire.encode("state", **VALID["state"]), "cmd")
    assert err.fault == "wrong_kind"
    assert "'state'" in err.detail and "'cmd'" in err.detail


def test_every_fault_code_is_documented_in_the_module_and_the_protocol():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    for fault in wire.FAULTS:
        assert f"`{fault}`" in doc, fault


def test_fault_messages_are_one_short_line_even_for_hostile_strings():
    err = fault_of(pack(raw("state", watchdog="x\n" * 1000)), "state")
    assert "\n" not in str(err) and len(str(err)) < 200
    err = fault_of(pack(raw("cmd", kind="y" * 500)), "cmd")
    assert "\n" not in str(err) and len(str(err)) < 200


# --------------------------------------------------------------------------
# bool / int confusion (Python's bool is an int)
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kind,name,value",
    [
        ("cmd", "x_m", True),
        ("cmd", "seq", False),
        ("cmd", "v", True),
        ("state", "cmd_seq", True),
        ("state", "limits", True),
        ("state", "f_s", False),
        ("state", "contact_position_m", True),
        ("params", "theta", [True, 1.0, 1.0, 1.0, 1.0]),
        ("params", "window", True),
        ("frame", "width", True),
        ("frame", "px_per_m", True),
    ],
)
def test_a_bool_is_never_accepted_as_a_number(kind, name, value):
    assert fault_of(pack(raw(kind, **{name: value})), kind).fault == "wrong_type"
    with pytest.raises(WireError):
        wire.encode(kind, **dict(VALID[kind], **{name: value}))


@pytest.mark.parametrize("kind,name", [("state", "in_contact"), ("params", "valid")])
@pytest.mark.parametrize("value", [0, 1, 1.0, "true", None])
def test_a_number_is_never_accepted_as_a_bool(kind, name, value):
    assert fault_of(pack(raw(kind, **{name: value})), kind).fault == "wrong_type"


@pytest.mark.parametrize("name", ["seq", "cmd_seq", "limits"])
def test_an_integral_float_is_not_accepted_as_an_int(name):
    assert fault_of(pack(raw("state", **{name: 3.0})), "state").fault == "wrong_type"


# --------------------------------------------------------------------------
# Encoder
# --------------------------------------------------------------------------


def test_encode_refuses_a_misspelt_field():
    with pytest.raises(WireError) as exc:
        wire.encode("cmd", seq=0, t=0.0, x_m=0.0, xd_m=0.0, x_M=1.0)
    assert exc.value.fault == "unknown_field" and "cmd.x_M" in exc.value.detail


def test_encode_fills_the_envelope_and_refuses_to_have_it_overridden():
    assert msgpack.unpackb(wire.encode("cmd", **VALID["cmd"]))["v"] == wire.SCHEMA_VERSION
    for name in ("v", "kind"):
        with pytest.raises(WireError):
            wire.encode("cmd", **VALID["cmd"], **{name: 2})


def test_encode_validates_like_decode():
    with pytest.raises(WireError) as exc:
        wire.encode("state", **dict(VALID["state"], f_s=float("nan")))
    assert exc.value.args == ("nonfinite", "state.f_s is nan")
    with pytest.raises(WireError) as exc:
        wire.encode("cmd", seq=0, t=0.0, x_m=0.0)
    assert exc.value.fault == "missing_field"
    with pytest.raises(WireError) as exc:
        wire.encode("cmd", seq=0, t=0.0, x_m=10**400, xd_m=0.0)
    assert exc.value.fault == "out_of_range"


def test_an_unknown_kind_is_a_programming_error_not_a_wire_error():
    for call in (lambda: wire.decode(b"\x80", "pose"), lambda: wire.encode("pose", seq=0)):
        with pytest.raises(ValueError) as exc:
            call()
        assert not isinstance(exc.value, WireError)


# --------------------------------------------------------------------------
# Key expressions
# --------------------------------------------------------------------------


def test_key_expressions_follow_teleop_robot_channel():
    assert [wire.key("arm-1_B", c) for c in wire.CHANNELS] == [
        f"teleop/arm-1_B/{c}" for c in ("cmd", "state", "params", "frame", "model")
    ]
    assert wire.alive_key("r1", "master") == wire.key("r1", "alive/master") == "teleop/r1/alive/master"
    assert wire.alive_key("r1", "slave") == "teleop/r1/alive/slave"


@pytest.mark.parametrize("robot", ["", "a" * 65, "a/b", "a*", "r1\n", "rö", "r 1", "**", None, 1])
def test_robot_ids_outside_the_allowed_alphabet_are_refused(robot):
    assert not wire.is_valid_robot_id(robot)
    with pytest.raises(ValueError):
        wire.key(robot, "cmd")


def test_a_64_character_robot_id_is_allowed():
    assert wire.is_valid_robot_id("a" * 64)


def test_unknown_channels_and_roles_are_refused():
    for call in (lambda: wire.key("r1", "pose"), lambda: wire.alive_key("r1", "observer")):
        with pytest.raises(ValueError):
            call()


def test_parse_key_inverts_key():
    for ch in wire.CHANNELS + ("alive/master", "alive/slave"):
        assert wire.parse_key(wire.key("r7", ch)) == ("r7", ch)
    for bad in ("teleop/r1", "other/r1/cmd", "teleop/r1/pose", "teleop/r 1/cmd", "teleop/r1/alive/x", "teleop/r1/cmd/x"):
        with pytest.raises(ValueError):
            wire.parse_key(bad)


# --------------------------------------------------------------------------
# Fuzz: nothing but WireError ever escapes decode
# --------------------------------------------------------------------------

msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=80)
    | st.binary(max_size=80),
    lambda children: st.lists(children, max_size=8) | st.dictionaries(st.text(max_size=12), children, max_size=8),
    max_leaves=30,
)


def _decode_or_wire_error(payload, kind):
    try:
        msg = wire.decode(payload, kind)
    except WireError as err:
        assert err.fault in wire.FAULTS
        assert "\n" not in str(err)
        return None
    # Anything decode accepts, encode accepts too and reproduces.
    fields = {k: v for k, v in msg.items() if k not in ("v", "kind")}
    assert wire.decode(wire.encode(kind, **fields), kind) == msg
    return msg


@settings(max_examples=400, deadline=None)
@given(payload=st.binary(max_size=512), kind=st.sampled_from(wire.KINDS))
def test_decoding_arbitrary_bytes_raises_nothing_but_wire_error(payload, kind):
    _decode_or_wire_error(payload, kind)


@settings(max_examples=300, deadline=None)
@given(obj=msgpack_values, kind=st.sampled_from(wire.KINDS))
def test_decoding_arbitrary_msgpack_objects_raises_nothing_but_wire_error(obj, kind):
    _decode_or_wire_error(pack(obj), kind)


@settings(max_examples=600, deadline=None)
@given(
    kind=st.sampled_from(wire.KINDS),
    data=st.data(),
    value=msgpack_values,
)
def test_a_valid_message_with_one_field_replaced_by_anything_decodes_or_raises_wire_error(kind, data, value):
    d = raw(kind)
    name = data.draw(st.sampled_from(sorted(d)))
    d[name] = value
    _decode_or_wire_error(pack(d), kind)


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(wire.KINDS), data=st.data())
def test_a_valid_message_with_corrupted_bytes_decodes_or_raises_wire_error(kind, data):
    payload = bytearray(wire.encode(kind, **VALID[kind]))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(payload) - 1))
        payload[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(payload)))
    _decode_or_wire_error(bytes(payload[:cut]), kind)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(allow_nan=False, allow_infinity=False), xd=st.floats(allow_nan=False, allow_infinity=False),
       seq=st.integers(0, 2**63 - 1), t=st.floats(allow_nan=False, allow_infinity=False))
def test_every_finite_command_round_trips_bit_exactly(x, xd, seq, t):
    msg = wire.decode(wire.encode("cmd", seq=seq, t=t, x_m=x, xd_m=xd), "cmd")
    assert struct.pack("<ddd", msg["t"], msg["x_m"], msg["xd_m"]) == struct.pack("<ddd", t, x, xd)
    assert msg["seq"] == seq


# --------------------------------------------------------------------------
# Rate-limited reject logging
# --------------------------------------------------------------------------


def _err(fault="nonfinite", detail="state.f_s is nan"):
    return WireError(fault, detail)


def test_the_first_reject_on_a_key_is_logged_at_once_and_repeats_are_rate_limited():
    rc = wire.RejectCounter(interval_s=1.0)
    k = "teleop/r1/state"
    first = rc.record(k, _err(), now_s=10.0)
    assert first == "rejected message on teleop/r1/state: nonfinite: state.f_s is nan"
    assert [rc.record(k, _err(), now_s=10.0 + i * 0.1) for i in range(1, 10)] == [None] * 9
    line = rc.record(k, _err("wrong_type", "state.x_s must be float, got str"), now_s=11.0)
    assert line is not None and "wrong_type" in line and "+9 more" in line
    assert rc.record(k, _err(), now_s=11.5) is None
    assert rc.total == 12
    assert rc.by_fault() == {"nonfinite": 11, "wrong_type": 1}
    assert rc.by_key() == {(k, "nonfinite"): 11, (k, "wrong_type"): 1}


def test_rate_limiting_is_per_key():
    rc = wire.RejectCounter()
    assert rc.record("teleop/r1/state", _err(), 0.0) is not None
    assert rc.record("teleop/r1/params", _err(), 0.1) is not None
    assert rc.record("teleop/r1/state", _err(), 0.2) is None


def test_at_most_one_line_per_interval_over_a_long_flood():
    rc = wire.RejectCounter(interval_s=1.0)
    lines = [rc.record("teleop/r1/cmd", _err(), i * 0.001) for i in range(10_000)]  # 10 s at 1 kHz
    assert sum(line is not None for line in lines) == 10
    assert rc.total == 10_000


def test_flush_reports_what_was_suppressed_since_the_last_line():
    rc = wire.RejectCounter()
    rc.record("teleop/r1/cmd", _err(), 0.0)
    rc.record("teleop/r1/cmd", _err(), 0.5)
    rc.record("teleop/r1/cmd", _err(), 0.6)
    assert rc.flush() == ["2 more rejected message(s) on teleop/r1/cmd since the last report"]
    assert rc.flush() == []


def test_a_clock_going_backwards_does_not_silence_the_log():
    rc = wire.RejectCounter()
    assert rc.record("k", _err(), 100.0) is not None
    assert rc.record("k", _err(), 5.0) is not None
    assert rc.record("k", _err(), 5.5) is None


def test_a_flood_of_distinct_keys_shares_one_slot_beyond_max_keys():
    rc = wire.RejectCounter(max_keys=4)
    for i in range(100):
        rc.record(f"teleop/r{i}/state", _err(), 0.0)
    assert len({k for k, _ in rc.by_key()}) == 5
    assert rc.by_key()[(wire.RejectCounter.OTHER_KEY, "nonfinite")] == 96


def test_reject_counter_works_with_real_decode_errors():
    rc = wire.RejectCounter()
    for payload in (b"\xc1", pack([1]), pack(raw("state", v=9))):
        try:
            wire.decode(payload, "state")
        except WireError as err:
            rc.record("teleop/r1/state", err, 0.0)
    assert rc.by_fault() == {"undecodable": 1, "not_a_map": 1, "newer_version": 1}


def test_encode_never_modifies_the_callers_values():
    theta, stderr = [1, 2, 3, 4, 5], [0, -1, 1, 2, 3]
    fields = dict(VALID["params"], theta=theta, stderr=stderr)
    msg = wire.decode(wire.encode("params", **fields), "params")
    assert theta == [1, 2, 3, 4, 5] and all(type(x) is int for x in theta + stderr)
    assert all(type(x) is float for x in msg["theta"])


def test_enum_values_encode_as_their_plain_values():
    import enum

    class Watchdog(enum.StrEnum):
        OK = "ok"

    class Limits(enum.IntFlag):
        POSITION = 1
        TORQUE = 4

    fields = dict(VALID["state"], watchdog=Watchdog.OK, limits=Limits.POSITION | Limits.TORQUE)
    msg = wire.decode(wire.encode("state", **fields), "state")
    assert (msg["watchdog"], msg["limits"]) == ("ok", 5)
    assert type(msg["watchdog"]) is str and type(msg["limits"]) is int


def test_params_identified_must_be_one_boolean_per_parameter():
    bad = dict(VALID["params"], identified=[True, False])
    with pytest.raises(wire.WireError, match="identified"):
        wire.encode("params", **bad)
    fields = dict(VALID["params"])
    del fields["identified"]
    assert wire.decode(wire.encode("params", **fields), "params")["identified"] is None
