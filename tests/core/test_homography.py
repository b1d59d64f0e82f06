"""The homography camera model (master/homography.py): bounded work on hostile input."""

from __future__ import annotations

import numpy as np

from master import homography
from master.vision import Calibration, localise_block


def test_a_degenerate_homography_cannot_make_the_strip_allocate_more_than_a_few_image_widths():
    img = np.full((240, 320, 3), 128, np.uint8)
    # a near-singular map: the axis squeezed into a few pixels, its visible range enormous
    H = ((1e-3, 0.0, 160.0), (0.0, -1e-3, 120.0), (0.0, 0.0, 1.0))
    cal = Calibration(px_per_m=2000.0, x0_px=160.0, row_px=120.0, angle_rad=0.0, H=H)
    strip, _x0, lo, hi = homography.strip(img, cal, 0.019, 0.030)
    assert strip.shape[1] <= homography.MAX_STRIP_WIDTHS * 320 and strip.shape[0] <= 240
    assert localise_block(img, cal) is None  # nothing there, and no crash
