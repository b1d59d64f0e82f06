"""Master vision: frames in, environment position and graphics–image fusion out.

The paper's section 4.1: "the position of the environment object is unknown,
and is identified in the visual system", and the virtual model is drawn as a
line frame over the (delayed) camera image (Fig. 4). This module does both
with OpenCV, as plain code: no clock, no socket, no thread; time comes in as
an argument.

* :func:`decode_frame` — untrusted JPEG bytes -> BGR image, or
  :class:`FrameError` with a fault code from :data:`FAULTS`. The header is
  parsed *before* decoding, so a frame of the wrong size (or a 60 000 x 60 000
  "JPEG bomb") is refused without allocating it.
* :func:`calibrate` / :class:`Calibrator` — pixels <-> metres along the axis
  from the calibration target seen in the image (three dots at known positions
  along the axis). Scale, offset and a small rotation of the camera are
  recovered; nothing is shared with the camera but the target's printed
  geometry (:class:`CalibrationTarget`). The target is mounted in slave
  coordinates: its first dot is at the encoder's x = 0.
* :func:`localise_block`, :func:`localise_arm_tip` — the block's contact face
  and the arm tip along the axis (m), with sub-pixel edge estimation: a strip
  of the image along the axis is resampled (``cv2.warpAffine``), averaged
  across the axis into a profile, found coarsely (the block by its colour, the
  arm as the dark part entering from the left) and refined at the 50 %
  crossing between the grey levels on either side of the edge.
* :class:`EnvironmentLocaliser` — median of the last K block estimates taken
  before contact, outliers rejected, last good value kept.
* :func:`draw_overlay`, :func:`fuse`, :func:`overlay_error` — the virtual arm
  and environment as a line frame over a frame, and the geometric error
  between the virtual and the real arm tip / block face in a time-matched
  frame.
* :class:`FrameIntake` — everything above for a master node: drops bad frames
  with counts by fault, keeps the last good frame and localisation.
* :class:`PredictionHistory`, :class:`SlaveClockMap` — what the virtual model
  showed, by master time, and the map from the slave's capture time to that
  time (through the echoed command sequence), for the time-matched overlay.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from itertools import combinations

import cv2
import numpy as np

from common.jpeg import (EMPTY, FAULTS, NOT_JPEG, STALE, TOO_LARGE, TRUNCATED, UNDECODABLE, WRONG_SIZE,  # noqa: F401
                         FrameError, decode_frame, jpeg_dimensions)
from common.scene import CalibrationTarget, SceneGeometry

from . import homography as _homography

__all__ = [
    "FAULTS", "EMPTY", "NOT_JPEG", "TRUNCATED", "UNDECODABLE", "WRONG_SIZE", "TOO_LARGE", "STALE",
    "FrameError", "jpeg_dimensions", "decode_frame",
    "CalibrationTarget", "SceneGeometry", "Calibration", "calibrate", "Calibrator",
    "localise_block", "localise_arm_tip", "EnvironmentLocaliser",
    "LIVE_COLOR", "PREDICTED_COLOR", "draw_overlay", "fuse", "overlay_error",
    "PredictionHistory", "SlaveClockMap", "VisionFrame", "FrameIntake",
]


@dataclass(frozen=True)
class Calibration:
    """Image <-> axis mapping: image point = (x0, row) + px_per_m·(x·(cos a, sin a) + y·(sin a, −cos a)).

    ``x0_px``, ``row_px``: image point (column, row; pixel centres at integer
    coordinates) of axis position x = 0; ``angle_rad``: direction of +x in the
    image (clockwise, rows grow downwards); y (m) is height above the axis.
    """

    px_per_m: float
    x0_px: float
    row_px: float
    angle_rad: float
    residual_px: float = 0.0
    marker_px: tuple = ()
    H: tuple | None = None  # plane (x, y, 1) -> image: a perspective camera (master/homography.py); None: flat

    def to_px(self, x_m: float, y_m: float = 0.0) -> tuple[float, float]:
        """Axis position x_m (and height y_m) -> image (column, row) in px."""
        if self.H is not None:
            u, v = _homography.apply(np.array(self.H), [(x_m, y_m)])[0]
            return float(u), float(v)
        c, s, k = math.cos(self.angle_rad), math.sin(self.angle_rad), self.px_per_m
        return self.x0_px + k * (x_m * c + y_m * s), self.row_px + k * (x_m * s - y_m * c)

    def to_m(self, u_px: float, v_px: float | None = None) -> float:
        """Image column (and row) -> axis position, m. Without a row the point is taken on the axis."""
        if self.H is not None:
            H = np.array(self.H)
            if v_px is None:
                return _homography.axis_x_at_column(H, u_px)
            return _homography.to_plane(np.linalg.inv(H), u_px, v_px)[0]
        c, s, k = math.cos(self.angle_rad), math.sin(self.angle_rad), self.px_per_m
        if v_px is None:
            return (u_px - self.x0_px) / (k * c)
        return ((u_px - self.x0_px) * c + (v_px - self.row_px) * s) / k

    def world_to_px(self, xy_m) -> np.ndarray:
        """(N, 2) world points (x, y) m -> (N, 2) image points px."""
        if self.H is not None:
            return _homography.apply(np.array(self.H), xy_m)
        c, s, k = math.cos(self.angle_rad), math.sin(self.angle_rad), self.px_per_m
        A = np.array([[k * c, k * s], [k * s, -k * c]])
        return np.asarray(xy_m, dtype=np.float64) @ A.T + (self.x0_px, self.row_px)


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _dot_candidates(gray: np.ndarray, off_u: int, off_v: int) -> list[tuple[float, float, float]]:
    """Dark, round blobs (centre u, v px in the full image; radius px)."""
    _, bw = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(bw, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    max_area = 0.05 * gray.size
    for c in contours:
        if len(c) < 4:
            continue
        area = cv2.contourArea(c)
        if area < 10.0 or area > max_area:
            continue
        x, y, w, h = cv2.boundingRect(c)
        if not 0.6 < w / h < 1.67:
            continue
        per = cv2.arcLength(c, True)
        if per <= 0 or 4.0 * math.pi * area / (per * per) < 0.7:
            continue
        m = cv2.moments(c)
        out.append((m["m10"] / m["m00"] + off_u, m["m01"] / m["m00"] + off_v, math.sqrt(area / math.pi)))
    return out


def _refine_centre(gray: np.ndarray, u: float, v: float, r: float) -> tuple[float, float] | None:
    """Intensity-weighted centre of a dark dot on a light plate, sub-pixel."""
    R = max(3, int(math.ceil(2.0 * r)))
    iu, iv = int(round(u)), int(round(v))
    H, W = gray.shape
    if iu - R < 0 or iv - R < 0 or iu + R + 1 > W or iv + R + 1 > H:
        return None
    patch = gray[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(np.float32)
    white = float(np.median(patch))
    black = float(patch.min())
    if white - black < 20.0:
        return None
    w = np.clip((white - patch) / (white - black) - 0.15, 0.0, None)
    sw = float(w.sum())
    if sw <= 0:
        return None
    idx = np.arange(-R, R + 1, dtype=np.float32)
    return iu + float(w.sum(axis=0) @ idx) / sw, iv + float(w.sum(axis=1) @ idx) / sw


def _fit_target(pts: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least squares p_i = A + x_i·B; returns A, B and the RMS residual (px)."""
    xm = xs.mean()
    dx = xs - xm
    pm = pts.mean(axis=0)
    B = (dx @ (pts - pm)) / float(dx @ dx)
    A = pm - xm * B
    res = pts - A - np.outer(xs, B)
    return A, B, float(np.sqrt((res * res).sum(axis=1).mean()))


