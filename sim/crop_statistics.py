"""Summary statistics of sonar crops: what simulator calibration fits and the realism report compares.

Real and rendered crops are read the same way (8-bit grayscale fan crops, range along the rows
with the far side at the top, bearing along the columns) and described by a few numbers a sonar
operator would look at:

- ``background_level`` / ``object_level``: median of the crop's border ring, and mean of its
  brightest tenth (the echo), both in display levels / 255;
- ``contrast``: ``object_level - background_level``;
- ``centre_contrast``: mean of the crop's central box (`CENTRE_SHARE` of each side) minus the
  background level: whether the object's body returns more than what it stands on (real lying
  bottles: a bright body; a rendered smooth cylinder: a glint line over a dark body and shadow),
  which the brightest tenth alone does not say;
- ``dark_fraction``: share of pixels below `DARK_LEVEL` (no echo or acoustic shadow);
- ``speckle_length_range_px`` / ``speckle_length_bearing_px``: correlation length of the
  crop's texture (the image minus its local mean) along each axis, the sum of its
  autocorrelation at lags 1..`MAX_LAG` in pixels: independent per-pixel speckle gives about 0,
  speckle blurred by a beam or pulse response a few pixels;
- ``bright_depth``: range extent (5th to 95th percentile of the rows) of the bright pixels (the
  brightest tenth), as a share of the crop's height: how deep into the object echoes come from;
- ``front_share``: share of those bright pixels in the nearest quarter of that extent (1: every
  echo at the front edge);
- ``port_balance``: mean level of the crop's left (port) half minus its right (starboard) half:
  which side of the object the across-fan beam pattern lights the brighter (real crops +0.035 on
  the mean of the objects, the target lying to starboard of the fan's centre; a flat pattern 0);
- ``width_px`` / ``height_px``: the crop's size, which sets the object's scale after resizing.

`crop_statistics` describes one crop; `summarise` pools crops into mean and standard deviation
per statistic; `standardised_distance` compares two summaries in units of the reference's spread.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import cv2
import numpy as np

STATISTICS = ("background_level", "object_level", "contrast", "centre_contrast", "dark_fraction", "speckle_length_range_px",
              "speckle_length_bearing_px", "bright_depth", "front_share", "port_balance", "width_px", "height_px")
"""Names of the statistics, in report order."""

DARK_LEVEL = 0.2
"""Display level (/255) below which a pixel counts as dark (real crops' backgrounds sit near 0.4)."""
BRIGHT_SHARE = 0.1
"""Share of a crop's pixels that count as its bright returns."""
BORDER_SHARE = 0.15
"""Width of the border ring (share of each side) whose median is the background level."""
CENTRE_SHARE = 0.4
"""Side of the central box (share of each side) whose mean is compared with the background: the
real crops are drawn around the object, so their centre is its body."""
TEXTURE_SIGMA_PX = 3.0
"""Gaussian width of the local mean removed before measuring texture correlation."""
MAX_LAG = 4
"""Largest lag (px) of the correlation length."""
MIN_SIDE_PX = 8
"""Smallest crop side these statistics are defined for."""


def _gray(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3:
        image = image[..., 0]
    if image.ndim != 2 or min(image.shape) < MIN_SIDE_PX:
        raise ValueError(f"crop must be a 2-D image at least {MIN_SIDE_PX} px a side, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"crop must be 8-bit (display levels), got {image.dtype}")
    return image.astype(np.float32) / 255.0


def _autocorrelation(texture: np.ndarray, axis: int, max_lag: int = MAX_LAG) -> list[float]:
    """Autocorrelation of a zero-mean texture along `axis` at lags 1..`max_lag` (zeros if it is flat)."""
    variance = float(np.mean(texture * texture))
    if variance <= 0.0:
        return [0.0] * max_lag
    correlations = []
    for lag in range(1, max_lag + 1):
        a = np.take(texture, range(lag, texture.shape[axis]), axis=axis)
        b = np.take(texture, range(0, texture.shape[axis] - lag), axis=axis)
        correlations.append(float(np.mean(a * b)) / variance)
    return correlations


def _correlation_length(texture: np.ndarray, axis: int) -> float:
    return sum(_autocorrelation(texture, axis))


SPECKLE_SIGMA_PX = 6.0
"""Gaussian width of the local mean `speckle_autocorrelation` removes: wider than
`TEXTURE_SIGMA_PX`, so the correlation at lags of 3-4 px (a beam and more) stays measurable."""
GLINT_CLIP_QUANTILE = 0.97
"""`speckle_autocorrelation` clips a crop's levels at this quantile first: the real plate's few
bolt glints (blobs several beams wide) would otherwise set its correlation, not the speckle."""


def _clipped_centre(image: np.ndarray, min_side: int) -> np.ndarray:
    """The central 60% of a crop of one surface (no edge), clipped at `GLINT_CLIP_QUANTILE`; at
    least `min_side` px a side."""
    crop = _gray(image)
    rows, cols = crop.shape
    centre = crop[round(0.2 * rows) : round(0.8 * rows), round(0.2 * cols) : round(0.8 * cols)]
    if min(centre.shape) < min_side:
        raise ValueError(f"crop of shape {crop.shape} is too small: its centre must be {min_side} px a side")
    return np.minimum(centre, np.float32(np.quantile(centre, GLINT_CLIP_QUANTILE)))


def speckle_autocorrelation(image: np.ndarray, max_lag: int = MAX_LAG) -> tuple[np.ndarray, np.ndarray]:
    """Autocorrelation of the speckle of a crop of one uniform surface (the empty turntable plate)
    at lags 1..`max_lag` px, along range (rows) and across beams (columns).

    The speckle is the crop's central 60% (no plate edge), clipped at `GLINT_CLIP_QUANTILE`, minus
    its local mean (Gaussian of `SPECKLE_SIGMA_PX`): what the beam and pulse response set.
    """
    centre = _clipped_centre(image, min_side=2 * max_lag + 1)
    texture = centre - cv2.GaussianBlur(centre, (0, 0), SPECKLE_SIGMA_PX)
    if not np.any(texture):
        raise ValueError("crop has no texture (constant levels)")
    return np.array(_autocorrelation(texture, 0, max_lag)), np.array(_autocorrelation(texture, 1, max_lag))


SLOW_SIGMA_PX = 4.0
"""Gaussian width of the local mean whose variance `slow_variance_share` measures: beyond what the
beam and pulse response correlate (lags of 1-3 px)."""


def slow_variance_share(image: np.ndarray) -> float:
    """Share of the variance of a crop of one uniform surface that lies in its local mean (Gaussian
    of `SLOW_SIGMA_PX`), from the same central 60% clipped at `GLINT_CLIP_QUANTILE` as
    `speckle_autocorrelation`: small for speckle alone, more where the surface has a texture."""
    centre = _clipped_centre(image, min_side=2)
    variance = float(centre.var())
    if variance <= 0.0:
        raise ValueError("crop has no texture (constant levels)")
    slow = cv2.GaussianBlur(centre, (0, 0), SLOW_SIGMA_PX)
    return float(np.mean((slow - centre.mean()) ** 2)) / variance


def crop_statistics(image: np.ndarray) -> dict[str, float]:
    """The statistics (`STATISTICS`) of one 8-bit crop (rows: range, far side first)."""
    crop = _gray(image)
    rows, cols = crop.shape
    br, bc = max(1, round(BORDER_SHARE * rows)), max(1, round(BORDER_SHARE * cols))
    border = np.concatenate([crop[:br].ravel(), crop[-br:].ravel(), crop[br:-br, :bc].ravel(), crop[br:-br, -bc:].ravel()])
    background = float(np.median(border))
    threshold = float(np.quantile(crop, 1.0 - BRIGHT_SHARE))
    bright = crop >= threshold
    object_level = float(crop[bright].mean())
    bright_rows = np.nonzero(bright)[0].astype(np.float64)
    far, near = np.quantile(bright_rows, [0.05, 0.95])
    depth = near - far
    front = float(np.mean(bright_rows >= near - 0.25 * depth)) if depth > 0 else 1.0
    texture = crop - cv2.GaussianBlur(crop, (0, 0), TEXTURE_SIGMA_PX)
    cr, cc = round(0.5 * (1.0 - CENTRE_SHARE) * rows), round(0.5 * (1.0 - CENTRE_SHARE) * cols)
    centre = crop[cr : rows - cr, cc : cols - cc]
    return {
        "background_level": background,
        "object_level": object_level,
        "contrast": object_level - background,
        "centre_contrast": float(centre.mean()) - background,
        "dark_fraction": float(np.mean(crop < DARK_LEVEL)),
        "speckle_length_range_px": _correlation_length(texture, 0),
        "speckle_length_bearing_px": _correlation_length(texture, 1),
        "bright_depth": float(depth / rows),
        "front_share": front,
        "port_balance": float(crop[:, : cols // 2].mean() - crop[:, cols - cols // 2 :].mean()),
        "width_px": float(cols),
        "height_px": float(rows),
    }


def summarise(statistics: Iterable[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and standard deviation of each statistic over crops, with the crop count."""
    rows = list(statistics)
    if not rows:
        raise ValueError("no crops to summarise")
    table = np.array([[row[name] for name in STATISTICS] for row in rows], dtype=np.float64)
    return {name: {"mean": float(table[:, i].mean()), "std": float(table[:, i].std()), "crops": len(rows)}
            for i, name in enumerate(STATISTICS)}


def standardised_distance(candidate: Mapping[str, Mapping[str, float]], reference: Mapping[str, Mapping[str, float]],
                          relative_floor: float = 0.05) -> dict[str, float]:
    """Per statistic, |candidate mean - reference mean| over the reference's spread across crops
    (floored at ``relative_floor`` of the reference mean, so a statistic that barely varies in
    the reference cannot dominate)."""
    distance = {}
    for name in STATISTICS:
        ref = reference[name]
        scale = max(ref["std"], relative_floor * abs(ref["mean"]), 1e-6)
        distance[name] = abs(candidate[name]["mean"] - ref["mean"]) / scale
    return distance
