"""Image perturbations: the GUIDE's fixed perturbed condition and training augmentation.

The perturbed condition (applied to preprocessed images so every source gets the same one):
with probability 0.5 one axis-aligned rectangle covering 10-30% of the image area is set to the
image's background level (occlusion), and every image is shifted by up to 10% of its size on
each axis (jitter; the uncovered margin becomes background).
"""

from __future__ import annotations

import cv2
import numpy as np

from models.protocol import OCCLUDED_ARC_AREA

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


def object_box(image: np.ndarray) -> tuple[int, int, int, int]:
    """(top, left, height, width) of the object's bright returns: the bounding box of pixels
    above the midpoint between the background level and the maximum (the whole image if flat)."""
    level = background_level(image)
    peak = float(image.max())
    if peak <= level:
        return 0, 0, image.shape[0], image.shape[1]
    rows, cols = np.nonzero(image > level + 0.5 * (peak - level))
    top, left = int(rows.min()), int(cols.min())
    return top, left, int(rows.max()) - top + 1, int(cols.max()) - left + 1


def occlude_object(image: np.ndarray, rng: np.random.Generator, area_fraction: tuple[float, float]) -> np.ndarray:
    """Set one rectangle covering ``area_fraction`` (a range) of the object's box to the
    background level; the rectangle lies inside the box (the occluded-arc condition)."""
    top, left, bh, bw = object_box(image)
    area = rng.uniform(*area_fraction) * bh * bw
    aspect = np.exp(rng.uniform(np.log(0.5), np.log(2.0)))
    rh = int(np.clip(round(np.sqrt(area * aspect)), 1, bh))
    rw = int(np.clip(round(area / rh), 1, bw))
    rh = int(np.clip(round(area / rw), 1, bh))
    y = top + int(rng.integers(0, bh - rh + 1))
    x = left + int(rng.integers(0, bw - rw + 1))
    out = image.copy()
    out[y:y + rh, x:x + rw] = background_level(image)
    return out


def occluded_arc_look(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A look from inside the occluded arc: the large occluder, then the perturbed jitter."""
    return jitter(occlude_object(image, rng, OCCLUDED_ARC_AREA), rng)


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