def calibrate(image: np.ndarray, target: CalibrationTarget = CalibrationTarget(), *,
              hint: Calibration | None = None, max_angle_rad: float = 0.3,
              max_residual_px: float = 1.5) -> Calibration | None:
    """Calibration from the target's dots, or None when they are not found.

    ``hint`` (the last calibration) limits the search to where the target was,
    which is several times cheaper; without it, or if it fails, the whole
    image is searched. The dots' order along the axis is taken from the image
    (the camera is not mounted upside down). A grid target (``rows_below_axis_m``) gives a homography.
    """
    if target.rows_below_axis_m:
        return _calibrate_grid(image, target, max_residual_px=max_residual_px)
    if hint is not None:
        found = _calibrate_in(image, target, hint, max_angle_rad, max_residual_px)
        if found is not None:
            return found
    return _calibrate_in(image, target, None, max_angle_rad, max_residual_px)


def _calibrate_in(image, target, hint, max_angle_rad, max_residual_px) -> Calibration | None:
    H, W = image.shape[:2]
    r0, c0 = 0, 0
    if hint is not None:  # only where the target was, plus a margin: a fraction of the image
        pred = np.array([hint.to_px(x, -target.below_axis_m) for x in target.x_m])
        m = 4.0 * target.radius_m * hint.px_per_m + 12.0
        c0 = max(0, int(pred[:, 0].min() - m))
        c1 = min(W, int(pred[:, 0].max() + m) + 1)
        r0 = max(0, int(pred[:, 1].min() - m))
        r1 = min(H, int(pred[:, 1].max() + m) + 1)
        if c1 - c0 < 8 or r1 - r0 < 8:
            return None
        gray = _gray(image[r0:r1, c0:c1])
    else:
        gray = _gray(image)
    cands = _dot_candidates(gray, c0, r0)
    n = len(target.x_m)
    if len(cands) < n:
        return None
    cands.sort()
    if len(cands) > 24:  # keep the roundest-looking, most similar ones: the target's dots share a radius
        med = float(np.median([c[2] for c in cands]))
        cands = sorted(sorted(cands, key=lambda c: abs(c[2] - med))[:24])
    xs = np.asarray(target.x_m, dtype=np.float64)
    order = np.argsort(xs)
    xs = xs[order]
    best = None
    for combo in combinations(cands, n):  # sorted by column: the dots' order along the axis
        radii = [c[2] for c in combo]
        if max(radii) > 1.5 * min(radii):
            continue
        pts = np.array([(c[0], c[1]) for c in combo])
        A, B, res = _fit_target(pts, xs)
        k = float(math.hypot(*B))
        if k <= 0 or abs(math.atan2(B[1], B[0])) > max_angle_rad:
            continue
        r_expected = target.radius_m * k
        if not 0.6 * r_expected < float(np.mean(radii)) < 1.6 * r_expected + 1.0:
            continue
        if res > 3.0 * max_residual_px:
            continue
        if best is None or res < best[0]:
            best = (res, combo)
    if best is None:
        return None
    refined = []
    for u, v, r in best[1]:
        c = _refine_centre(gray, u - c0, v - r0, r)
        if c is None:
            return None
        refined.append((c[0] + c0, c[1] + r0))
    pts = np.array(refined)
    A, B, res = _fit_target(pts, xs)
    if res > max_residual_px:
        return None
    k = float(math.hypot(*B))
    a = math.atan2(B[1], B[0])
    d = target.below_axis_m
    # the dots lie at y = −d: A = P0 − d·k·(sin a, −cos a)
    P0 = A + d * k * np.array([math.sin(a), -math.cos(a)])
    return Calibration(px_per_m=k, x0_px=float(P0[0]), row_px=float(P0[1]), angle_rad=a, residual_px=res,
                       marker_px=tuple((float(p[0]), float(p[1])) for p in pts))


