"""Image perturbations: the GUIDE's fixed perturbed condition and training augmentation.

The perturbed condition (applied to preprocessed images so every source gets the same one):
with probability 0.5 one axis-aligned rectangle covering 10-30% of the image area is set to the
image's background level (occlusion), and every image is shifted by up to 10% of its size on
each axis (jitter; the uncovered margin becomes background).

The sonar-appearance augmentation (:func:`sonar_appearance`, training only, off by default) draws
the parts of a sonar's image chain that the per-image normalisation does not remove (it removes
gain and offset): the display's power law, an incoherent noise floor that greys the shadows, and
the width of the point-spread function.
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
DISPLAY_EXPONENT = (0.6, 1.6)
"""Range of the display power law's exponent (log-uniform): levels -> 255 (level / 255) ** e."""
NOISE_FLOOR_LEVEL = (0.0, 0.25)
"""Range of the noise floor's mean amplitude, as a share of the 8-bit display range."""
PSF_BLUR_PX = (0.0, 1.2)
"""Range of the extra Gaussian blur, in pixels, drawn per image axis (range and bearing apart)."""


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


def display_power_law(levels: np.ndarray, exponent: float) -> np.ndarray:
    """Levels in [0, 1] through the display's power law ``levels ** exponent`` (0 and 1 stay)."""
    return levels ** np.float32(exponent)


def add_noise_floor(levels: np.ndarray, mean: float, rng: np.random.Generator) -> np.ndarray:
    """Levels in [0, 1] plus an incoherent noise floor: a Rayleigh amplitude field of mean `mean`,
    added in power (``sqrt(a^2 + n^2)``), so no-echo pixels become grey speckle of that mean and
    bright returns barely move."""
    # a Rayleigh amplitude with mean m has scale m / sqrt(pi / 2)
    noise = rng.rayleigh(mean / np.sqrt(np.pi / 2.0), levels.shape).astype(np.float32)
    return np.sqrt(levels * levels + noise * noise)


def psf_blur(levels: np.ndarray, sigma_range_px: float, sigma_bearing_px: float) -> np.ndarray:
    """A wider point-spread function: a Gaussian blur of its own width along each image axis
    (rows run along range, columns across bearing in a crop)."""
    return cv2.GaussianBlur(levels, (0, 0), sigmaX=max(float(sigma_bearing_px), 1e-3),
                            sigmaY=max(float(sigma_range_px), 1e-3), borderType=cv2.BORDER_REFLECT)


def sonar_appearance(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """An 8-bit-scale sonar crop (float or uint8, levels 0-255) as another sonar chain might show
    it: each of :func:`display_power_law` (exponent log-uniform in `DISPLAY_EXPONENT`),
    :func:`add_noise_floor` (mean uniform in `NOISE_FLOOR_LEVEL`) and :func:`psf_blur` (each axis
    uniform in `PSF_BLUR_PX`) applied with probability 0.5, in that order. Returns float32 levels
    in [0, 255] of the input's shape."""
    levels = np.asarray(image, dtype=np.float32)
    if levels.ndim != 2:
        raise ValueError(f"sonar_appearance expects a 2-D grayscale crop, got shape {levels.shape}")
    out = np.clip(levels, 0.0, 255.0) / np.float32(255.0)
    if rng.random() < 0.5:
        out = display_power_law(out, float(np.exp(rng.uniform(*np.log(DISPLAY_EXPONENT)))))
    if rng.random() < 0.5:
        out = add_noise_floor(out, rng.uniform(*NOISE_FLOOR_LEVEL), rng)
    if rng.random() < 0.5:
        out = psf_blur(out, *rng.uniform(*PSF_BLUR_PX, size=2))
    return (np.clip(out, 0.0, 1.0) * np.float32(255.0)).astype(np.float32)
