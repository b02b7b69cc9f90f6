"""Polar-to-fan (Cartesian) conversion, with the remap tables built once per configuration.

The fan image is a top-down view of the sonar's field of view with square pixels: the sensor
sits below the bottom edge at the horizontal centre, range grows upwards, starboard is to the
right. Pixels outside the fan are 0 (and label 0).

With `SonarConfig.beam_blocks` (the default) each beam is drawn as a block across its azimuth width,
as in ARIS images (real crops: 64% of horizontally adjacent pixels are exactly equal, beams about
2.75 px wide): the map's beam coordinate is rounded to the nearest beam, and every pixel of one
row of a block samples the range where that row crosses the beam's centre line, so a block's row
is one value; the bilinear remap blends along range only (a pixel never skips a range sample, as
nearest sampling would where pixels are coarser than range bins). Sampling each pixel at its own
range instead blends neighbouring range samples differently across the block, and only 26% of
adjacent pixels of the rendered crops were equal. Otherwise the remap is bilinear in both.

Images go through one bilinear `cv2.remap` with float maps (CV_32FC1): with OpenCV 5's SIMD remap
these are faster than the fixed-point CV_16SC2 maps for 8-bit images (about 190 vs 250 us for the
ARIS fan on the project's benchmark machine). Labels use nearest-cell fixed-point maps; the scene
converts them only when a caller asks for them.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from sonar_render.config import SonarConfig

_OUTSIDE = -10.0
"""Map coordinate for pixels outside the fan: far enough out that the constant border fills them."""


class FanConverter:
    """Remaps polar images of one `SonarConfig` into its fan; get one with `fan_converter`."""

    def __init__(self, config: SonarConfig) -> None:
        self.config = config
        half_fov = math.radians(0.5 * config.azimuth_fov_deg)
        self.width_m = 2.0 * config.range_max_m * math.sin(half_fov)
        self.near_m = config.range_min_m * math.cos(half_fov)
        self.metres_per_px = self.width_m / config.fan_width_px
        self.width_px = config.fan_width_px
        self.height_px = int(math.ceil((config.range_max_m - self.near_m) / self.metres_per_px))

        cols, rows = np.meshgrid(np.arange(self.width_px), np.arange(self.height_px))
        range_m, azimuth_deg = self.pixel_to_range_azimuth(cols, rows)
        beam_coord = (azimuth_deg - config.beam_angles_deg[0]) / config.beam_spacing_deg
        inside = (
            (range_m >= config.range_min_m)
            & (range_m <= config.range_max_m)
            & (np.abs(azimuth_deg) <= 0.5 * config.azimuth_fov_deg)
        )
        # Clamp inside the fan so edge pixels interpolate from the edge cells, not from black.
        beam_coord = np.clip(beam_coord, 0, config.num_beams - 1)
        if config.beam_blocks:
            # Each beam a block: its own column, never a blend, and within one row of the block one
            # range sample, where the row crosses the beam's centre line (so every pixel of it is
            # equal, as in ARIS frames); rows still blend along range.
            beam_coord = np.rint(beam_coord)
            centre_deg = config.beam_angles_deg[0] + beam_coord * config.beam_spacing_deg
            forward_m = config.range_max_m - (rows + 0.5) * self.metres_per_px
            range_m = np.where(inside, forward_m / np.cos(np.radians(centre_deg)), range_m)
        bin_coord = (range_m - config.range_min_m) / config.range_bin_m - 0.5
        map_x = np.where(inside, beam_coord, _OUTSIDE).astype(np.float32)
        map_y = np.where(inside, np.clip(bin_coord, 0, config.num_range_bins - 1), _OUTSIDE).astype(np.float32)
        self._linear_maps = (map_x, map_y)
        self._nearest_maps = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2, nninterpolation=True)
        self.inside = inside

    def pixel_to_range_azimuth(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Range (m) and azimuth (deg, positive to starboard) of fan pixel centres."""
        lateral_m = (np.asarray(col) + 0.5) * self.metres_per_px - 0.5 * self.width_m
        forward_m = self.config.range_max_m - (np.asarray(row) + 0.5) * self.metres_per_px
        return np.hypot(lateral_m, forward_m), np.degrees(np.arctan2(lateral_m, forward_m))

    def range_azimuth_to_pixel(self, range_m: np.ndarray, azimuth_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional fan pixel (col, row) of a point at range (m) and azimuth (deg)."""
        azimuth = np.radians(azimuth_deg)
        col = (np.asarray(range_m) * np.sin(azimuth) + 0.5 * self.width_m) / self.metres_per_px - 0.5
        row = (self.config.range_max_m - np.asarray(range_m) * np.cos(azimuth)) / self.metres_per_px - 0.5
        return col, row

    def image(self, polar: np.ndarray) -> np.ndarray:
        """Fan of a polar image (uint8 or float32): bilinear, or with `SonarConfig.beam_blocks` the
        nearest beam across azimuth and linear along range."""
        return cv2.remap(polar, *self._linear_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def labels(self, polar_labels: np.ndarray) -> np.ndarray:
        """Fan of a polar label image, nearest cell (labels are never blended)."""
        return cv2.remap(
            polar_labels, *self._nearest_maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )


@functools.lru_cache(maxsize=16)
def fan_converter(config: SonarConfig) -> FanConverter:
    """The (cached) converter for `config`: the remap tables are built on first use only."""
    return FanConverter(config)
