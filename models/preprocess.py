"""One preprocessing function for every image source (real turntable crops and rendered sonar).

grayscale -> float -> resize to a fixed square (no padding) -> per-image robust normalisation.

Why no padding: crop boxes are fixed per real sequence, so a constant-colour pad that outlines
the crop would let the CNN read the crop size and identify the sequence (GUIDE). Resizing the
whole crop to the square keeps no border; the aspect distortion that remains is removed as a
cue by training with random re-crops of random aspect (models/augment.py), and measured by
``test_accuracy_recropped``.

Why per-image normalisation: the median (the background level of a sonar crop) goes to 0 and
the spread to 1, so gain differences between sequences, sensors and the simulator do not
become class cues.
"""

from __future__ import annotations

import cv2
import numpy as np

INPUT_SIZE = 64
"""Side of the square image the CNN and the orientation estimator see."""

_CLIP = (-3.0, 10.0)
_SPREAD_PERCENTILE = 99.0
"""The spread is this percentile's distance above the median (the background)."""


def to_gray(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"expected a 2-D grayscale or 3-channel image, got shape {image.shape}")
    return image


def preprocess(image: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """Any 8-bit or float sonar image -> float32 (size, size), background 0, robust unit spread."""
    image = to_gray(image).astype(np.float32)
    if image.size == 0 or min(image.shape) < 2:
        raise ValueError(f"image too small to preprocess: shape {image.shape}")
    if not np.all(np.isfinite(image)):
        raise ValueError("image contains NaN or infinite values")
    resized = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    background, top = _median_and_percentile(resized, _SPREAD_PERCENTILE)
    spread = top - background
    scale = spread if spread > 1e-6 else 1.0
    return np.clip((resized - background) / scale * 3.0, *_CLIP).astype(np.float32)


def _median_and_percentile(values: np.ndarray, percentile: float) -> tuple[np.floating, np.floating]:
    """``np.median(values)`` and ``np.percentile(values, percentile)`` (linear interpolation),
    equal to them bit for bit and in their dtype, from one partial sort: the two numpy calls
    cost a third of a look's preprocessing in Python overhead alone."""
    flat = values.ravel()
    n = flat.size
    position = (n - 1) * (percentile / 100.0)
    low = int(np.floor(position))
    high = min(low + 1, n - 1)
    middle = ((n - 1) // 2, n // 2)
    part = np.partition(flat, sorted({*middle, low, high}))
    median = np.mean(part[list(middle)]) if n % 2 == 0 else part[n // 2]
    a, b, t = part[low], part[high], float(position - low)
    # numpy's lerp, in the values' dtype: from the nearer end, so that t = 1 gives b exactly
    interpolated = b - (b - a) * (1.0 - t) if t >= 0.5 else a + (b - a) * t
    return median, interpolated
