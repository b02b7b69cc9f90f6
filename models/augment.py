"""Image perturbations: the GUIDE's fixed perturbed condition and training augmentation.

The perturbed condition (applied to preprocessed images so every source gets the same one):
with probability 0.5 one axis-aligned rectangle covering 10-30% of the image area is set to the
image's background level (occlusion), and every image is shifted by up to 10% of its size on
each axis (jitter; the uncovered margin becomes background).
"""

from __future__ import annotations

import cv2
import numpy as np

OCCLUSION_PROBABILITY = 0.5
OCCLUSION_AREA = (0.10, 0.30)
JITTER_FRACTION = 0.10
RECROP_FRACTION = (0.70, 1.00)
"""Side lengths, as fractions of the original crop, of the random re-crops (test and training)."""


def background_level(image: np.ndarray) -> float:
    return float(np.median(image))


def occlude(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Set one random rectangle of 10-30% of the area to the background level."""
    h, w = image.shape
    area = rng.uniform(*OCCLUSION_AREA) * h * w
    aspect = np.exp(rng.uniform(np.log(0.5), np.log(2.0)))
    rh = int(np.clip(round(np.sqrt(area * aspect)), 1, h))
    rw = int(np.clip(round(area / rh), 1, w))
    top = int(rng.integers(0, h - rh + 1))
    left = int(rng.integers(0, w - rw + 1))
    out = image.copy()
    out[top:top + rh, left:left + rw] = background_level(image)
    return out


def jitter(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Shift by up to 10% of the size on each axis (integer pixels), filling with background."""
    h, w = image.shape
    dx = int(rng.integers(-int(JITTER_FRACTION * w), int(JITTER_FRACTION * w) + 1))
    dy = int(rng.integers(-int(JITTER_FRACTION * h), int(JITTER_FRACTION * h) + 1))
    shift = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(image, shift, (w, h), flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=background_level(image))


def perturb(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The GUIDE's perturbed condition for one look."""
    if rng.random() < OCCLUSION_PROBABILITY:
        image = occlude(image, rng)
    return jitter(image, rng)


def recrop(image: np.ndarray, rng: np.random.Generator, centred: bool = True) -> np.ndarray:
    """A random sub-crop of 70-100% of each side (independent, so the aspect changes too),
    around the centre or, for training, anywhere inside the crop."""
    h, w = image.shape[:2]
    ch = max(2, int(round(h * rng.uniform(*RECROP_FRACTION))))
    cw = max(2, int(round(w * rng.uniform(*RECROP_FRACTION))))
    if centred:
        top, left = (h - ch) // 2, (w - cw) // 2
    else:
        top, left = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    return image[top:top + ch, left:left + cw]
