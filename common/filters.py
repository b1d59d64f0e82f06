"""Causal derivative filters for on-line identification on encoder data.

SALS (eqs. 6-10) needs ẋ_e and ẍ_e, but the slave measures only a quantised
position x_e. Differencing quantised data twice is hopeless (one encoder count
of 1 µm at 1 kHz gives ẍ steps of 1 m/s²), so we use a *state-variable filter*:
the critically damped second-order low-pass

    H(s) = ω² / (s + ω)²

whose states are the filtered position y, its derivative ẏ and (from the state
equation) ÿ. The filter is causal and cheap (a 2-state update per sample,
discretised exactly for a zero-order-hold input).

Its lag is the price: the group delay at low frequency is 2/ω (16 ms at the
default 20 Hz corner, plus one sample for the central differences). A lagged ẋ and ẍ paired with an unlagged force biases
the least-squares estimates (the damping absorbs part of the stiffness, the
mass goes negative). The cure used here is *matched filtering*: the measured
force is passed through the same H(s). Because eq. (2) is linear and H is
linear and time invariant, H·f = m·H·ẍ + b·H·ẋ + k·H·x exactly, so the lag
cancels out of the regression while the noise is still filtered.
``tests/core/test_filters.py`` shows both estimates side by side.

Noise gain: for white measurement noise of standard deviation σ sampled at
``dt``, the filtered outputs have standard deviations ``σ·g`` with
``g = noise_gain(cutoff_hz, dt)`` (returned for y, ẏ, ÿ of the matched
filter). At 20 Hz and 1 kHz: g ≈ (0.18, 20 /s, 1.0e4 /s²); see
``docs/performance.md`` and the test for the measured values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["StateVariableFilter", "VelocityFilter", "MatchedDerivativeFilter", "noise_gain", "filter_series"]


def _coefficients(omega: float, dt: float):
    # exact discretisation of [y, ẏ]' = A [y, ẏ] + B u,  A = [[0, 1], [-ω², -2ω]], B = [0, ω²]
    e = math.exp(-omega * dt)
    wt = omega * dt
    a11, a12 = e * (1.0 + wt), e * dt
    a21, a22 = -e * omega * omega * dt, e * (1.0 - wt)
    b1 = 1.0 - e * (1.0 + wt)
    b2 = omega * omega * dt * e
    return a11, a12, a21, a22, b1, b2


class StateVariableFilter:
    """H(s) = ω²/(s+ω)²: returns (y, ẏ, ÿ) for each new input sample u.

    ``step(u)`` uses the state *before* the update with the new input for ÿ, so
    all three outputs refer to the same instant.
    """

    __slots__ = ("omega", "dt", "y", "yd", "_c", "_primed")

    def __init__(self, cutoff_hz: float, dt: float):
        if cutoff_hz <= 0 or dt <= 0:
            raise ValueError(f"filter needs cutoff_hz > 0 and dt > 0, got {cutoff_hz}, {dt}")
        if cutoff_hz * dt >= 0.5:
            raise ValueError(f"filter corner {cutoff_hz} Hz is above Nyquist for dt = {dt} s")
        self.omega = 2.0 * math.pi * cutoff_hz
        self.dt = dt
        self._c = _coefficients(self.omega, dt)
        self.y = 0.0
        self.yd = 0.0
        self._primed = False

    @property
    def lag_s(self) -> float:
        """Low-frequency group delay of H(s): 2/ω."""
        return 2.0 / self.omega

    def reset(self, u: float | None = None) -> None:
        self._primed = u is not None
        self.y = 0.0 if u is None else float(u)
        self.yd = 0.0

    def step(self, u: float) -> tuple[float, float, float]:
        if not self._primed:
            self.y = u
            self.yd = 0.0
            self._primed = True
        a11, a12, a21, a22, b1, b2 = self._c
        y, yd = self.y, self.yd
        self.y = a11 * y + a12 * yd + b1 * u
        self.yd = a21 * y + a22 * yd + b2 * u
        w = self.omega
        ydd = w * w * (u - self.y) - 2.0 * w * self.yd
        return self.y, self.yd, ydd


class VelocityFilter:
    """Velocity from encoder samples: H(s) low-pass, then a backward difference.

    Exact for a ramp (unlike ẏ of a zero-order-hold filter, which reads a few per
    cent low between input steps); lag 2/ω. Used by the servo law on both arms.
    """

    __slots__ = ("_f", "_prev", "_inv_dt")

    def __init__(self, cutoff_hz: float, dt: float):
        self._f = StateVariableFilter(cutoff_hz, dt)
        self._prev: float | None = None
        self._inv_dt = 1.0 / dt

    def step(self, x: float) -> float:
        y = self._f.step(x)[0]
        prev = self._prev
        self._prev = y
        return 0.0 if prev is None else (y - prev) * self._inv_dt


@dataclass
class FilteredSample:
    x: float
    xd: float
    xdd: float
    f: float


class MatchedDerivativeFilter:
    """Position and force through the same discrete low-pass; derivatives by central differences.

    All operators are discrete and linear time invariant, so they commute:
    with H the discretised H(s) and D the central difference,
    ``H·f = m·D²H·x + b·DH·x + k·H·x`` holds for sampled data up to the
    O(dt²) error of D, whatever the corner frequency. (Taking ÿ from the
    continuous state equation of a zero-order-hold filter does *not* commute
    with sampling and biases the damping estimate by tens of per cent at a
    20 Hz corner; ``tests/core/test_filters.py`` guards against that.) The outputs
    refer to the previous sample: one period of extra lag.
    """

    __slots__ = ("_xf", "_ff", "_y0", "_y1", "_f1", "_n", "_inv_dt", "_inv_dt2")

    def __init__(self, cutoff_hz: float = 20.0, dt: float = 1e-3):
        self._xf = StateVariableFilter(cutoff_hz, dt)
        self._ff = StateVariableFilter(cutoff_hz, dt)
        self._inv_dt = 0.5 / dt
        self._inv_dt2 = 1.0 / (dt * dt)
        self.reset()

    @property
    def lag_s(self) -> float:
        # 2/ω of H(s); the zero-order hold delays by dt/2 and the step returns the state
        # one period ahead (−dt); the central difference reports the previous sample (+dt)
        return self._xf.lag_s + 0.5 * self._xf.dt

    def reset(self, x: float | None = None, f: float | None = None) -> None:
        self._xf.reset(x)
        self._ff.reset(f)
        self._n = 0
        self._y0 = self._y1 = self._f1 = 0.0

    def step(self, x: float, f: float) -> tuple[float, float, float, float]:
        """One sample in; (x_f, ẋ_f, ẍ_f, f_f) out, all at the previous sample's instant."""
        y = self._xf.step(x)[0]
        ff = self._ff.step(f)[0]
        if self._n < 2:
            self._n += 1
            if self._n == 1:
                self._y0 = self._y1 = y
                self._f1 = ff
        y1, y0 = self._y1, self._y0  # y[k-1], y[k-2]
        out = (y1, (y - y0) * self._inv_dt, (y - 2.0 * y1 + y0) * self._inv_dt2, self._f1)
        self._y0, self._y1, self._f1 = y1, y, ff
        return out


