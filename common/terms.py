"""Environment model as named physical terms.

A model is an ordered list of :class:`Term` objects. Each term is data: a name,
the symbol of its regressor, the unit of its parameter, its physical meaning,
bounds of plausible values, and a function that computes its regressor
column(s) from the environment deflection ``x`` (m, measured from the contact
position, increasing into the environment), its velocity ``xd`` (m/s) and
acceleration ``xdd`` (m/s²).

The base model is the paper's eq. (2)/(3)::

    f_c = m_e·ẍ_e + b_e·ẋ_e + k_e·x_e

The same :class:`Model` serves the slave's SALS (regressor rows), the master's
virtual environment (force from a state) and the simulator's hidden truth (the
base terms plus hidden effects). A fitted model prints as an equation a
physicist reads, e.g. ``f = 0.41 kg·ẍ + 5.2 N·s/m·ẋ + 498 N/m·x``.

Term specs are strings: ``"mass"``, ``"coulomb"``, ``"hunt_crossley(n=1.5)"``.
Users add their own terms with :func:`register` (see ``--effects-file``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import numpy as np

__all__ = [
    "Term",
    "Model",
    "register",
    "term",
    "parse_spec",
    "available_terms",
    "BASE_TERMS",
    "format_value",
    "smooth_sign",
    "stribeck_decay",
]

# A regressor function maps arrays (x, xd, xdd) to an array of shape (len, k)
# where k == len(Term.params).
RegressorFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Term:
    """One physical effect of the environment, linear in its parameters.

    ``params`` names the parameter(s) of the term, ``units`` their units,
    ``symbols`` the regressor each parameter multiplies (for printing).
    ``bounds`` gives the physically plausible range of each parameter.
    ``inertial`` marks a term whose regressor is ẍ (mass): the dynamics put it
    on the left-hand side. ``excitation`` is the smallest RMS of each regressor
    column over an estimation window for the parameter to be identifiable
    (the slave refuses estimates from windows below it: holding still). ``scalar`` computes the force contribution per unit
    parameter for one sample with plain floats (fast path for 1 kHz loops).
    """

    name: str
    params: tuple[str, ...]
    units: tuple[str, ...]
    symbols: tuple[str, ...]
    meaning: str
    regressor: RegressorFn
    scalar: Callable[[float, float, float], tuple[float, ...]]
    bounds: tuple[tuple[float, float], ...]
    inertial: bool = False
    spec: str = ""
    excitation: tuple[float, ...] = ()
    args: dict = field(default_factory=dict)
    context: bool = False   # regressor(x, xd, xdd, ctx): also gets time and the contact episode (offline only)
    depth_free: bool = False   # its columns do not depend on x (the searches over contact points keep them)

    def __post_init__(self) -> None:
        k = len(self.params)
        if not (len(self.units) == len(self.symbols) == len(self.bounds) == k):
            raise ValueError(f"term {self.name!r}: params, units, symbols and bounds differ in length")
        if not self.spec:
            object.__setattr__(self, "spec", self.name)
        if not self.excitation:
            object.__setattr__(self, "excitation", (0.0,) * k)
        elif len(self.excitation) != k:
            raise ValueError(f"term {self.name!r}: excitation needs one value per parameter")

    @property
    def n_params(self) -> int:
        return len(self.params)

    def columns(self, x, xd, xdd, ctx=None) -> np.ndarray:
        """Regressor columns, shape (len(x), n_params); ``ctx`` (time, contact episode) for ``context`` terms."""
        x = np.asarray(x, dtype=float)
        args = (x, np.asarray(xd, dtype=float), np.asarray(xdd, dtype=float))
        if self.context:
            if ctx is None:
                raise ValueError(f"term {self.name!r} needs time and the contact episode: only the offline "
                                 "diagnosis (teleop diagnose) gives them")
            args = args + (ctx,)
        out = np.asarray(self.regressor(*args), dtype=float)
        if out.ndim == 1:
            out = out[:, None]
        return out.reshape(len(x), self.n_params)


class Model:
    """An ordered set of terms; parameters are a flat vector over all terms."""

    def __init__(self, terms: Iterable[Term | str]):
        ts: list[Term] = []
        for t in terms:
            if not isinstance(t, (str, Term)):  # a number in a scenario's add_effects list raised AttributeError
                raise ValueError(f"a term must be a spec string such as 'coulomb', got {t!r}")
            ts.append(parse_spec(t) if isinstance(t, str) else t)
        names = [t.name for t in ts]
        if len(set(names)) != len(names):
            raise ValueError(f"model has a repeated term: {names}")
        if not ts:
            raise ValueError("model needs at least one term")
        self.terms: tuple[Term, ...] = tuple(ts)
        self.param_names: tuple[str, ...] = tuple(p for t in ts for p in t.params)
        self.n_params = len(self.param_names)
        self._scalars = tuple(t.scalar for t in ts)
        self._inertial_idx = tuple(i for i, (t, p) in enumerate(self._param_terms()) if t.inertial)

    def _param_terms(self):
        for t in self.terms:
            for p in t.params:
                yield t, p

    @property
    def specs(self) -> list[str]:
        return [t.spec for t in self.terms]

    @property
    def names(self) -> list[str]:
        return [t.name for t in self.terms]

    def __repr__(self) -> str:
        return f"Model({self.specs})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Model) and self.specs == other.specs

    def with_terms(self, extra: Iterable[Term | str]) -> "Model":
        return Model(list(self.terms) + [parse_spec(e) if isinstance(e, str) else e for e in extra])

    # ---- regressors -------------------------------------------------------
    def regressors(self, x, xd, xdd) -> np.ndarray:
        """The regressor matrix Φ, shape (n, p): f ≈ Φ θ (eq. 3)."""
        return np.hstack([t.columns(x, xd, xdd) for t in self.terms])

    def row(self, x: float, xd: float, xdd: float) -> list[float]:
        """One regressor row with plain floats (for SALS at 1 kHz)."""
        out: list[float] = []
        for s in self._scalars:
            out.extend(s(x, xd, xdd))
        return out

    def force(self, theta, x, xd, xdd):
        """Predicted contact force f̂_c = Φ θ (eq. 3 / eq. 11), arrays."""
        return self.regressors(x, xd, xdd) @ np.asarray(theta, dtype=float)

    def split_scalar(self, theta: Sequence[float], x: float, xd: float) -> tuple[float, float]:
        """(inertial mass, non-inertial force) at one state, plain floats.

        The virtual environment and the simulator integrate
        ``(M_arm + m)·ẍ = F - f_rest`` with this split.
        """
        m = 0.0
        f = 0.0
        i = 0
        for t, s in zip(self.terms, self._scalars):
            vals = s(x, xd, 0.0)
            if t.inertial:
                for _ in vals:
                    m += theta[i]
                    i += 1
            else:
                for v in vals:
                    f += theta[i] * v
                    i += 1
        return m, f

    def bounds(self) -> list[tuple[float, float]]:
        return [b for t in self.terms for b in t.bounds]

    def implausible(self, theta: Sequence[float]) -> list[str]:
        """Names of parameters outside their physically plausible bounds."""
        bad = []
        for name, (lo, hi), v in zip(self.param_names, self.bounds(), theta):
            if not (lo <= v <= hi) or not math.isfinite(v):
                bad.append(name)
        return bad

    def excitation(self) -> list[float]:
        return [e for t in self.terms for e in t.excitation]

    def by_name(self, theta: Sequence[float]) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.param_names, theta)}

    def units(self) -> dict[str, str]:
        return {p: u for t in self.terms for p, u in zip(t.params, t.units)}

    # ---- printing ----------------------------------------------------------
    def equation(self, theta: Sequence[float] | None = None, lhs: str = "f") -> str:
        """The model as an equation with units, e.g. ``f = 0.41 kg·ẍ + ...``."""
        parts = []
        i = 0
        for t in self.terms:
            for p, u, sym in zip(t.params, t.units, t.symbols):
                if theta is None:
                    parts.append(f"{p}·{sym}")
                else:
                    v = float(theta[i])
                    parts.append(f"{format_value(v)} {u}·{sym}")
                i += 1
        s = f"{lhs} = " + " + ".join(parts)
        return s.replace("+ -", "- ")


def format_value(v: float) -> str:
    """Three significant digits, no exponent for everyday magnitudes."""
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    a = abs(v)
    if 1e-3 <= a < 1e5:
        digits = max(0, 2 - int(math.floor(math.log10(a))))
        return f"{v:.{digits}f}"
    return f"{v:.3g}"


# ---------------------------------------------------------------------------
# registry

_FACTORIES: dict[str, Callable[..., Term]] = {}


def register(name: str):
    """Register a term factory under ``name`` (used by ``--effects-file``)."""

    def deco(fn):
        if not re.fullmatch(r"[a-z][a-z0-9_]*", name):
            raise ValueError(f"term name {name!r} must be lower_snake_case")
        _FACTORIES[name] = fn
        return fn

    return deco


def available_terms() -> list[str]:
    return sorted(_FACTORIES)


#: the longest term spec accepted: what one wire string carries (common.wire.MAX_TERM_LEN, kept equal by a test)
MAX_SPEC_LEN = 64

#: plausible range of a friction term's characteristic speed (v_s, v_c), m/s. Below 1e-6 m/s (1 µm/s, the encoder's
#: resolution per millisecond) tanh(ẋ/v) is a sign function the filters cannot resolve, and ẋ/v overflows float64 in
#: exp(-(ẋ/v)²) for v ~ 1e-300 (issue 13, item 1: the slave raised inside SALS); above 10 m/s, 40x the arm's speed
#: limit, the term is flat over every speed the arm reaches and cannot be identified.
SPEED_RANGE_M_S = (1e-6, 10.0)


def _check_speed(term_name: str, arg: str, v: float) -> None:
    lo, hi = SPEED_RANGE_M_S
    if not (lo <= v <= hi):
        raise ValueError(f"{term_name}: {arg} must be in [{lo:g}, {hi:g}] m/s, got {v!r}")


_SPEC_RE = re.compile(r"^\s*([a-z][a-z0-9_]*)\s*(?:\((.*)\))?\s*$")


def parse_spec(spec: str | Term) -> Term:
    """``"hunt_crossley(n=1.5)"`` -> Term. One-line ValueError on bad specs."""
    if isinstance(spec, Term):
        return spec
    if not isinstance(spec, str):
        raise ValueError(f"bad term spec {spec!r}: must be a string")
    if len(spec) > MAX_SPEC_LEN:
        # the wire carries at most MAX_SPEC_LEN characters per spec (common.wire.MAX_TERM_LEN): a longer one could
        # be validated here and then fail to encode inside a node's loop (issue 13, item 8)
        raise ValueError(f"bad term spec {spec[:20]!r}...: {len(spec)} characters, at most {MAX_SPEC_LEN}")
    m = _SPEC_RE.match(spec)
    if not m:
        raise ValueError(f"bad term spec {spec!r}: expected name or name(arg=value, ...)")
    name, argtxt = m.group(1), m.group(2)
    if name not in _FACTORIES:
        raise ValueError(f"unknown term {name!r}; known: {', '.join(available_terms())}")
    kwargs: dict[str, float] = {}
    if argtxt:
        for part in argtxt.split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise ValueError(f"bad term spec {spec!r}: argument {part.strip()!r} is not name=value")
            k, v = part.split("=", 1)
            try:
                val = float(v)
            except ValueError:
                raise ValueError(f"bad term spec {spec!r}: {k.strip()} must be a number, got {v.strip()!r}") from None
            if not math.isfinite(val):  # nan compares False with every bound a factory checks (issue 13, item 1)
                raise ValueError(f"bad term spec {spec!r}: {k.strip()} must be finite, got {v.strip()!r}")
            kwargs[k.strip()] = val
    try:
        t = _FACTORIES[name](**kwargs)
    except TypeError as e:
        raise ValueError(f"bad term spec {spec!r}: {e}") from None
    return t


def term(spec: str) -> Term:
    return parse_spec(spec)


def _spec(name: str, **args) -> str:
    if not args:
        return name
    return name + "(" + ", ".join(f"{k}={v:g}" for k, v in args.items()) + ")"


INF = math.inf

# ---------------------------------------------------------------------------
# base terms, eq. (2)/(3)


@register("mass")
def _mass() -> Term:
    return Term(
        name="mass", params=("mass",), units=("kg",), symbols=("ẍ",),
        meaning="inertia of the environment object moving with the tool (m_e, eq. 2)",
        regressor=lambda x, xd, xdd: xdd,
        scalar=lambda x, xd, xdd: (xdd,),
        bounds=((0.0, INF),), inertial=True, excitation=(0.02,), depth_free=True,  # m/s²
    )


@register("damping")
def _damping() -> Term:
    return Term(
        name="damping", params=("damping",), units=("N·s/m",), symbols=("ẋ",),
        meaning="viscous damping of the environment (b_e, eq. 2)",
        regressor=lambda x, xd, xdd: xd,
        scalar=lambda x, xd, xdd: (xd,),
        bounds=((0.0, INF),), excitation=(0.002,), depth_free=True,  # m/s
    )


@register("stiffness")
def _stiffness() -> Term:
    return Term(
        name="stiffness", params=("stiffness",), units=("N/m",), symbols=("x",),
        meaning="linear spring of the environment (k_e, eq. 2)",
        regressor=lambda x, xd, xdd: x,
        scalar=lambda x, xd, xdd: (x,),
        bounds=((0.0, INF),), excitation=(0.001,),  # m
    )


BASE_TERMS = ("mass", "damping", "stiffness")

# ---------------------------------------------------------------------------
# effects the simulator can hide and the diagnosis can add


@register("coulomb")
def _coulomb(v_s: float = 0.002) -> Term:
    """Coulomb friction F_c·sign(ẋ), smoothed as tanh(ẋ/v_s)."""
    if v_s <= 0:
        raise ValueError("coulomb: v_s must be > 0")
    _check_speed("coulomb", "v_s", v_s)
    return Term(
        name="coulomb", params=("coulomb",), units=("N",), symbols=(f"tanh(ẋ/{v_s:g})",),
        meaning="dry (Coulomb) friction of the object, opposing motion; shows at velocity reversals",
        regressor=lambda x, xd, xdd: smooth_sign(xd, v_s),
        scalar=lambda x, xd, xdd: (math.tanh(xd / v_s),),
        bounds=((0.0, INF),), spec=_spec("coulomb", v_s=v_s) if v_s != 0.002 else "coulomb", args={"v_s": v_s},
        depth_free=True,
    )


def smooth_sign(xd, v):
    """tanh(ẋ/v): a sign smoothed over speeds ≲ v (the reversal of coulomb and stribeck)."""
    return np.tanh(xd / v)


def stribeck_decay(xd, v_s):
    """exp(-(ẋ/v_s)²): how stribeck's extra static friction fades with speed."""
    return np.exp(-(xd / v_s) ** 2)


