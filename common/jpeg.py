"""JPEG camera frames: encoding on the slave, and decoding *untrusted* frames on the master.

Pure functions on bytes and arrays (floor 1). A frame that arrives is checked from its header before any
pixel is decoded (a header that declares 60000 x 60000 is refused without allocating); every refusal is a
:class:`FrameError` with a fault code from :data:`FAULTS`.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["FAULTS", "EMPTY", "NOT_JPEG", "TRUNCATED", "UNDECODABLE", "WRONG_SIZE", "TOO_LARGE", "STALE",
           "FrameError", "jpeg_dimensions", "decode_frame", "encode_jpeg"]


def encode_jpeg(image: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of a BGR uint8 image (OpenCV's encoder, 4:2:0)."""
    q = int(quality)
    if not 1 <= q <= 100:
        raise ValueError(f"JPEG quality must be 1..100, got {quality!r}")
    ok, buf = cv2.imencode(".jpg", image, (cv2.IMWRITE_JPEG_QUALITY, q))
    if not ok:  # pragma: no cover - OpenCV refuses only impossible images
        raise ValueError("cv2.imencode refused the image")
    return buf.tobytes()


EMPTY = "empty"               # no bytes (or not bytes at all)
NOT_JPEG = "not_jpeg"         # does not start with a JPEG start-of-image marker
TRUNCATED = "truncated"       # ends before its header or before the end-of-image marker
UNDECODABLE = "undecodable"   # malformed header, or the decoder gave up
WRONG_SIZE = "wrong_size"     # width x height is not the expected one
TOO_LARGE = "too_large"       # the header declares more pixels than allowed
STALE = "stale"               # captured too long before the newest slave time known, or out of order
FAULTS = (EMPTY, NOT_JPEG, TRUNCATED, UNDECODABLE, WRONG_SIZE, TOO_LARGE, STALE)

MAX_PIXELS = 4096 * 4096


class FrameError(ValueError):
    """A dropped frame: ``fault`` is a code from :data:`FAULTS`, ``message`` says what is wrong."""

    def __init__(self, fault: str, message: str):
        super().__init__(fault, message)
        self.fault = fault
        self.message = message

    def __str__(self) -> str:
        return f"{self.fault}: {self.message}"


# start-of-frame markers (baseline, progressive, lossless, ...); C4 (DHT), C8 (JPG), CC (DAC) are not
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01, 0xD8}


def jpeg_dimensions(jpeg) -> tuple[int, int]:
    """(height, width) from a JPEG's frame header, without decoding; :class:`FrameError` if there is none."""
    b = bytes(jpeg) if not isinstance(jpeg, bytes) else jpeg
    n = len(b)
    if n == 0:
        raise FrameError(EMPTY, "no bytes")
    if n < 4 or b[0] != 0xFF or b[1] != 0xD8:
        raise FrameError(NOT_JPEG, f"no JPEG start-of-image marker (first bytes {b[:4].hex()})")
    i = 2
    while True:
        if i >= n:
            raise FrameError(TRUNCATED, f"ends at byte {n} before a frame header")
        if b[i] != 0xFF:
            raise FrameError(UNDECODABLE, f"expected a marker at byte {i}, found 0x{b[i]:02x}")
        while i < n and b[i] == 0xFF:  # fill bytes
            i += 1
        if i >= n:
            raise FrameError(TRUNCATED, f"ends at byte {n} inside a marker")
        m = b[i]
        i += 1
        if m in _STANDALONE:
            continue
        if m == 0xD9:
            raise FrameError(UNDECODABLE, "end-of-image marker before any frame header")
        if m == 0xDA:
            raise FrameError(UNDECODABLE, "scan data before any frame header")
        if i + 2 > n:
            raise FrameError(TRUNCATED, f"ends at byte {n} inside segment 0x{m:02x}")
        length = (b[i] << 8) | b[i + 1]
        if length < 2:
            raise FrameError(UNDECODABLE, f"segment 0x{m:02x} has length {length}")
        if m in _SOF:
            if i + 7 > n:
                raise FrameError(TRUNCATED, f"ends at byte {n} inside the frame header")
            h = (b[i + 3] << 8) | b[i + 4]
            w = (b[i + 5] << 8) | b[i + 6]
            if h == 0 or w == 0:
                raise FrameError(UNDECODABLE, f"frame header declares {w}x{h}")
            return h, w
        i += length


def decode_frame(jpeg, expected_shape=None, *, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Untrusted JPEG bytes -> BGR uint8 image (H, W, 3); :class:`FrameError` if it must be dropped.

    ``expected_shape``: (height, width[, 3]) the frame must have, checked from
    the header before any pixel is decoded. A frame must end with its
    end-of-image marker (a truncated transfer is refused, not shown half-grey).
    """
    if not isinstance(jpeg, (bytes, bytearray, memoryview)):
        raise FrameError(EMPTY, f"expected bytes, got {type(jpeg).__name__}")
    h, w = jpeg_dimensions(jpeg)
    if h * w > max_pixels:
        raise FrameError(TOO_LARGE, f"header declares {w}x{h} = {w * h} pixels, at most {max_pixels} allowed")
    if expected_shape is not None and (h, w) != (int(expected_shape[0]), int(expected_shape[1])):
        raise FrameError(WRONG_SIZE, f"frame is {w}x{h}, expected {int(expected_shape[1])}x{int(expected_shape[0])}")
    if b"\xff\xd9" not in bytes(jpeg[-32:]):
        raise FrameError(TRUNCATED, f"no end-of-image marker in the last bytes of {len(jpeg)}")
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise FrameError(UNDECODABLE, "the JPEG decoder gave up")
    if img.shape[:2] != (h, w):  # pragma: no cover - a decoder disagreeing with the header
        raise FrameError(UNDECODABLE, f"decoded {img.shape[1]}x{img.shape[0]}, header said {w}x{h}")
    return img


# ---------------------------------------------------------------------------------------------
# Scene knowledge and calibration
# ---------------------------------------------------------------------------------------------
