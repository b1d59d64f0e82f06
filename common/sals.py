"""Sliding average least squares (SALS), paper section 3.2, eqs. (2)-(10).

The environment is a mass-damper-spring, eq. (2)::

    f_c = m_e * xdd_e + b_e * xd_e + k_e * x_e

and its parameters are the least-squares fit, eqs. (4)-(6), over the last
``N`` samples only (the "sliding average", eq. (7))::

    theta(t) = A(t)^-1 C(t),  t >= N                                  # eq. (8)
    A(t) = sum_{i=t-N+1..t} row(i) row(i)^T                           # eq. (7)
    C(t) = sum_{i=t-N+1..t} row(i) f_c(i)                             # eq. (7)

with ``row = (xdd_e, xd_e, x_e)`` for the paper's model (``theta = (m_e, b_e,
k_e)``).  The sums are kept up to date by adding the newest sample and
subtracting the one leaving the window, eqs. (9)-(10), so one update costs
O(p^2) whatever ``N`` is.  The class works for any number of regressor
columns ``p``; the paper's case is ``p = 3`` (:func:`paper_row`).

Units: the caller chooses them; the docstrings assume SI (x in m, xd in m/s,
xdd in m/s^2, f in N, so theta is in kg, N*s/m, N/m).

Numerics (why the running sums do not drift):

* Every running sum is a compensated sum: a float ``s`` plus an error term
  ``e`` fed by the exact rounding error of each addition and subtraction
  (Knuth's branch-free TwoSum; the same accuracy as Neumaier's variant of
  Kahan summation, and cheaper in CPython because it needs no ``abs``).
  ``s + e`` equals the exact sum of the (rounded) products up to
  ~eps*|sum| + n*eps^2*(sum of |terms| seen), so cancellation -- a large
  transient leaving the window, a cross term falling back towards 0 --
  leaves no residue.  Measured: bit-exact (0 ulp) after 10^6 updates with
  no re-summation at all.
* The same rounded product ``z_i * z_j`` that was added is subtracted later
  (recomputed from the stored row; IEEE multiplication is deterministic),
  so no per-product rounding survives the window either.
* The window's rows and forces live in a preallocated numpy ring buffer.
  Every ``resum_every`` updates (default :func:`default_resum_period`, ten
  windows) the sums are recomputed from it exactly (``math.fsum``, kept as
  rounded sum + rounded remainder), which caps the second-order term above.
  That is O(N p^2) once per >= N updates, amortised O(p^2); it is a latency
  spike of ~0.5 us * N (5 ms at N = 10^4); pass ``resum_every=0`` and call
  :meth:`SlidingLeastSquares.resum` yourself to place it.
* Inputs are checked before anything changes: NaN/inf, and samples whose
  norm could make a window sum overflow, raise ``ValueError``.

Two update paths, chosen by ``n_terms``: plain Python float arithmetic on
lists (fastest for small p: about 4-5 us per update at p = 3) and numpy
vector arithmetic (a ~7-10 us floor that grows slowly with p; about equal
at p = 6, faster above).  Both perform the same IEEE operations in the same order and
give bit-identical sums.  ``bench/bench_sals.py`` measures the crossover.

Conditioning: ``estimate()`` equilibrates A by its diagonal (column scaling,
``As = D A D`` with ``D = diag(A)^-1/2``), which removes the effect of the
very different column scales (xdd ~ 1 m/s^2 vs x ~ 0.01 m), then refuses
estimates whose equilibrated 2-norm condition number exceeds ``cond_limit``
(holding still, no contact, a single sinusoid, ...).

No clock, no I/O, no threads: one owner calls ``update`` once per sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np

__all__ = [
    "NONNEGATIVE_TERMS",
    "PAPER_TERMS",
    "PYTHON_PATH_MAX_TERMS",
    "RawWindow",
    "SlidingLeastSquares",
    "SumBuild",
    "default_resum_period",
    "paper_row",
    "paper_rows",
    "plausibility",
]

#: Parameter names of eq. (2)/(3), in the order of :func:`paper_row`.
PAPER_TERMS: tuple[str, ...] = ("m_e", "b_e", "k_e")

#: Names whose estimates must not be negative (mass, damping, stiffness).
NONNEGATIVE_TERMS: frozenset[str] = frozenset(PAPER_TERMS)

#: Largest ``n_terms`` that uses the pure-Python update path; above it the
#: numpy path is faster (measured: about equal at p = 6, bench/bench_sals.py).
PYTHON_PATH_MAX_TERMS = 5


def default_resum_period(window: int) -> int:
    """Default ``resum_every``: ``max(10 * window, 10_000)`` updates.

    The compensated sums alone stay exact to ~1 ulp over 10^6 updates
    (tests/core/test_sals.py); the re-summation only caps the second-order error
    term, ~(updates since the last one)^2 * eps^2 * max|term|, at < 1e-21 of
    one term.  Ten windows keep its amortised cost < 0.1 us per update (one
    re-summation costs ~0.5 us * N, docs/performance.md); a whole window
    would cost ~0.5 us per update, 10 % of the update itself.
    """
    return max(10 * int(window), 10_000)


def paper_row(x_m: float, xd_m_s: float, xdd_m_s2: float) -> tuple[float, float, float]:
    """Regressor row of eq. (3) for one sample: ``(xdd, xd, x)`` -> (m_e, b_e, k_e)."""
    return (xdd_m_s2, xd_m_s, x_m)


def paper_rows(x_m: np.ndarray, xd_m_s: np.ndarray, xdd_m_s2: np.ndarray) -> np.ndarray:
    """Regressor matrix of eq. (3) for arrays of samples, shape (n, 3)."""
    return np.column_stack((xdd_m_s2, xd_m_s, x_m)).astype(float, copy=False)


def _fmt(x: float) -> str:
    """Short float for messages: 3.2e12, 1e10, 12."""
    if math.isinf(x):
        return "inf"
    s = f"{x:.2g}"
    if "e" in s:
        mant, exp = s.split("e")
        s = f"{mant}e{int(exp)}"
    return s


def plausibility(
    names: Sequence[str],
    theta: Iterable[float],
    nonneg_names: Iterable[str] = NONNEGATIVE_TERMS,
) -> list[str]:
    """Flags for physically implausible parameter values (empty list: plausible).

    A parameter is flagged when it is not finite, or when its name is in
    ``nonneg_names`` (default: m_e, b_e, k_e) and its value is negative: a
    passive environment has no negative mass, damping or stiffness.
    """
    values = [float(v) for v in theta]
    if len(values) != len(names):
        raise ValueError(f"{len(names)} names for {len(values)} parameters")
    nonneg = frozenset(nonneg_names)
    flags = []
    for name, value in zip(names, values):
        if not math.isfinite(value):
            flags.append(f"{name} = {value} is not finite")
        elif value < 0.0 and name in nonneg:
            flags.append(f"{name} = {value:.4g} is negative (must be >= 0)")
    return flags


class SlidingLeastSquares:
    """Least squares over a sliding window of ``window`` samples, eqs. (6)-(10).

    ``update(row, f)`` adds one sample (O(p^2)); ``estimate()`` solves eq. (8).

    Parameters
    ----------
    n_terms:
        Number of regressor columns ``p`` (3 for the paper's m_e, b_e, k_e).
    window:
        ``N``, the number of most recent samples the sums cover (>= 1).
    cond_limit:
        Largest accepted 2-norm condition number of the equilibrated A.
    resum_every:
        Recompute the sums exactly from the ring buffer every this many
        updates.  ``None`` (default): :func:`default_resum_period`.  ``0``:
        never automatically (compensated summation only; call ``resum()``).
    min_samples:
        Fewest samples in the window for an estimate (default: ``window``,
        i.e. ``t >= N`` as in eq. (8)).  Must be in ``1..window``.
    """

    __slots__ = (
        "_p",
        "_window",
        "_cond_limit",
        "_min_samples",
        "_resum_every",
        "_resum_arg",
        "_pairs",
        "_I",
        "_J",
        "_gram_index",
        "_diag_index",
        "_python_path",
        "_ring",
        "_max_norm",
        "_head",
        "_count",
        "_n_updates",
        "_since_resum",
        "_s",
        "_e",
        "_version",
        "_analysed_version",
        "_analysis",
        "_estimated_version",
        "_theta",
        "_last_valid",
        "reason",
    )

    def __init__(
        self,
        n_terms: int,
        window: int,
        *,
        cond_limit: float = 1e10,
        resum_every: int | None = None,
        min_samples: int | None = None,
    ) -> None:
        if int(n_terms) != n_terms or n_terms < 1:
            raise ValueError(f"n_terms must be a positive integer, got {n_terms!r}")
        if int(window) != window or window < 1:
            raise ValueError(f"window must be a positive integer, got {window!r}")
        if not cond_limit >= 1.0:
            raise ValueError(f"cond_limit must be >= 1, got {cond_limit!r}")
        if min_samples is None:
            min_samples = window
        if int(min_samples) != min_samples or not 1 <= min_samples <= window:
            raise ValueError(f"min_samples must be in 1..{window}, got {min_samples!r}")
        if resum_every is not None and (int(resum_every) != resum_every or resum_every < 0):
            raise ValueError(f"resum_every must be None or an integer >= 0, got {resum_every!r}")
        p = int(n_terms)
        self._p = p
        self._window = int(window)
        self._cond_limit = float(cond_limit)
        self._min_samples = int(min_samples)
        self._resum_every = (
            default_resum_period(window) if resum_every is None else int(resum_every)
        )
        # The sums are the upper triangle of the augmented Gram matrix of
        # z = (row, f): A = G[:p, :p] (eq. 9), C = G[:p, p] (eq. 10) and
        # G[p, p] = sum f^2 (for the residual variance).
        self._pairs = [(i, j) for i in range(p + 1) for j in range(i, p + 1)]
        self._I = np.array([i for i, _ in self._pairs], dtype=np.intp)
        self._J = np.array([j for _, j in self._pairs], dtype=np.intp)
        gi = np.empty((p + 1, p + 1), dtype=np.intp)
        for k, (i, j) in enumerate(self._pairs):
            gi[i, j] = gi[j, i] = k
        self._gram_index = gi
        self._diag_index = gi.diagonal()[:p].copy()
        self._python_path = p <= PYTHON_PATH_MAX_TERMS
        self._ring = np.zeros((self._window, p + 1))  # rows | f, preallocated
        # |(row, f)| <= max_norm keeps every window sum below 1e300 (no overflow)
        self._max_norm = math.sqrt(1e300 / self._window)
        self._resum_arg = resum_every if resum_every is None else int(resum_every)
        self._last_valid: np.ndarray | None = None
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget all samples, sums and estimates (including ``last_valid``)."""
        self._ring.fill(0.0)
        self._head = 0  # next slot to write; the oldest sample once full
        self._count = 0
        self._n_updates = 0
        self._since_resum = 0
        m = len(self._pairs)
        if self._python_path:
            self._s: list[float] | np.ndarray = [0.0] * m
            self._e: list[float] | np.ndarray = [0.0] * m
        else:
            self._s = np.zeros(m)
            self._e = np.zeros(m)
        self._version = 0
        self._analysed_version = -1
        self._analysis = None
        self._estimated_version = -1
        self._theta: np.ndarray | None = None
        self._last_valid = None
        self.reason = "not estimated yet"

    @property
    def n_terms(self) -> int:
        """Number of regressor columns p."""
        return self._p

    @property
    def window(self) -> int:
        """Window length N (samples)."""
        return self._window

    @property
    def min_samples(self) -> int:
        """Fewest samples in the window for an estimate."""
        return self._min_samples

    @property
    def cond_limit(self) -> float:
        """Largest accepted condition number of the equilibrated A."""
        return self._cond_limit

    @property
    def n_samples(self) -> int:
        """Samples currently in the window, ``min(n_updates, window)``."""
        return self._count

    @property
    def n_updates(self) -> int:
        """Samples accepted since construction or ``reset()``."""
        return self._n_updates

    @property
    def last_valid(self) -> np.ndarray | None:
        """The most recent estimate that passed all checks (read-only array)."""
        return self._last_valid

    # ----------------------------------------------------------------- update

    def update(self, row: Sequence[float], f: float) -> None:
        """Add one sample: regressor ``row`` (p values) and force ``f`` [N].

        The sample leaving the window is subtracted, eqs. (9)-(10).  A row of
        the wrong length, any NaN/inf, or a value so large (> ~1e148) that
        the sums could overflow raises ``ValueError`` before anything changes.
        """
        if not self._python_path:
            self._update_numpy(row, f)
            return
        # Pure-Python path (small p): float arithmetic on lists.
        z = [float(v) for v in row]
        if len(z) != self._p:
            raise ValueError(f"row has {len(z)} values, expected n_terms = {self._p}")
        z.append(float(f))
        if not math.hypot(*z) <= self._max_norm:  # False for NaN and inf too
            raise ValueError(self._rejection(z))
        pairs = self._pairs
        new = [z[i] * z[j] for i, j in pairs]
        k = self._head
        ring = self._ring
        s = self._s
        e = self._e
        if self._count == self._window:
            o = ring[k].tolist()
            old = [-(o[i] * o[j]) for i, j in pairs]
            ring[k] = z
            for q in range(len(new)):
                a = s[q]
                x = new[q]
                t = a + x  # eq. (9)/(10): + newest sample
                w = t - a
                c = e[q] + ((a - (t - w)) + (x - w))  # TwoSum error
                y = old[q]
                u = t + y  # eq. (9)/(10): - sample leaving the window
                w = u - t
                e[q] = c + ((t - (u - w)) + (y - w))
                s[q] = u
        else:
            ring[k] = z
            self._count += 1
            for q in range(len(new)):
                a = s[q]
                x = new[q]
                t = a + x  # eqs. (9)/(10) while the window fills
                w = t - a
                e[q] += (a - (t - w)) + (x - w)
                s[q] = t
        k += 1
        self._head = 0 if k == self._window else k
        self._n_updates += 1
        self._version += 1
        if self._resum_every:
            self._since_resum += 1
            if self._since_resum >= self._resum_every:
                self.resum()

    def _update_numpy(self, row: Sequence[float], f: float) -> None:
        p = self._p
        r = np.asarray(row, dtype=float)
        if r.shape != (p,):
            raise ValueError(f"row has shape {r.shape}, expected ({p},)")
        z = np.empty(p + 1)
        z[:p] = r
        z[p] = float(f)
        if not math.hypot(*z.tolist()) <= self._max_norm:  # False for NaN and inf too
            raise ValueError(self._rejection(z.tolist()))
        new = z[self._I] * z[self._J]
        k = self._head
        a = self._s
        e = self._e
        t = a + new  # eq. (9)/(10): + newest sample
        w = t - a
        e += (a - (t - w)) + (new - w)
        if self._count == self._window:
            o = self._ring[k]
            y = -(o[self._I] * o[self._J])
            u = t + y  # eq. (9)/(10): - sample leaving the window
            w = u - t
            e += (t - (u - w)) + (y - w)
            t = u
        else:
            self._count += 1
        self._s = t
        self._ring[k] = z
        k += 1
        self._head = 0 if k == self._window else k
        self._n_updates += 1
        self._version += 1
        if self._resum_every:
            self._since_resum += 1
            if self._since_resum >= self._resum_every:
                self.resum()

    def _rejection(self, z: list[float]) -> str:
        row, f = z[:-1], z[-1]
        if all(math.isfinite(v) for v in z):
            what = f"too large (|(row, f)| > {self._max_norm:.3g}, the sums would overflow)"
        else:
            what = "non-finite"
        return f"{what} sample rejected, sums unchanged: row={row}, f={f}"

    def resum(self) -> None:
        """Recompute all sums exactly from the ring buffer; O(N p^2).

        Each sum is stored as the correctly rounded ``math.fsum`` of its
        products plus the (rounded) remainder, so the pair keeps the exact
        value to ~eps^2, as the compensated running sums do; storing the
        rounded sum alone would leave an error of 0.5 ulp of the sum *now*,
        which becomes large relative to a cross-term that later cancels
        towards zero.  Called automatically every ``resum_every`` updates.
        """
        SumBuild(self).step()

    # ----------------------------------------------------------- construction

    @classmethod
    def from_samples(cls, rows, f, window: int, **kwargs) -> "SlidingLeastSquares":
        """Build the state reached by ``update(rows[i], f[i])`` for all i, at once
        (``rows`` (n, p), ``f`` (n,), as :meth:`build_from_samples` takes them).

        Only the last ``window`` samples are kept; the sums are formed exactly
        (``math.fsum``).  ``kwargs`` go to the constructor.
        """
        build = cls.build_from_samples(rows, f, window, **kwargs)
        build.step()
        return build.result

    @classmethod
    def build_from_samples(
        cls,
        rows: np.ndarray | Sequence[Sequence[float]],
        f: np.ndarray | Sequence[float],
        window: int,
        **kwargs,
    ) -> "SumBuild":
        """:meth:`from_samples` a few sums at a time: the samples are checked
        and stored now, the exact sums formed by :meth:`SumBuild.step` (a
        servo thread spreads them over its periods; O(N) per sum)."""
        z_rows = np.asarray(rows, dtype=float)
        z_f = np.asarray(f, dtype=float)
        if z_rows.ndim != 2 or z_f.shape != (z_rows.shape[0],):
            raise ValueError(
                f"rows must be (n, p) and f (n,), got {z_rows.shape} and {z_f.shape}"
            )
        bad = ~(np.isfinite(z_rows).all(axis=1) & np.isfinite(z_f))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"non-finite sample {i} rejected: row={z_rows[i].tolist()}, f={z_f[i]}"
            )
        n, p = z_rows.shape
        obj = cls(p, window, **kwargs)
        with np.errstate(over="ignore"):  # an overflowing norm is rejected below
            norms = np.hypot(np.linalg.norm(z_rows, axis=1), z_f)
        if n and not norms.max() <= obj._max_norm:
            i = int(np.argmax(norms))
            raise ValueError(
                f"sample {i} too large (|(row, f)| > {obj._max_norm:.3g}, the sums would overflow)"
            )
        keep = min(n, obj._window)
        obj._ring[:keep, :p] = z_rows[n - keep :]
        obj._ring[:keep, p] = z_f[n - keep :]
        obj._count = keep
        obj._head = keep % obj._window
        obj._n_updates = n
        return SumBuild(obj)

    @classmethod
    def from_raw(
        cls,
        raw: "RawWindow",
        rows_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
        window: int | None = None,
        **kwargs,
    ) -> "SlidingLeastSquares":
        """Sums for the regressor columns ``rows_fn(x, xd, xdd) -> (n, p)``
        formed at once from the raw samples in ``raw`` (window defaults to
        ``raw.window``)."""
        x, xd, xdd, f = raw.samples()
        rows = np.asarray(rows_fn(x, xd, xdd), dtype=float).reshape(len(f), -1)
        return cls.from_samples(rows, f, raw.window if window is None else window, **kwargs)

    def rebuild(
        self,
        raw: "RawWindow",
        rows_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    ) -> "SlidingLeastSquares":
        """A new estimator with this one's settings (window, cond_limit,
        min_samples, resum_every) for a NEW set of regressor columns, formed
        at once from the raw samples in ``raw``."""
        return SlidingLeastSquares.from_raw(
            raw,
            rows_fn,
            window=self._window,
            cond_limit=self._cond_limit,
            min_samples=self._min_samples,
            resum_every=self._resum_arg,
        )

    # --------------------------------------------------------------- estimate

    def normal_equations(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Copies of the window's A (p x p), C (p,) and sum f^2, eqs. (7)/(9)/(10)."""
        g = self._gram()
        p = self._p
        return g[:p, :p].copy(), g[:p, p].copy(), float(g[p, p])

    def _gram(self) -> np.ndarray:
        sums = np.add(self._s, self._e)  # compensated value s + e
        return sums[self._gram_index]

    def _analyse(self):
        """Equilibrate A and decompose it; cached until the next update.

        Returns ``(why_singular | None, d_inv_sqrt, lam, vecs, cond, gram)``.
        """
        if self._analysed_version == self._version:
            return self._analysis
        p = self._p
        sums = np.add(self._s, self._e)  # compensated value s + e
        g = sums[self._gram_index]
        diag = sums[self._diag_index]
        if not diag.min() > 0.0:
            col = int(np.argmin(diag))
            result = (f"singular (no excitation in column {col})", None, None, None, math.inf, g)
        else:
            d = 1.0 / np.sqrt(diag)
            a_eq = g[:p, :p] * d * d[:, None]  # column equilibration D A D
            lam, vecs = np.linalg.eigh(a_eq)
            lo = float(lam[0])
            cond = float(lam[-1]) / lo if lo > 0.0 else math.inf
            why = "singular (cond inf)" if math.isinf(cond) else None
            result = (why, d, lam, vecs, cond, g)
        self._analysis = result
        self._analysed_version = self._version
        return result

    def condition_number(self) -> float:
        """2-norm condition number of the equilibrated A (inf if singular)."""
        return self._analyse()[4]

    def estimate(self) -> np.ndarray | None:
        """Parameter vector theta = A^-1 C, eq. (8), or ``None``.

        ``None`` while the window holds fewer than ``min_samples`` samples or
        A is singular / worse conditioned than ``cond_limit``; ``reason`` then
        says why and ``last_valid`` keeps the previous good estimate.  The
        returned array is read-only.
        """
        if self._estimated_version == self._version:
            return self._theta
        self._estimated_version = self._version
        self._theta = None
        n = self._count
        if n < self._min_samples:
            self.reason = f"too few samples ({n} < {self._min_samples})"
            return None
        why, d, lam, vecs, cond, g = self._analyse()
        if why is not None:
            self.reason = why
            return None
        if not cond <= self._cond_limit:
            self.reason = f"ill-conditioned (cond {_fmt(cond)} > {_fmt(self._cond_limit)})"
            return None
        c_eq = d * g[: self._p, self._p]
        theta = d * (vecs @ ((vecs.T @ c_eq) / lam))  # eq. (8) in scaled form
        if not np.isfinite(theta).all():
            self.reason = "non-finite solution"
            return None
        theta.setflags(write=False)
        self._theta = theta
        self._last_valid = theta
        self.reason = "ok"
        return theta

    def standard_errors(self) -> np.ndarray | None:
        """Per-parameter standard errors of the current estimate, or ``None``.

        sigma^2 = (sum f^2 - theta^T C) / (n - p), se_i = sqrt(sigma^2 (A^-1)_ii).
        ``None`` without a current valid estimate or with n <= p.  The
        residual is a difference of two sums; when it is below ~1e-13 of
        sum f^2 (noise-free data) it is rounding noise, clamped at 0.
        """
        theta = self.estimate()
        n, p = self._count, self._p
        if theta is None or n <= p:
            return None
        _, d, lam, vecs, _, g = self._analyse()
        c = g[:p, p]
        rss = math.fsum([float(g[p, p]), *(-(theta * c)).tolist()])
        var = max(rss, 0.0) / (n - p)
        inv_diag = d * d * ((vecs * vecs) / lam).sum(axis=1)  # diag(A^-1)
        return np.sqrt(var * inv_diag)

    def implausible(
        self, names: Sequence[str], nonneg_names: Iterable[str] = NONNEGATIVE_TERMS
    ) -> list[str]:
        """:func:`plausibility` flags for ``last_valid`` ([] if there is none)."""
        if len(names) != self._p:
            raise ValueError(f"{len(names)} names for {self._p} parameters")
        if self._last_valid is None:
            return []
        return plausibility(names, self._last_valid, nonneg_names)


class SumBuild:
    """The exact window sums of a :class:`SlidingLeastSquares` formed from its
    ring buffer, a few at a time (``resum``, ``from_samples``).

    Each sum is the correctly rounded ``math.fsum`` of its products plus the
    rounded remainder (see :meth:`SlidingLeastSquares.resum`); the sums are
    installed together when the last one is formed, so the estimator is
    never seen with a mix of old and new sums. The ring must not change
    while a build is under way: ``result`` is the estimator, once ``done``.
    """

    __slots__ = ("_obj", "_next", "_sums", "_rests")

    def __init__(self, obj: SlidingLeastSquares) -> None:
        self._obj = obj
        self._next = 0
        self._sums: list[float] = []
        self._rests: list[float] = []

    @property
    def done(self) -> bool:
        return self._next >= len(self._obj._pairs)

    @property
    def n_samples(self) -> int:
        """Samples each sum runs over (its cost, O(n) per sum)."""
        return self._obj._count

    @property
    def result(self) -> SlidingLeastSquares:
        if not self.done:
            raise RuntimeError("the sums are not formed yet: call step() until it returns True")
        return self._obj

    def step(self, max_sums: int | None = None) -> bool:
        """Form up to ``max_sums`` more sums (all that are left: None); True once all are formed."""
        obj = self._obj
        pairs = obj._pairs
        if self.done:
            return True
        stop = len(pairs) if max_sums is None else min(len(pairs), self._next + max(1, int(max_sums)))
        z = obj._ring[: obj._count]
        for i, j in pairs[self._next:stop]:
            terms = (z[:, i] * z[:, j]).tolist()
            total = math.fsum(terms)
            terms.append(-total)
            self._sums.append(total)
            self._rests.append(math.fsum(terms))
        self._next = stop
        if not self.done:
            return False
        if obj._python_path:
            obj._s = self._sums
            obj._e = self._rests
        else:
            obj._s = np.array(self._sums)
            obj._e = np.array(self._rests)
        obj._since_resum = 0
        obj._version += 1
        return True


class RawWindow:
    """Ring of the last ``window`` raw samples (x [m], xd [m/s], xdd [m/s^2], f [N]).

    Optional companion of :class:`SlidingLeastSquares`: keeping the raw
    samples lets a caller form the sums for a different set of regressor
    columns at once (:meth:`SlidingLeastSquares.from_raw` / ``rebuild``).
    """

    __slots__ = ("_ring", "_head", "_count")

    def __init__(self, window: int) -> None:
        if int(window) != window or window < 1:
            raise ValueError(f"window must be a positive integer, got {window!r}")
        self._ring = np.zeros((int(window), 4))
        self._head = 0
        self._count = 0

    @property
    def window(self) -> int:
        """Capacity N (samples)."""
        return self._ring.shape[0]

    def __len__(self) -> int:
        return self._count

    def append(self, x_m: float, xd_m_s: float, xdd_m_s2: float, f_N: float) -> None:
        """Store one sample, dropping the oldest once full; NaN/inf raise ValueError."""
        sample = (float(x_m), float(xd_m_s), float(xdd_m_s2), float(f_N))
        if not math.isfinite(sum(sample)):
            raise ValueError(f"non-finite raw sample rejected: (x, xd, xdd, f)={sample}")
        k = self._head
        self._ring[k] = sample
        k += 1
        self._head = 0 if k == self._ring.shape[0] else k
        if self._count < self._ring.shape[0]:
            self._count += 1

    def clear(self) -> None:
        """Forget all samples."""
        self._head = 0
        self._count = 0

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (x, xd, xdd, f), oldest first, each of shape (len(self),)."""
        if self._count < self._ring.shape[0]:
            z = self._ring[: self._count].copy()
        else:
            z = np.roll(self._ring, -self._head, axis=0)
        return z[:, 0], z[:, 1], z[:, 2], z[:, 3]
