"""The camera scene's data: the calibration target and the sizes of the scene's parts.

Pure data (floor 1). The slave's renderer (``slave.camera``) draws the truth; the master's vision
(``master.vision``) uses its belief; both are values of these types.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CalibrationTarget", "SceneGeometry"]


@dataclass(frozen=True)
class CalibrationTarget:
    """The calibration target as printed: dots at ``x_m`` along the axis, ``below_axis_m`` under it,
    ``radius_m`` their radius.

    One type for both sides: the slave's camera draws the site's true target, the master's vision holds
    its copy of the target's data sheet (two values of this type, equal unless the data sheet is wrong).
    """

    x_m: tuple[float, ...] = (0.0, 0.05, 0.10)
    below_axis_m: float = 0.05
    radius_m: float = 0.004
    # more rows of dots (a grid): with them the master's camera model is a homography (master/homography.py),
    # which a perspective image needs; the three dots on one line give the flat model only
    rows_below_axis_m: tuple[float, ...] = ()


@dataclass(frozen=True)
class SceneGeometry:
    """Physical sizes of the scene's parts (m). The block's face is x_b, the arm tip x_a.

    The slave's camera draws the true sizes; the master's vision uses its belief of them for the line frame
    and for where to look.
    """

    block_length_m: float = 0.03
    block_height_m: float = 0.07
    spring_length_m: float = 0.05
    spring_amplitude_m: float = 0.012
    spring_coils: int = 7
    mount_length_m: float = 0.012
    mount_height_m: float = 0.09
    rod_half_height_m: float = 0.005
    pad_length_m: float = 0.015
    pad_half_height_m: float = 0.015
    ground_below_axis_m: float = 0.035

    @property
    def block_band_m(self) -> tuple[float, float]:
        """Heights (y, m) where a scan along the axis crosses the block but never the arm."""
        return self.pad_half_height_m + 0.004, self.block_height_m / 2 - 0.005

    @property
    def arm_band_m(self) -> tuple[float, float]:
        """Heights (y, m) where a scan along the axis runs inside the rod and the tool pad."""
        h = 0.7 * self.rod_half_height_m
        return -h, h
