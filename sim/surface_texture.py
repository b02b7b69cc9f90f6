"""The turntable plate's slow reflectivity texture: what the real plate shows beyond speckle.

The real empty plate (the 38 training-sector ``object`` crops of ``rotating-platform``) holds
brighter and darker patches a few centimetres across on top of its speckle: 17% of the variance
of its glint-clipped levels lies in a 4 px Gaussian local mean, against 6%
for a render of a uniform plate (`sim.crop_statistics.slow_variance_share`), where only the beam and pulse response correlate neighbouring
cells. Modelled as a log-normal reflectivity field fixed to the plate (it turns with the
turntable, as the real plate's patches do):

    factor(x, y) = 10^(level_db * g(x, y) / 10) / mean,

with ``g`` a unit Gaussian random field of correlation length ``length_m`` (covariance
exp(-d^2 / (2 length^2))) and the mean taken over the plate, so the plate's mean reflectivity stays
`sim.appearance.SimAppearance.plate_reflectivity`. One field per scene, from a fixed seed: one
physical plate, seen in every recording.

Only first hits on the plate see the texture (`sonar_render.RayHits.reflectivity_factor`); the
plate seen through a thin shell or via the double bounce keeps its mean reflectivity.
"""

from __future__ import annotations

import math

import numpy as np

TEXTURE_CELLS = 256
"""Cells per side of the field: 1.7 mm on the 0.44 m plate, finer than a range bin or a beam there."""
TEXTURE_SEED = 0
"""Seed of the plate's field (one plate)."""


def plate_texture(side_m: float, length_m: float, level_db: float, seed: int = TEXTURE_SEED) -> np.ndarray:
    """(TEXTURE_CELLS, TEXTURE_CELLS) float32 reflectivity factors over a square plate of `side_m`
    (rows along the plate's y axis, columns along x), mean 1 (see the module docstring)."""
    if not (side_m > 0 and length_m > 0 and math.isfinite(side_m) and math.isfinite(length_m)):
        raise ValueError(f"plate side and texture length must be finite and > 0, got {side_m}, {length_m}")
    if not (level_db >= 0 and math.isfinite(level_db)):
        raise ValueError(f"texture level must be finite and >= 0 dB, got {level_db}")
    white = np.random.default_rng(seed).standard_normal((TEXTURE_CELLS, TEXTURE_CELLS))
    # Filtered in the Fourier domain (a periodic field, free of border effects): the covariance
    # exp(-d^2 / (2 L^2)) has the spectral density exp(-2 pi^2 L^2 f^2), whose square root filters.
    frequency = np.fft.fftfreq(TEXTURE_CELLS, d=side_m / TEXTURE_CELLS)
    squared = frequency[:, None] ** 2 + frequency[None, :] ** 2
    field = np.fft.ifft2(np.fft.fft2(white) * np.exp(-(math.pi * length_m) ** 2 * squared)).real
    field = (field - field.mean()) / field.std()
    factor = np.power(10.0, level_db * field / 10.0)
    return (factor / factor.mean()).astype(np.float32)


def texture_at(texture: np.ndarray, side_m: float, local_xy: np.ndarray) -> np.ndarray:
    """Factor of the nearest cell of `texture` at each point (plate frame, metres, (n, 2)); points
    off the plate read the nearest edge cell."""
    cells = texture.shape[0]
    index = np.floor((np.asarray(local_xy, dtype=np.float64) / side_m + 0.5) * cells).astype(np.int64)
    np.clip(index, 0, cells - 1, out=index)
    return texture[index[:, 1], index[:, 0]]

