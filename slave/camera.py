"""Simulated side-view camera of the slave site (the paper's section 4.1).

:class:`SimCamera` renders what a camera looking at the 1-DOF set-up from the
side would see: a textured wall and bench, the arm (a rod coming from the left
with a tool pad whose leading face is the arm tip ``x_a``), the environment
object (a block whose contact face is ``x_b``), its spring and mount on the
right, the ground line, and a **calibration target** on the bench: three
black dots on a white plate at known positions along the axis (x = 0.00,
0.05, 0.10 m, 5 cm below it). The master knows the target as one knows a
printed calibration target; it does *not* know the camera's scale, offset or
small rotation (``px_per_m``, ``x0_px``, ``row_px``, ``angle_rad`` here) and
recovers them from the dots (``master.vision.calibrate``).

Rendering is deterministic for a seed: the same ``(t_s, physics state)``
gives the same image, bit for bit. It is built for 30 fps beside 1 kHz loops:
the static scene (wall, bench, ground, target) is drawn once, sensor noise is
a few precomputed frames cycled by frame number (added and subtracted as
saturating uint8, no float image math), lighting is a 256-entry lookup table,
and the moving parts are OpenCV anti-aliased primitives with sub-pixel
coordinates. Time is an argument; the camera reads no clock.

Typical use (slave side, off the servo loop)::

    cam = SimCamera(seed=1)
    if cam.due(t_s):                          # at most once per frame slot
        frame = cam.render(t_s, hw.physics)   # CameraFrame(t_s, image_bgr, position_m)
        jpeg = encode_jpeg(frame.image_bgr, 80)
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from common.jpeg import encode_jpeg
from common.scene import CalibrationTarget, SceneGeometry
from slave.hal import CameraFrame

__all__ = ["CalibrationTarget", "SceneGeometry", "SimCamera", "encode_jpeg"]

_SHIFT = 4                 # sub-pixel bits of the OpenCV drawing calls
_ONE = 1 << _SHIFT
_AA_GROW_PX = 0.7         # how much cv2.fillConvexPoly(LINE_AA) grows a shape, per side


# colours (BGR); luminance: wall ≈ 195, block ≈ 125 and strongly orange, arm ≈ 40
_WALL = (188, 196, 200)
_BENCH = (118, 112, 104)
_GROUND = (38, 38, 42)
_PLATE = (246, 246, 246)
_DOT = (22, 22, 22)
_ROD = (52, 50, 48)
_PAD = (34, 33, 32)
_BLOCK = (24, 106, 214)
_BLOCK_DARK = (18, 80, 170)
_SPRING = (70, 70, 74)
_MOUNT = (92, 94, 98)


class SimCamera:
    """Side-view camera of the simulated slave site; ``render(t_s, physics) -> CameraFrame``.

    Camera parameters (unknown to the master): ``px_per_m`` (scale along the
    axis), ``x0_px``/``row_px`` (image point of axis position x = 0, pixel
    centres at integer coordinates), ``angle_rad`` (direction of +x in the
    image, clockwise as rows grow downwards). Defaults put x ∈ [-0.07, 0.19] m
    in a 640-px-wide view. ``noise_std`` is the sensor noise in grey levels,
    ``lighting`` the relative amplitude of the slow lighting change,
    ``blur_sigma_px`` the optics' blur of the moving parts (0: none).
    """

    def __init__(self, width: int = 640, height: int = 480, fps: float = 30.0, seed: int = 0, noise_std: float = 4.0,
                 *, px_per_m: float | None = None, x0_px: float | None = None, row_px: float | None = None,
                 angle_rad: float = 0.008, lighting: float = 0.06, blur_sigma_px: float = 0.7,
                 n_noise_frames: int = 6, target: CalibrationTarget = CalibrationTarget(),
                 geometry: SceneGeometry = SceneGeometry()):
        if width < 64 or height < 48:
            raise ValueError(f"image must be at least 64x48, got {width}x{height}")
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        if not noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std!r}")
        self.width = int(width)
        self.height = int(height)
        self.fps = float(fps)
        self.seed = int(seed)
        self.noise_std = float(noise_std)
        self.px_per_m = float(px_per_m) if px_per_m is not None else self.width / 0.26
        self.x0_px = float(x0_px) if x0_px is not None else 0.07 * self.px_per_m + 0.5
        self.row_px = float(row_px) if row_px is not None else 0.46 * self.height
        self.angle_rad = float(angle_rad)
        self.lighting = float(lighting)
        self.blur_sigma_px = float(blur_sigma_px)
        self.target = target
        self.geometry = geometry
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        k = self.px_per_m
        # image point = P0 + k·(x·(c, s) + y·(s, −c)), y up in the world, rows down in the image
        self._A = np.array([[k * c, k * s], [k * s, -k * c]])
        self._P0 = np.array([self.x0_px, self.row_px])
        self._rng = np.random.default_rng(self.seed)
        self._phase = self._rng.uniform(0.0, 2.0 * math.pi, size=3)
        self._background = self._static_scene()
        self._noise = self._noise_frames(max(1, int(n_noise_frames)))
        g = self.geometry
        top = g.mount_height_m - g.ground_below_axis_m
        rows = [self.to_px(x, y)[1] for x in (-1.0, 1.0) for y in (top, -g.ground_below_axis_m)]
        self._band = (max(0, int(min(rows)) - 4), min(self.height, int(max(rows)) + 5))  # rows the moving parts use
        self._next_due_n: int | None = None
        self.frames_due = 0
        self.frames_skipped = 0

    # ---- geometry ----------------------------------------------------------------
    def to_px(self, x_m: float, y_m: float = 0.0) -> tuple[float, float]:
        """World (x along the axis, y up from it), m -> image (column, row) px."""
        p = self._P0 + self._A @ (x_m, y_m)
        return float(p[0]), float(p[1])

    def _pts(self, xy_m) -> np.ndarray:
        """World points (N, 2) -> fixed-point polygon for OpenCV (pixel-centre convention)."""
        p = np.asarray(xy_m, dtype=np.float64) @ self._A.T + self._P0
        return np.rint(p * _ONE).astype(np.int32)

    def _fill(self, img, xy_m, color) -> None:
        cv2.fillConvexPoly(img, self._pts(xy_m), color, cv2.LINE_AA, _SHIFT)

    def _rect(self, x0, x1, y0, y1):
        """Rectangle [x0, x1] x [y0, y1] (m) to fill: inset so that the drawn edges fall where asked.

        OpenCV's anti-aliased polygon fill grows the shape by ≈ 0.7 px on every
        side (measured: a 20-px-wide box covers 21.4 px, centred), so each edge
        is pulled in by that much; the edges' 50 % grey level then lies on the
        true position within ≈ 0.1 px.
        """
        e = _AA_GROW_PX / self.px_per_m
        x0, x1 = (x0 + e, x1 - e) if x1 > x0 else (x0 - e, x1 + e)
        y0, y1 = (y0 + e, y1 - e) if y1 > y0 else (y0 - e, y1 + e)
        return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))

    def truth(self) -> dict[str, float]:
        """The camera parameters the master has to recover (for tests and metrics)."""
        return dict(px_per_m=self.px_per_m, x0_px=self.x0_px, row_px=self.row_px, angle_rad=self.angle_rad)

    # ---- static parts ---------------------------------------------------------------
    def _static_scene(self) -> np.ndarray:
        H, W = self.height, self.width
        rng = self._rng
        g = self.geometry
        # wall: vertical gradient, vignetting and soft blotches (texture)
        yy = np.linspace(-1.0, 1.0, H)[:, None]
        xx = np.linspace(-1.0, 1.0, W)[None, :]
        shade = 1.0 + 0.05 * (-yy) - 0.06 * (xx * xx + yy * yy)
        blot = cv2.resize(rng.standard_normal((H // 40 + 2, W // 40 + 2)), (W, H), interpolation=cv2.INTER_CUBIC)
        fine = cv2.GaussianBlur(rng.standard_normal((H, W)), (0, 0), 1.2)
        lum = shade * (1.0 + 0.025 * blot) + 0.012 * fine
        img = np.clip(np.asarray(_WALL, np.float64)[None, None, :] * lum[:, :, None], 0, 255).astype(np.uint8)
        # bench below the ground line, with a faint grain
        yg = -g.ground_below_axis_m
        big = 10.0
        self._fill(img, self._rect(-big, big, yg, -big), _BENCH)
        grain = (rng.standard_normal((H, W)) * 3.0)
        bench = self._mask(lambda m: self._fill(m, self._rect(-big, big, yg, -big), 255))
        img = np.clip(img + (grain * (bench / 255.0))[:, :, None], 0, 255).astype(np.uint8)
        # ground line
        p0, p1 = self._pts([(-big, yg), (big, yg)])
        cv2.line(img, tuple(p0), tuple(p1), _GROUND, 3, cv2.LINE_AA, _SHIFT)
        # calibration target: white plate with black dots, below the ground line
        t = self.target
        yc = -t.below_axis_m
        rows = (t.below_axis_m,) + tuple(t.rows_below_axis_m)
        pad = 2.5 * t.radius_m
        self._fill(img, self._rect(min(t.x_m) - pad, max(t.x_m) + pad, yc + pad, -max(rows) - pad), _PLATE)
        r = int(round(t.radius_m * self.px_per_m * _ONE))
        for row in rows:
            for x in t.x_m:
                c = self._pts([(x, -row)])[0]
                cv2.circle(img, (int(c[0]), int(c[1])), r, _DOT, -1, cv2.LINE_AA, _SHIFT)
        if self.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        return img

    def _mask(self, draw) -> np.ndarray:
        m = np.zeros((self.height, self.width), np.uint8)
        draw(m)
        return m.astype(np.float64)

    def _noise_frames(self, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Sensor noise: n frames of N(0, noise_std) per pixel and channel, as (+part, −part) uint8."""
        frames = []
        if self.noise_std <= 0:
            return frames
        for _ in range(n):
            z = np.rint(self._rng.standard_normal((self.height, self.width, 3)) * self.noise_std)
            frames.append((np.clip(z, 0, 255).astype(np.uint8), np.clip(-z, 0, 255).astype(np.uint8)))
        return frames

    # ---- timing ----------------------------------------------------------------------
    def frame_number(self, t_s: float) -> int:
        """Index of the frame slot that contains t_s (slot n starts at n / fps)."""
        return int(math.floor(t_s * self.fps + 1e-9))

    def due(self, t_s: float) -> bool:
        """True once per frame slot: at the first call at or after each n / fps.

        Slots that passed without a call are skipped (counted in
        ``frames_skipped``): a late caller gets the current frame, never a
        backlog. The first call is always due.
        """
        n = self.frame_number(t_s)
        if self._next_due_n is not None and n < self._next_due_n:
            return False
        if self._next_due_n is not None and n > self._next_due_n:
            self.frames_skipped += n - self._next_due_n
        self._next_due_n = n + 1
        self.frames_due += 1
        return True

    # ---- one frame ---------------------------------------------------------------------
    def render(self, t_s: float, physics) -> CameraFrame:
        """The view at ``t_s`` of ``physics`` (an ``ArmEnvironmentPhysics``: x_a, x_b, rest_position_m)."""
        img = self.render_image(t_s, physics.x_a, physics.x_b, physics.rest_position_m)
        return CameraFrame(t_s=float(t_s), image_bgr=img, position_m=float(physics.x_a))

    def render_image(self, t_s: float, x_arm_m: float, x_block_m: float, rest_position_m: float) -> np.ndarray:
        """BGR uint8 image of the scene with the arm tip at x_arm_m and the block face at x_block_m."""
        g = self.geometry
        img = self._background.copy()
        r0, r1 = self._band
        band = img[r0:r1]
        big = 10.0
        yg = -g.ground_below_axis_m
        # mount, fixed in the world: the spring's far end
        xm = rest_position_m + g.block_length_m + g.spring_length_m
        self._fill(img, self._rect(xm, xm + g.mount_length_m, yg, yg + g.mount_height_m), _MOUNT)
        self._fill(img, self._rect(xm + 0.3 * g.mount_length_m, xm + g.mount_length_m, yg, yg + g.mount_height_m),
                   _GROUND)
        # spring: zig-zag from the block's back to the mount
        xs0 = x_block_m + g.block_length_m
        n = 2 * g.spring_coils
        xs = np.linspace(xs0, xm, n + 3)
        ys = np.zeros(n + 3)
        ys[1:-1:2] = g.spring_amplitude_m
        ys[2:-1:2] = -g.spring_amplitude_m
        ys[-2] = 0.0
        cv2.polylines(img, [self._pts(np.column_stack((xs, ys)))], False, _SPRING, 2, cv2.LINE_AA, _SHIFT)
        # block: contact face at x_block_m, standing on the ground; plain near the face
        h = g.block_height_m / 2
        L = g.block_length_m
        self._fill(img, self._rect(x_block_m, x_block_m + L, -h, h), _BLOCK)
        self._fill(img, self._rect(x_block_m + 0.55 * L, x_block_m + L, -h, h), _BLOCK_DARK)
        # arm: rod from off-screen left, tool pad whose leading face is the tip
        self._fill(img, self._rect(-big, x_arm_m - g.pad_length_m + 1e-4, -g.rod_half_height_m, g.rod_half_height_m),
                   _ROD)
        self._fill(img, self._rect(x_arm_m - g.pad_length_m, x_arm_m, -g.pad_half_height_m, g.pad_half_height_m), _PAD)
        if self.blur_sigma_px > 0:
            cv2.GaussianBlur(band, (0, 0), self.blur_sigma_px, dst=band)
        # lighting: slow gain/offset drift (lookup table), then sensor noise
        if self.lighting:
            ph = self._phase
            a = self.lighting
            gain = 1.0 + a * (0.6 * math.sin(2 * math.pi * t_s / 7.3 + ph[0]) + 0.4 * math.sin(2 * math.pi * t_s / 2.9 + ph[1]))
            bias = 40.0 * a * math.sin(2 * math.pi * t_s / 11.0 + ph[2])
            lut = np.clip(np.arange(256) * gain + bias, 0, 255).astype(np.uint8)
            cv2.LUT(img, lut, dst=img)
        if self._noise:
            k = self.frame_number(t_s)
            plus, minus = self._noise[(k * 7 + (k // len(self._noise))) % len(self._noise)]
            cv2.add(img, plus, dst=img)
            cv2.subtract(img, minus, dst=img)
        return img