def _calibrate_grid(image: np.ndarray, target, *, max_residual_px: float = 1.0) -> "Calibration | None":
    """A :class:`Calibration` with the homography from a grid target (master/homography.py), or None."""
    gray = _gray(image)
    cands = _dot_candidates(gray, 0, 0)
    world = _homography.grid_points(target)
    n_cols = len(target.x_m)
    n_rows = len(world) // n_cols
    n = len(world)
    if len(cands) < n:
        return None
    if len(cands) > _homography.MAX_CANDIDATES:  # the target's dots share a radius
        med = float(np.median([c[2] for c in cands]))
        cands = sorted(cands, key=lambda c: abs(c[2] - med))[:_homography.MAX_CANDIDATES]
    best = None
    for combo in combinations(cands, n):
        radii = [c[2] for c in combo]
        if max(radii) > 1.6 * min(radii):
            continue
        ordered = _homography.order_grid(combo, n_rows, n_cols)
        if ordered is None:
            continue
        H, res = _homography.fit(world, np.array([(c[0], c[1]) for c in ordered]))
        if H is None or res > 3.0 * max_residual_px:
            continue
        if best is None or res < best[0]:
            best = (res, ordered)
    if best is None:
        return None
    refined = []
    for u, v, r in best[1]:
        c = _refine_centre(gray, u, v, r)
        if c is None:
            return None
        refined.append(c)
    pts = np.array(refined)
    H, res = _homography.fit(world, pts)
    if H is None or res > max_residual_px:
        return None
    xs = sorted(target.x_m)
    u0, v0, k, a = _homography.local_frame(H, 0.5 * (xs[0] + xs[-1]))
    if not (math.isfinite(k) and k > 0 and abs(a) < 0.5 * math.pi):
        return None  # +x must run left to right in the image (the camera is not mounted upside down)
    x0_px, row_px = (float(c) for c in _homography.apply(H, [(0.0, 0.0)])[0])
    return Calibration(px_per_m=k, x0_px=x0_px, row_px=row_px, angle_rad=a, residual_px=res,
                       marker_px=tuple((float(p[0]), float(p[1])) for p in pts), H=tuple(map(tuple, H)))


class Calibrator:
    """Keeps the last good calibration: ``update(image)`` returns it, found anew or kept.

    ``found`` / ``missed`` count frames where the target was / was not found.
    A new calibration that moves the axis by more than ``max_jump_px`` from the
    last good one is taken only after it is seen twice in a row (a false
    target seen once does not move the overlay). With ``recheck_every`` = n
    > 1 a calibrated camera is searched for the target only every n-th frame
    (a fixed camera; saves ≈ 0.5 ms a frame); the others count as ``skipped``.
    """

    def __init__(self, target: CalibrationTarget = CalibrationTarget(), max_jump_px: float = 3.0,
                 recheck_every: int = 1):
        if recheck_every < 1:
            raise ValueError(f"recheck_every must be >= 1, got {recheck_every!r}")
        self.target = target
        self.max_jump_px = float(max_jump_px)
        self.recheck_every = int(recheck_every)
        self.calibration: Calibration | None = None
        self.found = 0
        self.missed = 0
        self.skipped = 0
        self._since = 0
        self._candidate: Calibration | None = None

    def update(self, image: np.ndarray) -> Calibration | None:
        if self.calibration is not None and self._candidate is None:
            self._since += 1
            if self._since < self.recheck_every:
                self.skipped += 1
                return self.calibration
        self._since = 0
        cal = calibrate(image, self.target, hint=self.calibration)
        if cal is None:
            self.missed += 1
            return self.calibration
        self.found += 1
        last = self.calibration
        if last is not None and _calibration_jump_px(last, cal, self.target) > self.max_jump_px:
            if self._candidate is not None and _calibration_jump_px(self._candidate, cal, self.target) <= self.max_jump_px:
                self.calibration = cal
                self._candidate = None
            else:
                self._candidate = cal
            return self.calibration
        self._candidate = None
        self.calibration = cal
        return cal


