"""Derivatives of the position: a zero-phase cubic Savitzky–Golay filter (see the package docstring)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["savgol", "estimate_derivatives", "sg_matrix", "odd_window"]


def sg_matrix(window: int, order: int) -> np.ndarray:
    M = window // 2
    j = np.arange(-M, M + 1, dtype=float)
    V = np.vander(j, order + 1, increasing=True)
    return np.linalg.pinv(V)  # (order+1, window): coefficients of the local polynomial


def savgol(y: np.ndarray, window: int, order: int = 3, deriv: int = 0, dt: float = 1.0) -> np.ndarray:
    """Zero-phase Savitzky–Golay smoothing / derivative; edges from the edge window's polynomial."""
    y = np.asarray(y, dtype=float)
    n = len(y)
    if window % 2 == 0:
        window += 1
    if n < window:
        window = n if n % 2 == 1 else n - 1
    if window <= order:
        raise ValueError(f"savgol: {n} samples are too few for a cubic fit")
    M = window // 2
    P = sg_matrix(window, order)
    c = P[deriv] * math.factorial(deriv)
    out = np.convolve(y, c[::-1], mode="same")
    # edges: evaluate the polynomial fitted to the first / last full window
    u = np.arange(-M, 0, dtype=float)
    for seg, pos, sl in ((y[:window], u, slice(0, M)), (y[-window:], -u[::-1], slice(n - M, n))):
        a = P @ seg
        val = np.zeros(M)
        for r in range(deriv, order + 1):
            coef = a[r] * math.factorial(r) / math.factorial(r - deriv)
            val += coef * pos ** (r - deriv)
        out[sl] = val
    return out / dt**deriv


def odd_window(nsamp: float, lo: int = 5) -> int:
    w = max(lo, int(round(nsamp)))
    return w if w % 2 == 1 else w + 1


def estimate_derivatives(x: np.ndarray, dt: float, window_s: float = 0.041):
    """(x_s, ẋ, ẍ) by a cubic Savitzky–Golay filter of ``window_s`` (see module doc)."""
    w = odd_window(window_s / dt, 7)
    return savgol(x, w, 3, 0, dt), savgol(x, w, 3, 1, dt), savgol(x, w, 3, 2, dt)