@register("stribeck")
def _stribeck(v_s: float = 0.01, v_c: float = 0.002) -> Term:
    """Stribeck friction: extra static friction decaying with speed, exp(-(ẋ/v_s)²)·tanh(ẋ/v_c)."""
    if v_s <= 0 or v_c <= 0:
        raise ValueError("stribeck: v_s and v_c must be > 0")
    _check_speed("stribeck", "v_s", v_s)
    _check_speed("stribeck", "v_c", v_c)
    return Term(
        name="stribeck", params=("stribeck",), units=("N",), symbols=(f"exp(-(ẋ/{v_s:g})²)·tanh(ẋ/{v_c:g})",),
        meaning="static friction above the Coulomb level that fades with speed (Stribeck effect)",
        regressor=lambda x, xd, xdd: stribeck_decay(xd, v_s) * smooth_sign(xd, v_c),
        scalar=lambda x, xd, xdd: (math.exp(-(xd / v_s) ** 2) * math.tanh(xd / v_c),),
        bounds=((0.0, INF),), spec=_spec("stribeck", v_s=v_s, v_c=v_c) if (v_s, v_c) != (0.01, 0.002) else "stribeck",
        args={"v_s": v_s, "v_c": v_c}, depth_free=True,
    )


def _pos_pow(x, n):
    return np.power(np.maximum(x, 0.0), n)