def _calibration_jump_px(a: Calibration, b: Calibration, target: CalibrationTarget) -> float:
    worst = 0.0
    for x in (min(target.x_m) - 0.05, max(target.x_m) + 0.05):
        pa, pb = a.to_px(x), b.to_px(x)
        worst = max(worst, math.hypot(pa[0] - pb[0], pa[1] - pb[1]))
    return worst


# ---------------------------------------------------------------------------------------------
# Localisation along the axis
# ---------------------------------------------------------------------------------------------

_LUMA = np.array([0.114, 0.587, 0.299], dtype=np.float32)          # BGR -> Y
_ORANGE = np.array([-2.0, 1.0, 1.0], dtype=np.float32)             # R + G − 2B: the block's colour


def _strip(image: np.ndarray, calib: Calibration, y_lo_m: float, y_hi_m: float):
    """Resample the image along the axis between heights y_lo..y_hi, 1 px per sample.

    Returns (strip (rows, cols, 3) float32, x of column 0 (m), first valid column, end valid column).
    """
    if calib.H is not None:
        return _homography.strip(image, calib, y_lo_m, y_hi_m)
    H, W = image.shape[:2]
    k = calib.px_per_m
    c, s = math.cos(calib.angle_rad), math.sin(calib.angle_rad)
    x_start = calib.to_m(0.0, calib.to_px(0.0, 0.5 * (y_lo_m + y_hi_m))[1]) - 2.0 / k
    ncols = int(math.ceil(W / max(c, 0.5))) + 4
    nrows = max(1, int(round((y_hi_m - y_lo_m) * k)) + 1)
    u00, v00 = calib.to_px(x_start, y_hi_m)
    M = np.array([[c, -s, u00], [s, c, v00]], dtype=np.float64)  # (column i, row j) -> image (u, v)
    strip = cv2.warpAffine(image, M, (ncols, nrows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    i = np.arange(ncols, dtype=np.float64)
    ok = np.ones(ncols, dtype=bool)
    for j in (0.0, nrows - 1.0):
        u = u00 + i * c - j * s
        v = v00 + i * s + j * c
        ok &= (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return strip, x_start, 0, 0
    return strip, x_start, int(idx[0]), int(idx[-1]) + 1


def _profile(strip: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Mean over the strip's rows of a linear combination of B, G, R."""
    return (strip.reshape(-1, 3).astype(np.float32) @ weights).reshape(strip.shape[:2]).mean(axis=0)


def _median(a: np.ndarray) -> float:
    """Median of a small array (np.median's overhead is ~10x the work here)."""
    v = sorted(a.tolist())
    n = len(v)
    return 0.5 * (v[(n - 1) // 2] + v[n // 2])


def _crossing(p: np.ndarray, i0: int, lo: int, hi: int, win_out: int = 9, win_in: int = 3) -> float | None:
    """Sub-pixel 50 % crossing of profile p near index i0 between its levels left and right of i0."""
    a0, a1 = max(lo, i0 - win_out), max(lo, i0 - win_in)
    b0, b1 = min(hi, i0 + win_in), min(hi, i0 + win_out)
    if a1 - a0 < 2 or b1 - b0 < 2:
        return None
    left = _median(p[a0:a1])
    right = _median(p[b0:b1])
    if abs(right - left) < 8.0:
        return None
    mid = 0.5 * (left + right)
    sgn = 1.0 if right > left else -1.0
    best = None
    for k in range(max(lo, i0 - win_in - 1), min(hi - 1, i0 + win_in + 1)):
        d0 = sgn * (p[k] - mid)
        d1 = sgn * (p[k + 1] - mid)
        if d0 <= 0.0 < d1 or d0 < 0.0 <= d1:
            sub = k + (-d0) / (d1 - d0)
            if best is None or abs(sub - i0) < abs(best - i0):
                best = sub
    return best


def _first_run(mask: np.ndarray, lo: int, hi: int, min_run: int) -> int | None:
    """First index in [lo, hi) that starts a run of at least min_run True values."""
    idx = np.flatnonzero(mask[lo:hi])
    if idx.size == 0:
        return None
    starts = np.flatnonzero(np.diff(np.concatenate(([-2], idx))) != 1)
    bounds = np.append(starts, idx.size)
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a >= min_run:
            return lo + int(idx[a])
    return None


def localise_block(image: np.ndarray, calib: Calibration | None, geometry: SceneGeometry = SceneGeometry(), *,
                   min_chroma: float = 40.0) -> float | None:
    """The block's contact face along the axis (m, slave coordinates), or None if not seen.

    Scans a band above the arm's tool pad (the block is taller than the arm,
    so there the face always borders the background): the block is found by
    its colour, its face refined at the 50 % luminance crossing (sub-pixel).
    """
    if calib is None:
        return None
    y0, y1 = geometry.block_band_m
    strip, x_start, lo, hi = _strip(image, calib, y0, y1)
    if hi - lo < 16:
        return None
    chroma = _profile(strip, _ORANGE)
    ch = chroma[lo:hi]
    cmax = float(ch.max())
    bg = float(np.median(ch))
    if cmax - bg < min_chroma:
        return None
    i0 = _first_run(chroma > 0.5 * (cmax + bg), lo, hi, 3)
    if i0 is None or i0 <= lo + 2:
        return None  # not seen, or cut by the image's edge
    sub = _crossing(_profile(strip, _LUMA), i0, lo, hi)
    if sub is None:
        sub = _crossing(chroma, i0, lo, hi)
    if sub is None:
        return None
    return float(x_start + sub / calib.px_per_m)


def localise_arm_tip(image: np.ndarray, calib: Calibration | None, geometry: SceneGeometry = SceneGeometry(), *,
                     min_contrast: float = 40.0) -> float | None:
    """The arm tip (leading face of the tool pad) along the axis (m), or None if not seen.

    Scans inside the rod's height: the arm is the dark part entering from the
    image's left edge; the tip is where it ends (refined at the 50 % crossing
    to whatever follows: background or, in contact, the block).
    """
    if calib is None:
        return None
    y0, y1 = geometry.arm_band_m
    strip, x_start, lo, hi = _strip(image, calib, y0, y1)
    if hi - lo < 24:
        return None
    luma = _profile(strip, _LUMA)
    lu = luma[lo:hi]
    arm = _median(lu[:8])
    bright = float(np.percentile(lu, 90))
    if bright - arm < min_contrast:
        return None
    i0 = _first_run(luma > arm + 0.4 * (bright - arm), lo, hi, 3)
    if i0 is None or i0 <= lo + 8:
        return None  # no arm entering from the left, or its tip is off the image
    sub = _crossing(luma, i0, lo, hi)
    if sub is None:
        return None
    return float(x_start + sub / calib.px_per_m)


class EnvironmentLocaliser:
    """The environment's rest position from the camera, before any contact (section 3.1, first step).

    ``update(t_s, block_m, arm_m=None, in_contact=False)`` takes one frame's
    estimate. It is used only while the slave is not in contact and the arm is
    at least ``contact_gap_m`` in front of the face (the face is then at rest
    and unambiguous). ``estimate_m`` is the median of the last ``window``
    accepted estimates (None before any); ``ready`` once ``min_frames`` were
    accepted. An estimate more than ``outlier_m`` from the median is rejected;
    if ``min_frames`` rejected ones in a row agree with each other, the block
    has moved and they replace the window. Bad frames leave the estimate as it
    was; every reason is counted in ``rejected``.
    """

    def __init__(self, window: int = 15, min_frames: int = 5, outlier_m: float = 0.003, contact_gap_m: float = 0.002):
        if window < 1 or min_frames < 1:
            raise ValueError("window and min_frames must be >= 1")
        self.window = int(window)
        self.min_frames = int(min_frames)
        self.outlier_m = float(outlier_m)
        self.contact_gap_m = float(contact_gap_m)
        self._w: deque = deque(maxlen=self.window)
        self._pending: list[float] = []
        self.n_frames = 0
        self.relocations = 0
        self.last_t_s: float | None = None
        self.rejected: dict[str, int] = {"contact": 0, "near_arm": 0, "missing": 0, "outlier": 0}
        self.estimate_m: float | None = None

    @property
    def ready(self) -> bool:
        return self.n_frames >= self.min_frames and self.estimate_m is not None

    def update(self, t_s: float, block_m: float | None, arm_m: float | None = None, in_contact: bool = False) -> bool:
        """One frame's block estimate (m); True if it was used."""
        if in_contact:
            self.rejected["contact"] += 1
            return False
        if block_m is None or not math.isfinite(block_m):
            self.rejected["missing"] += 1
            return False
        if arm_m is not None and math.isfinite(arm_m) and block_m - arm_m < self.contact_gap_m:
            self.rejected["near_arm"] += 1
            return False
        if len(self._w) >= 3 and abs(block_m - self.estimate_m) > self.outlier_m:
            self._pending.append(block_m)
            p = self._pending[-self.min_frames:]
            if len(p) >= self.min_frames and max(p) - min(p) <= self.outlier_m:
                self._w.clear()
                self._w.extend(p)
                self._pending.clear()
                self.relocations += 1
                self.n_frames += 1
                self.last_t_s = t_s
                self.estimate_m = float(np.median(self._w))
                return True
            self.rejected["outlier"] += 1
            return False
        self._pending.clear()
        self._w.append(float(block_m))
        self.n_frames += 1
        self.last_t_s = t_s
        self.estimate_m = float(np.median(self._w))
        return True


# ---------------------------------------------------------------------------------------------
# Graphics–image fusion (Fig. 4)
# ---------------------------------------------------------------------------------------------

LIVE_COLOR = (255, 255, 0)        # BGR cyan: the live virtual model over the latest (delayed) frame
PREDICTED_COLOR = (255, 0, 255)   # BGR magenta: the model as predicted for the frame's capture time
_SHIFT = 4
_ONE = 1 << _SHIFT


def _line_frame(calib: Calibration, x_arm_m: float, x_block_m: float, rest_m: float | None, g: SceneGeometry,
                x_left_m: float) -> list[tuple[np.ndarray, bool]]:
    """Polylines (world m) of the virtual arm, block, spring and mount: (points, closed)."""
    h = g.block_height_m / 2
    L = g.block_length_m
    xp = x_arm_m - g.pad_length_m
    rh, ph = g.rod_half_height_m, g.pad_half_height_m
    xm = (x_block_m if rest_m is None else rest_m) + L + g.spring_length_m
    n = 2 * g.spring_coils
    xs = np.linspace(x_block_m + L, xm, n + 3)
    ys = np.zeros(n + 3)
    ys[1:-1:2] = g.spring_amplitude_m
    ys[2:-1:2] = -g.spring_amplitude_m
    ys[-2] = 0.0
    yg = -g.ground_below_axis_m
    return [
        (np.array([(x_left_m, rh), (xp, rh), (xp, ph), (x_arm_m, ph), (x_arm_m, -ph), (xp, -ph), (xp, -rh),
                   (x_left_m, -rh)]), False),                                                  # rod + tool pad
        (np.array([(x_block_m, -h), (x_block_m, h), (x_block_m + L, h), (x_block_m + L, -h)]), True),  # block
        (np.column_stack((xs, ys)), False),                                                    # spring
        (np.array([(xm, yg), (xm, yg + g.mount_height_m), (xm + g.mount_length_m, yg + g.mount_height_m),
                   (xm + g.mount_length_m, yg)]), False),                                       # mount
    ]


def draw_overlay(image: np.ndarray, calib: Calibration, x_arm_m: float, x_block_m: float,
                 color=LIVE_COLOR, label: str | None = None, *, rest_m: float | None = None,
                 geometry: SceneGeometry = SceneGeometry(), thickness: int = 1, label_slot: int = 0) -> np.ndarray:
    """Draw the virtual arm (tip at x_arm_m) and environment (face at x_block_m) as a line frame, in place.

    Returns ``image`` (drawn on; copy first to keep the frame). ``rest_m``
    places the mount (the spring's fixed end) where the model believes the
    rest position is; without it the spring is drawn at its rest length.
    ``label`` goes to a legend line at the top left (``label_slot`` picks the line).
    """
    x_left = calib.to_m(-0.1 * image.shape[1])
    for pts, closed in _line_frame(calib, x_arm_m, x_block_m, rest_m, geometry, x_left):
        p = np.rint(calib.world_to_px(pts) * _ONE).astype(np.int32)
        cv2.polylines(image, [p], closed, color, thickness, cv2.LINE_AA, _SHIFT)
    if label:
        y = 18 + 18 * int(label_slot)
        cv2.rectangle(image, (4, y - 14), (200, y + 5), (40, 40, 40), -1)
        cv2.line(image, (8, y - 5), (26, y - 5), color, 2, cv2.LINE_AA)
        cv2.putText(image, label, (32, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (40, 40, 40), 2, cv2.LINE_AA)
        cv2.putText(image, label, (32, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
    return image


def fuse(image: np.ndarray, calib: Calibration | None, live=None, predicted=None, *, rest_m: float | None = None,
         geometry: SceneGeometry = SceneGeometry(), labels=("live model", "predicted for capture")) -> np.ndarray:
    """A copy of the frame with (a) the live virtual model and (b) the model as predicted for the capture time.

    ``live`` / ``predicted``: (x_arm_m, x_block_m) or None (not drawn). With
    no calibration the frame is returned unannotated (a copy).
    """
    out = image.copy()
    if calib is None:
        return out
    if predicted is not None:
        draw_overlay(out, calib, predicted[0], predicted[1], PREDICTED_COLOR, labels[1], rest_m=rest_m,
                     geometry=geometry, label_slot=1)
    if live is not None:
        draw_overlay(out, calib, live[0], live[1], LIVE_COLOR, labels[0], rest_m=rest_m, geometry=geometry,
                     label_slot=0)
    return out


def overlay_error(image: np.ndarray, calib: Calibration | None, x_arm_pred_m: float | None,
                  x_block_pred_m: float | None, geometry: SceneGeometry = SceneGeometry(), *,
                  arm_real_m: float | None = None, block_real_m: float | None = None) -> dict:
    """Geometric error of the virtual model in a time-matched frame, virtual − real (signed).

    Keys: ``arm_px``, ``arm_m``, ``block_px``, ``block_m`` (None where either
    side is unknown), and the real positions ``arm_real_m``, ``block_real_m``
    localised in the image (pass them in to skip localising again). Pixels
    are measured along the axis (px_per_m·m); use ``abs`` for a distance.
    """
    out = dict(arm_px=None, arm_m=None, block_px=None, block_m=None, arm_real_m=arm_real_m, block_real_m=block_real_m)
    if calib is None:
        return out
    if arm_real_m is None and x_arm_pred_m is not None:
        arm_real_m = out["arm_real_m"] = localise_arm_tip(image, calib, geometry)
    if block_real_m is None and x_block_pred_m is not None:
        block_real_m = out["block_real_m"] = localise_block(image, calib, geometry)
    if arm_real_m is not None and x_arm_pred_m is not None:
        out["arm_m"] = float(x_arm_pred_m - arm_real_m)
        out["arm_px"] = out["arm_m"] * calib.px_per_m
    if block_real_m is not None and x_block_pred_m is not None:
        out["block_m"] = float(x_block_pred_m - block_real_m)
        out["block_px"] = out["block_m"] * calib.px_per_m
    return out


# ---------------------------------------------------------------------------------------------
# Time matching
# ---------------------------------------------------------------------------------------------


class PredictionHistory:
    """What the virtual model showed (arm tip, block face, m) by master time, for time-matched overlays.

    ``record`` keeps at most one entry per ``min_interval_s`` and forgets what
    is older than ``horizon_s`` before the newest entry (frames come back one
    round trip late: make the horizon longer than the round trip).
    """

    def __init__(self, horizon_s: float = 120.0, min_interval_s: float = 0.005):
        self.horizon_s = float(horizon_s)
        self.min_interval_s = float(min_interval_s)
        self._t: list[float] = []
        self._v: list[tuple[float, float]] = []
        self._head = 0

    def __len__(self) -> int:
        return len(self._t) - self._head

    def record(self, t_s: float, x_arm_m: float, x_block_m: float) -> None:
        t = self._t
        if len(t) > self._head and t_s < t[-1] + self.min_interval_s:
            return
        t.append(t_s)
        self._v.append((x_arm_m, x_block_m))
        cut = t_s - self.horizon_s
        while self._head < len(t) and t[self._head] < cut:
            self._head += 1
        if self._head > 4096 and self._head > len(t) // 2:
            del t[:self._head]
            del self._v[:self._head]
            self._head = 0

    def at(self, t_s: float) -> tuple[float, float] | None:
        """(x_arm_m, x_block_m) at master time t_s, linearly interpolated; None outside the history."""
        t = self._t
        i = bisect.bisect_right(t, t_s, lo=self._head)
        if i == self._head:
            return None
        if i == len(t):
            return self._v[-1] if t_s - t[-1] <= self.min_interval_s else None
        t0, t1 = t[i - 1], t[i]
        a0, b0 = self._v[i - 1]
        a1, b1 = self._v[i]
        w = (t_s - t0) / (t1 - t0) if t1 > t0 else 0.0
        return a0 + w * (a1 - a0), b0 + w * (b1 - b0)


class SlaveClockMap:
    """Slave clock -> the master instant whose model state the slave was answering.

    Each state message (slave time ``t``) answers the master instant
    ``t_answer = t_sent(cmd_seq) + cmd_age_s`` (``MasterController.last_answer_t``);
    ``observe(t_slave_s, t_answer_s)`` after each state, then
    ``to_master(capture_t_s)`` gives the master time to look up in
    :class:`PredictionHistory` for a frame captured at ``capture_t_s``. The
    offset is the median of the last ``window`` observations (jitter-robust).
    """

    def __init__(self, window: int = 21):
        self._d: deque = deque(maxlen=int(window))
        self.offset_s: float | None = None

    def observe(self, t_slave_s: float, t_answer_s: float) -> None:
        self._d.append(t_answer_s - t_slave_s)
        self.offset_s = float(np.median(self._d))

    def to_master(self, t_slave_s: float) -> float | None:
        return None if self.offset_s is None else t_slave_s + self.offset_s


# ---------------------------------------------------------------------------------------------
# Frame intake for the master node
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VisionFrame:
    """A good frame and what was seen in it (positions in m, slave coordinates; None: not seen)."""

    capture_t_s: float
    image_bgr: np.ndarray
    x_s_m: float | None
    calibration: Calibration | None
    arm_m: float | None
    block_m: float | None


@dataclass
class FrameIntake:
    """Decode, check, calibrate and localise each arriving frame; bad ones are dropped and counted.

    ``offer(jpeg, capture_t_s, slave_now_s=..., x_s_m=..., in_contact=...)``
    returns a :class:`VisionFrame` or None (dropped: ``dropped[fault]`` +1).
    A frame is stale when it was captured more than ``max_age_s`` before
    ``slave_now_s`` (the newest slave time the master knows, e.g. the ``t`` of
    the newest state message: the same clock as ``capture_t``), or not after
    the last good frame. ``last_good`` keeps the last good frame;
    ``last_block_m`` / ``last_arm_m`` the last good localisations and
    ``localiser.estimate_m`` the environment's position from all frames taken
    before contact. Frames where the target, block or arm is not found are
    kept but counted in ``misses``. ``recheck_calibration_every``: see
    :class:`Calibrator`.
    """

    expected_shape: tuple[int, int] | None = (480, 640)
    max_age_s: float = 1.0
    target: CalibrationTarget = field(default_factory=CalibrationTarget)
    geometry: SceneGeometry = field(default_factory=SceneGeometry)
    localiser: EnvironmentLocaliser = field(default_factory=EnvironmentLocaliser)
    recheck_calibration_every: int = 1

    def __post_init__(self):
        self.calibrator = Calibrator(self.target, recheck_every=self.recheck_calibration_every)
        self.dropped: dict[str, int] = {f: 0 for f in FAULTS}
        self.misses: dict[str, int] = {"no_marker": 0, "no_block": 0, "no_arm": 0}
        self.frames_ok = 0
        self.clock_resets = 0  # the slave's clock started again (a restart): frames ordered afresh
        self.last_good: VisionFrame | None = None
        self.last_error: FrameError | None = None
        self.last_block_m: float | None = None   # last good localisations (m), kept through bad frames
        self.last_arm_m: float | None = None

    @property
    def frames_dropped(self) -> int:
        return sum(self.dropped.values())

    @property
    def estimate_m(self) -> float | None:
        return self.localiser.estimate_m

    @property
    def calibration(self) -> Calibration | None:
        return self.calibrator.calibration

    def _drop(self, err: FrameError) -> None:
        self.dropped[err.fault] = self.dropped.get(err.fault, 0) + 1
        self.last_error = err

    def offer(self, jpeg, capture_t_s: float, *, slave_now_s: float | None = None, x_s_m: float | None = None,
              in_contact: bool = False) -> VisionFrame | None:
        try:
            if not math.isfinite(capture_t_s):
                raise FrameError(STALE, f"capture time {capture_t_s!r} is not finite")
            if slave_now_s is not None and self.last_good is not None and \
                    self.last_good.capture_t_s > slave_now_s + self.max_age_s:
                # the newest slave time is long before the last good frame: the slave restarted (its clock starts at
                # 0 again) or that frame's time was hostile; order from here on (issue 13, item 6)
                self.clock_resets += 1
                self.last_good = None
            if slave_now_s is not None and capture_t_s - slave_now_s > self.max_age_s:
                # captured after the newest slave time by more than a frame's age: a time no camera of this slave
                # gave (1e300 made every later frame "not after the last good one", issue 13, item 5)
                raise FrameError(STALE, f"captured at {capture_t_s!r} s, {capture_t_s - slave_now_s:.3g} s after the "
                                        f"newest slave time {slave_now_s:.3f} s")
            if slave_now_s is not None and slave_now_s - capture_t_s > self.max_age_s:
                raise FrameError(STALE, f"captured {slave_now_s - capture_t_s:.3f} s before the newest slave time,"
                                        f" more than {self.max_age_s} s")
            if self.last_good is not None and capture_t_s <= self.last_good.capture_t_s:
                raise FrameError(STALE, f"captured at {capture_t_s} s, not after the last good frame"
                                        f" ({self.last_good.capture_t_s} s)")
            img = decode_frame(jpeg, self.expected_shape)
        except FrameError as e:
            self._drop(e)
            return None
        missed_before = self.calibrator.missed
        calib = self.calibrator.update(img)
        if self.calibrator.missed != missed_before:
            self.misses["no_marker"] += 1
        block = localise_block(img, calib, self.geometry)
        arm = localise_arm_tip(img, calib, self.geometry)
        if block is None:
            self.misses["no_block"] += 1
        else:
            self.last_block_m = block
        if arm is None:
            self.misses["no_arm"] += 1
        else:
            self.last_arm_m = arm
        self.localiser.update(capture_t_s, block, arm, in_contact)
        vf = VisionFrame(float(capture_t_s), img, None if x_s_m is None else float(x_s_m), calib, arm, block)
        self.frames_ok += 1
        self.last_good = vf
        return vf