def noise_gain(cutoff_hz: float, dt: float, n: int = 20000) -> tuple[float, float, float]:
    """Output std per unit input std for white noise: (y, ẏ [1/s], ÿ [1/s²]) of the matched filter."""
    flt = MatchedDerivativeFilter(cutoff_hz, dt)
    flt.reset(0.0, 0.0)
    flt.step(0.0, 0.0)
    flt.step(0.0, 0.0)
    acc = np.zeros(3)
    out = flt.step(1.0, 0.0)[:3]  # impulse response
    acc += np.square(out)
    for _ in range(n):
        out = flt.step(0.0, 0.0)[:3]
        acc += np.square(out)
    g = np.sqrt(acc)
    return float(g[0]), float(g[1]), float(g[2])


def filter_series(x: np.ndarray, f: np.ndarray, dt: float, cutoff_hz: float = 20.0):
    """Matched-filter whole arrays (offline use): returns x_f, ẋ_f, ẍ_f, f_f."""
    flt = MatchedDerivativeFilter(cutoff_hz, dt)
    out = np.empty((len(x), 4))
    step = flt.step
    for i, (xi, fi) in enumerate(zip(np.asarray(x, float).tolist(), np.asarray(f, float).tolist())):
        out[i] = step(xi, fi)
    return out[:, 0], out[:, 1], out[:, 2], out[:, 3]