def _hc_columns(x, xd, n):
    p = _pos_pow(x, n)   # once for both columns (the power is most of a hunt_crossley search's time)
    return np.column_stack([p, p * xd])


@register("hunt_crossley")
def _hunt_crossley(n: float = 1.5) -> Term:
    """Hunt–Crossley contact force k·xⁿ + λ·xⁿ·ẋ (replaces a linear spring-damper)."""
    if not (0.5 <= n <= 4.0):
        raise ValueError(f"hunt_crossley: n must be in [0.5, 4], got {n}")

    def sc(x, xd, xdd):
        p = x ** n if x > 0 else 0.0
        return (p, p * xd)

    return Term(
        name="hunt_crossley", params=("hc_k", "hc_lambda"), units=(f"N/m^{n:g}", f"N·s/m^{n + 1:g}"),
        symbols=(f"x^{n:g}", f"x^{n:g}·ẋ"),
        meaning="Hunt–Crossley contact: stiffness and damping that grow with penetration (soft, nonlinear contact)",
        regressor=lambda x, xd, xdd: _hc_columns(x, xd, n),
        scalar=sc, bounds=((0.0, INF), (0.0, INF)), spec=_spec("hunt_crossley", n=float(n)), args={"n": float(n)},
    )


@register("cubic_stiffness")
def _cubic_stiffness() -> Term:
    return Term(
        name="cubic_stiffness", params=("k3",), units=("N/m³",), symbols=("x³",),
        meaning="hardening spring: stiffness that grows with deflection (k3·x³)",
        regressor=lambda x, xd, xdd: x ** 3,
        scalar=lambda x, xd, xdd: (x * x * x,),
        bounds=((0.0, INF),),
    )


@register("quadratic_damping")
def _quadratic_damping() -> Term:
    return Term(
        name="quadratic_damping", params=("c2",), units=("N·s²/m²",), symbols=("ẋ|ẋ|",),
        meaning="drag that grows with the square of speed (fluid or turbulent damping, c·ẋ|ẋ|)",
        regressor=lambda x, xd, xdd: xd * np.abs(xd),
        scalar=lambda x, xd, xdd: (xd * abs(xd),),
        bounds=((0.0, INF),), depth_free=True,
    )


@register("preload")
def _preload() -> Term:
    return Term(
        name="preload", params=("preload",), units=("N",), symbols=("1",),
        meaning="constant force step at contact (pre-loaded spring, or a contact position that is off)",
        regressor=lambda x, xd, xdd: np.ones_like(x),
        scalar=lambda x, xd, xdd: (1.0,),
        bounds=((-INF, INF),), depth_free=True,
    )
