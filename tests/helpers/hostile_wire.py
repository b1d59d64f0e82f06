"""Valid-but-hostile messages, built from the wire schema (``common.wire._SCHEMAS``); not a test module.

Every field drawn at its extremes as well as anywhere in its range: integers
at 0, 1, the bounds, 2^31, 2^32, 2^53, 2^63-1; floats at 0, -0, the bounds
(±1.8e308), ±1e300, ±1e-300, the smallest subnormal, ±1e9; strings up to
their length limit; term specs with unknown names and parameters at
1e-300, 1e300, 0, negative; and every field's ordinary value too, so that
one hostile field can hide among plausible ones. Each message is checked
with ``wire.decode`` and only the ones that pass (valid) are kept: what a
node receives is a message its decoder accepts.
"""

from __future__ import annotations

import random

import msgpack
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from common import wire

SEQ_MAX = wire.SEQ_MAX
_INT_EXTREMES = (0, 1, 2, 7, 2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**53, 2**53 + 1, 2**62, SEQ_MAX - 1, SEQ_MAX)
_FLOAT_EXTREMES = (0.0, -0.0, 1.0, -1.0, 1e-300, -1e-300, 5e-324, -5e-324, 1e300, -1e300, 1.7976931348623157e308,
                   -1.7976931348623157e308, 1e9, -1e9, 1e-9, 0.5, 0.15, -0.5, 2.0**63)
_NAMES = ("mass", "damping", "stiffness", "coulomb", "stribeck", "hunt_crossley", "preload", "quadratic_damping",
          "cubic_stiffness")
TERM_ARGS = {"coulomb": ("v_s",), "stribeck": ("v_s", "v_c"), "hunt_crossley": ("n",)}  # common.terms


def parametrised_terms(rng: random.Random) -> list[str]:
    """Known terms, one or two of them with a parameter at an extreme: what a parser that checks names and ranges
    loosely lets through (issue 13, item 1)."""
    out = ["mass", "damping", "stiffness"]
    for _ in range(rng.randint(1, 2)):
        name = rng.choice(tuple(TERM_ARGS))
        out.append(f"{name}({rng.choice(TERM_ARGS[name])}={rng.choice(_PARAM_VALUES)})")
    return out


_ODD_STRINGS = ("\x00", " ", "()", "mass(", "mass()", "=", "mass(v_s=)", "\u202emass", "é" * 32, "𝄞" * 16,
                "mass" * 16, "a" * 64, "1", "nan", "-", "mass,damping")
