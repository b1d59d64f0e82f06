"""The camera model of a perspective image: a plane homography from the calibration target (OpenCV).

A camera sees the plane of the target (and of the arm's and block's faces, mounted in it) through a projective
map ``(u, v, 1)ᵀ ~ H·(x, y, 1)ᵀ`` from plane coordinates (x along the axis, y height above it, m) to image pixels.
With at least four target dots not on one line, ``cv2.findHomography`` recovers ``H`` from their printed
positions and their image centres; nothing else is shared with the camera. A flat camera (scale, offset, small
rotation: ``master.vision.Calibration`` without ``H``) is the special case of an ``H`` whose last row is
(0, 0, 1); the built-in renderer's target (three dots on a line) can only give that one.

:func:`fit`, :func:`grid_points` and :func:`order_grid` serve ``master.vision.calibrate`` for a grid target
(``CalibrationTarget.rows_below_axis_m``), whose :class:`master.vision.Calibration` then carries ``H``;
:func:`strip` resamples the image along the axis
in plane coordinates (``cv2.warpPerspective``), so ``localise_block`` / ``localise_arm_tip`` measure sub-pixel
edges in the rectified strip exactly as in a flat image.

Plain code: no clock, no I/O.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

MAX_CANDIDATES = 12   # dot candidates tried in combinations (C(12, 6) = 924 fits at most)
MAX_STRIP_WIDTHS = 4  # a rectified strip is at most this many image widths long


def apply(H: np.ndarray, xy) -> np.ndarray:
    """(N, 2) plane points (m) -> (N, 2) image points (px)."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    q = p @ H[:, :2].T + H[:, 2]
    return q[:, :2] / q[:, 2:3]


def to_plane(H_inv: np.ndarray, u: float, v: float) -> tuple[float, float]:
    """Image point (px) -> plane point (x, y) m."""
    q = H_inv @ np.array([u, v, 1.0])
    return float(q[0] / q[2]), float(q[1] / q[2])


def axis_x_at_column(H: np.ndarray, u: float) -> float:
    """The axis position x (y = 0) whose image has column u: u = (h00·x + h02) / (h20·x + h22)."""
    den = u * H[2, 0] - H[0, 0]
    return float((H[0, 2] - u * H[2, 2]) / den) if den != 0 else math.nan


def local_frame(H: np.ndarray, x_m: float) -> tuple[float, float, float, float]:
    """At axis point (x_m, 0): image point (u, v), scale px per m along the axis, direction of +x (rad)."""
    p = apply(H, [(x_m, 0.0), (x_m + 1e-4, 0.0)])
    d = (p[1] - p[0]) / 1e-4
    return float(p[0, 0]), float(p[0, 1]), float(math.hypot(*d)), float(math.atan2(d[1], d[0]))


def fit(plane_xy: np.ndarray, image_uv: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares homography (all points, no RANSAC: they are few and already matched) and RMS residual px."""
    H, _ = cv2.findHomography(np.asarray(plane_xy, np.float64), np.asarray(image_uv, np.float64), 0)
    if H is None or not np.all(np.isfinite(H)):
        return None, math.inf
    res = apply(H, plane_xy) - image_uv
    return H, float(np.sqrt((res * res).sum(axis=1).mean()))


def grid_points(target) -> np.ndarray:
    """The target's dots (x, y) m, row by row (top row first), each row by x."""
    rows = sorted((target.below_axis_m,) + tuple(target.rows_below_axis_m))
    xs = sorted(target.x_m)
    return np.array([(x, -d) for d in rows for x in xs], dtype=np.float64)


def order_grid(combo, n_rows: int, n_cols: int):
    """Candidates -> grid order: split by row (v), then by column (u); None if rows overlap in v."""
    by_v = sorted(combo, key=lambda c: c[1])
    rows = [sorted(by_v[i * n_cols:(i + 1) * n_cols]) for i in range(n_rows)]
    for a, b in zip(rows, rows[1:]):
        if max(c[1] for c in a) >= min(c[1] for c in b):
            return None
    return [c for r in rows for c in r]


def strip(image: np.ndarray, calib, y_lo_m: float, y_hi_m: float):
    """``master.vision._strip`` for a homography: the image resampled in plane coordinates, 1/px_per_m per sample.

    Returns (strip (rows, cols, 3), x of column 0 (m), first valid column, end valid column).
    """
    H = np.array(calib.H, dtype=np.float64)
    Hi = np.linalg.inv(H)
    Himg, Wimg = image.shape[:2]
    k = calib.px_per_m
    ym = 0.5 * (y_lo_m + y_hi_m)
    # the axis' visible range at height ym: where the line y = ym crosses the image's left and right edges
    xl = to_plane(Hi, 0.0, float(apply(H, [(0.0, ym)])[0, 1]))[0]
    xr = to_plane(Hi, Wimg - 1.0, float(apply(H, [(0.0, ym)])[0, 1]))[0]
    if not all(math.isfinite(v) for v in (xl, xr, k)) or k <= 0:
        return np.zeros((1, 1, 3), image.dtype), 0.0, 0, 0
    x_start = min(xl, xr) - 2.0 / k
    # a strip is about as long as the image is wide; a degenerate homography (a hostile frame's "target")
    # must not make it allocate more than a few image widths
    ncols = min(int(math.ceil((max(xl, xr) - x_start) * k)) + 4, MAX_STRIP_WIDTHS * Wimg)
    nrows = min(max(1, int(round((y_hi_m - y_lo_m) * k)) + 1), Himg)
    S = np.array([[1.0 / k, 0.0, x_start], [0.0, -1.0 / k, y_hi_m], [0.0, 0.0, 1.0]])  # strip (i, j) -> plane
    M = H @ S                                                                      # strip (i, j) -> image
    out = cv2.warpPerspective(image, M, (ncols, nrows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    i = np.arange(ncols, dtype=np.float64)
    ok = np.ones(ncols, dtype=bool)
    for j in (0.0, nrows - 1.0):
        q = np.column_stack((i, np.full(ncols, j), np.ones(ncols))) @ M.T
        u, v = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        ok &= (u >= 0) & (u <= Wimg - 1) & (v >= 0) & (v <= Himg - 1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out, x_start, 0, 0
    return out, x_start, int(idx[0]), int(idx[-1]) + 1