_REASONS = ("", "x" * wire.MAX_REASON_LEN, "é" * (wire.MAX_REASON_LEN // 2), "\x00\n\r", "<script>alert(1)</script>",
            "%s%n", "\u202e" * 50)
_PARAM_VALUES = ("0", "-1", "1e-300", "1e300", "nan", "inf", "-inf", "1e-9", "1.5", "0.002", "1e308", "5e-324")


def int_field(lo: int, hi: int):
    ext = sorted({v for v in _INT_EXTREMES + (lo, hi, lo + 1, hi - 1, -1) if lo <= v <= hi})
    return st.sampled_from(ext) | st.integers(lo, hi)


def float_field(lo: float, hi: float):
    ext = [v for v in _FLOAT_EXTREMES + (lo, hi) if lo <= v <= hi]
    return st.sampled_from(ext) | st.floats(lo, hi, allow_nan=False, allow_infinity=False)


any_float = float_field(-1.7976931348623157e308, 1.7976931348623157e308)


@st.composite
def term_spec(draw) -> str:
    """A term spec as a hostile sender writes one: known or unknown names, any parameters, up to the length limit."""
    how = draw(st.integers(0, 6))
    if how == 6:  # a known term whose parameter is written long: over the length limit once written out
        name = draw(st.sampled_from(tuple(TERM_ARGS)))
        return f"{name}({TERM_ARGS[name][0]}=0.{'0' * draw(st.integers(30, 70))}1)"
    if how == 0:
        return draw(st.sampled_from(_NAMES))
    if how == 1:  # a known name with one of its own parameters at an extreme
        name = draw(st.sampled_from(tuple(TERM_ARGS)))
        key = draw(st.sampled_from(TERM_ARGS[name]))
        return f"{name}({key}={draw(st.sampled_from(_PARAM_VALUES))})"
    if how == 2:  # an unknown name
        return draw(st.sampled_from(("telekinesis", "x", "_", "mass2", "MASS", "stiffness;", "é")))
    if how == 3:  # at the length limit
        return draw(st.sampled_from(_NAMES))[:8] + "x" * (wire.MAX_TERM_LEN - 8)
    if how == 4:  # several parameters
        return f"stribeck(v_s={draw(st.sampled_from(_PARAM_VALUES))},n={draw(st.sampled_from(_PARAM_VALUES))})"
    return draw(st.sampled_from(_ODD_STRINGS))


long_spec = st.builds(lambda name, k: f"{name}({TERM_ARGS[name][0]}=0.{'0' * k}1)", st.sampled_from(
    ("coulomb", "stribeck", "hunt_crossley")), st.integers(30, 70))  # over the length limit once written out
terms_list = st.lists(term_spec(), min_size=0, max_size=wire.MAX_MODEL_TERMS)


@st.composite
def others(draw, kind: str) -> dict:
    if kind == "state":
        return {"contact_position_m": draw(st.none() | any_float),
                "watchdog": draw(st.sampled_from(wire.WATCHDOG_STATES))}
    if kind == "model":
        return {"terms": draw(terms_list)}
    if kind == "params":
        terms = draw(st.lists(term_spec(), min_size=1, max_size=8) | st.sampled_from(
            [["mass", "damping", "stiffness"], ["mass", "damping", "stiffness", "coulomb"]]))
        n = draw(st.integers(len(terms), min(wire.MAX_PARAMS, len(terms) + 2)))
        out = {"terms": terms, "theta": draw(st.lists(any_float, min_size=n, max_size=n)),
               "stderr": draw(st.lists(st.sampled_from([-1.0, 0.0, 1e300, 1e-300, 5e-324]) | float_field(
                   0.0, 1.7976931348623157e308), min_size=n, max_size=n)),
               "reason": draw(st.sampled_from(_REASONS))}
        if draw(st.booleans()):
            out["identified"] = draw(st.lists(st.booleans(), min_size=n, max_size=n))
        return out
    if kind == "frame":
        return {"jpeg": draw(st.binary(min_size=1, max_size=256) | st.sampled_from([b"\xff\xd8\xff\xd9", b"\x00"])),
                "px_per_m": draw(st.none() | float_field(5e-324, 1.7976931348623157e308))}
    return {}


@st.composite
def hostile_message(draw, kind: str) -> dict:
    sch = wire._SCHEMAS[kind]
    m = {"v": 1, "kind": kind}
    for name, lo, hi in sch.ints:
        m[name] = draw(int_field(lo, hi))
    for name, lo, hi in sch.floats:
        m[name] = draw(float_field(lo, hi))
    for name in sch.bools:
        m[name] = draw(st.booleans())
    m.update(draw(others(kind)))
    return m


def ordinary(kind: str, rng: random.Random) -> dict:
    """A plausible message of ``kind`` (the values a real node sends)."""
    m = {"v": 1, "kind": kind, "seq": rng.randrange(0, 10_000), "t": rng.uniform(0, 100)}
    if kind == "cmd":
        m.update(x_m=rng.uniform(0.0, 0.08), xd_m=rng.uniform(-0.1, 0.1))
    elif kind == "state":
        m.update(x_s=rng.uniform(0.0, 0.08), xd_s=rng.uniform(-0.1, 0.1), f_s=rng.uniform(0, 10),
                 motor_N=rng.uniform(-30, 30), cmd_seq=rng.randrange(-1, 10_000), cmd_age_s=rng.uniform(0, 0.2),
                 in_contact=rng.random() < 0.5, contact_position_m=rng.choice([None, 0.05]),
                 watchdog=rng.choice(wire.WATCHDOG_STATES), limits=rng.randrange(0, 8))
    elif kind == "params":
        m.update(model_id=rng.randrange(0, 3), terms=["mass", "damping", "stiffness"],
                 theta=[rng.uniform(0, 1), rng.uniform(0, 50), rng.uniform(0, 5000)], stderr=[0.1, 0.1, 0.1],
                 valid=rng.random() < 0.5, reason="", cond=rng.uniform(1, 1e4), n_samples=1500, window=1500)
    elif kind == "model":
        m.update(model_id=rng.randrange(0, 5), terms=["mass", "damping", "stiffness"])
    elif kind == "frame":
        m.update(jpeg=b"\xff\xd8\xff\xd9", width=640, height=480, quality=80, capture_t=rng.uniform(0, 100),
                 x_s=0.05, f_s=1.0, px_per_m=None)
    return m


_LISTS = ("terms", "theta", "stderr", "identified")


def corpus(kind: str, n: int, seed: int = 0) -> tuple[list[bytes], int, list[bytes]]:
    """``n`` valid-but-hostile payloads of ``kind``, how many drawn ones the decoder refused (not sent), and the
    drawn ones that are hostile in every field and valid.

    Hypothesis draws fully hostile messages; each is then mixed with ordinary ones field by field in plain
    Python (cheap), so most payloads carry one to a few hostile fields among plausible ones."""
    rng = random.Random(f"{kind}:{seed}")
    drawn: list[dict] = []

    @settings(max_examples=6, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(st.lists(hostile_message(kind), min_size=40, max_size=40))
    def draw(batch):
        drawn.extend(batch)
    draw()
    out: list[bytes] = []
    refused = 0
    full = []
    for m in drawn:
        p = msgpack.packb(m, use_bin_type=True)
        try:
            wire.decode(p, kind)
            full.append(p)
        except wire.WireError:
            pass
    fields = [k for k in drawn[0] if k not in ("v", "kind")]
    while len(out) < n:
        h = rng.choice(drawn)
        if rng.random() < 0.2:
            m = dict(h)                                  # all fields hostile
        else:
            m = ordinary(kind, rng)
            for f in rng.sample(fields, rng.randint(1, 3)):  # one to three of them
                if f in _LISTS and kind == "params":         # the lists go together (one entry per parameter)
                    for g in _LISTS:
                        m.pop(g, None)
                        if g in h:
                            m[g] = h[g]
                elif f in h:
                    m[f] = h[f]
        p = msgpack.packb(m, use_bin_type=True)
        try:
            wire.decode(p, kind)
        except wire.WireError:
            refused += 1
            continue
        out.append(p)
    return out, refused, full
