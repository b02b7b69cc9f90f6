"""Image formation: from the first hit of every ray to a polar sonar image and its labels.

The model, per ray that hits a surface inside the range window:

    energy = reflectivity * ray_weight * range_gain(r) * [(1 - f) cos(i) + f cos(i)^p]

``ray_weight`` is the elevation beam pattern (normalised so a beam's rays sum to 1),
``range_gain`` the two-way spreading and absorption with time-varied gain (`SonarConfig.range_gain`),
``i`` the incidence angle between the ray and the surface normal. The Lambertian term is
Lambert's cos^2 backscatter times the 1/cos(i) growth of the surface patch a ray intercepts; the
specular lobe (share ``f``, exponent ``p``) gives the bright glints of smooth objects.

A ray stands for a small cone, and on a surface seen at incidence ``i`` that cone's footprint
spans ``r * (d_el |n.t_el| + d_az |n.t_az|) / cos(i)`` metres of range (the sizes of the cone
times the range slope of the surface). Its energy is spread evenly over those bins, so a grazing
seafloor fills its range bins continuously rather than in streaks one bin per ray; a surface
facing the sensor puts all its energy into one bin (the highlight). Accumulation uses a
difference image (+e at the first bin, -e past the last, one ``np.bincount``) and a cumulative
sum along range.

Acoustic shadow needs no special case: a ray ends at its first hit, so nothing behind an
object returns. An optional azimuth blur adds side-lobe leakage. The additive noise floor is
added to the expected intensity before speckle, as the coherent sum of echo and receiver noise
it is; speckle then multiplies each cell by an independent Gamma(looks, 1/looks) draw (looks = 1:
exponential intensity, i.e. Rayleigh amplitude).

Labels: each cell gets the label of whichever label class put the most echo energy into it
(0 where no echo arrives), a per-bin ground truth of what the image shows.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from sonar_render.config import SonarConfig
from sonar_render.hits import RayHits

NO_ECHO_LABEL = 0
"""Label of cells that receive no echo (noise only)."""

_SIGNAL_EPSILON = 1e-12
"""Echo energy below this counts as none: the cumulative sum leaves rounding residue ~1e-18."""

_MIN_COS_INCIDENCE = 1e-3
"""Floor on cos(incidence) so edge-on hits give a finite (capped) footprint."""


@dataclasses.dataclass(frozen=True)
class PolarImage:
    """One sonar image in polar form: rows are range bins (row 0 nearest), columns beams (0 = port).

    intensity: (num_range_bins, num_beams) float32, relative intensity after gain, noise, speckle.
    labels:    (num_range_bins, num_beams) uint8, dominant label per cell, NO_ECHO_LABEL for none.
    """

    intensity: np.ndarray
    labels: np.ndarray


@dataclasses.dataclass(frozen=True)
class ImageBox:
    """Half-open pixel box: rows [row_start, row_stop), columns [col_start, col_stop)."""

    row_start: int
    row_stop: int
    col_start: int
    col_stop: int


def form_polar_image(
    config: SonarConfig,
    hits: RayHits,
    geom_reflectivity: np.ndarray,
    geom_label: np.ndarray,
    rng: np.random.Generator,
) -> PolarImage:
    """Form the polar image of `hits`.

    geom_reflectivity: per geom id, the surface's backscatter reflectivity (0..1).
    geom_label:        per geom id, a small non-negative integer label (uint8 range).
    rng:               source of the speckle; the only randomness.
    """
    if hits.num_rays != config.num_rays:
        raise ValueError(f"hits has {hits.num_rays} rays, config {config.num_rays}")
    num_bins, num_beams = config.num_range_bins, config.num_beams
    # Rows of the difference image have one extra slot past the last bin for the -e entries.
    row_length = num_bins + 1
    energy_by_label = _accumulate_echo(config, hits, geom_reflectivity, geom_label, row_length)

    if energy_by_label is None:
        echo_beam_major = np.zeros((num_beams, num_bins), dtype=np.float32)
        labels = np.zeros((num_bins, num_beams), dtype=np.uint8)
    else:
        label_values, energy = energy_by_label
        echo_beam_major = energy.sum(axis=0, dtype=np.float32) if len(label_values) > 1 else energy[0]
        labels = _dominant_labels(label_values, energy, echo_beam_major).T.copy()

    if config.sidelobe_level_db is not None:
        echo_beam_major = cv2.filter2D(
            echo_beam_major, -1, _sidelobe_kernel(config), borderType=cv2.BORDER_CONSTANT
        )
    mean_intensity = echo_beam_major.T + np.float32(config.noise_intensity)
    if config.speckle_enabled:
        intensity = mean_intensity * _speckle(config, rng, mean_intensity.shape)
    else:
        intensity = np.ascontiguousarray(mean_intensity)
    return PolarImage(intensity=intensity, labels=labels)


def _accumulate_echo(
    config: SonarConfig,
    hits: RayHits,
    geom_reflectivity: np.ndarray,
    geom_label: np.ndarray,
    row_length: int,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Echo energy per (label present, beam, bin) as float32, or None when no ray returns."""
    distance = hits.distance_m
    in_window = (hits.geom_id >= 0) & (distance >= config.range_min_m) & (distance < config.range_max_m)
    rays = np.flatnonzero(in_window)
    if rays.size == 0:
        return None
    r = distance[rays]
    geom = hits.geom_id[rays]
    normal = hits.normal[rays]

    cos_incidence = -np.einsum("ij,ij->i", normal, config.ray_directions[rays])
    np.clip(cos_incidence, _MIN_COS_INCIDENCE, 1.0, out=cos_incidence)
    # Surface range slope across the ray's cone, in elevation and in azimuth.
    slope = np.abs(np.einsum("ij,ij->i", normal, config.ray_elevation_tangents[rays]))
    slope *= np.radians(config.elevation_spacing_deg)
    slope += np.radians(config.sub_beam_spacing_deg) * np.abs(
        np.einsum("ij,ij->i", normal, config.ray_azimuth_tangents[rays])
    )
    footprint_bins = np.ceil(r * slope / (cos_incidence * config.range_bin_m))
    np.clip(footprint_bins, 1, config.max_footprint_bins, out=footprint_bins)
    footprint_bins = footprint_bins.astype(np.intp)

    centre_bin = ((r - config.range_min_m) / config.range_bin_m).astype(np.intp)
    first_bin = np.clip(centre_bin - footprint_bins // 2, 0, config.num_range_bins)
    stop_bin = np.minimum(first_bin + footprint_bins, config.num_range_bins)

    f = config.specular_fraction
    scattering = (1.0 - f) * cos_incidence + f * cos_incidence**config.specular_exponent
    energy_per_bin = (
        geom_reflectivity[geom] * config.ray_weights[rays] * config.range_gain[centre_bin] * scattering
    ) / footprint_bins

    ray_labels = geom_label[geom]
    label_values = np.flatnonzero(np.bincount(ray_labels))
    label_slot = np.zeros(int(label_values[-1]) + 1, dtype=np.intp)
    label_slot[label_values] = np.arange(len(label_values))
    num_slots = len(label_values)

    row_start = (label_slot[ray_labels] * config.num_beams + config.ray_beam_index[rays]) * row_length
    keys = np.concatenate([row_start + first_bin, row_start + stop_bin])
    weights = np.concatenate([energy_per_bin, -energy_per_bin])
    difference = np.bincount(keys, weights, minlength=num_slots * config.num_beams * row_length)
    energy = np.cumsum(difference.reshape(num_slots, config.num_beams, row_length), axis=2)
    return label_values, energy[:, :, :-1].astype(np.float32)


def _dominant_labels(label_values: np.ndarray, energy: np.ndarray, total: np.ndarray) -> np.ndarray:
    """Per cell, the label whose energy is largest (beam-major layout); NO_ECHO_LABEL where none."""
    labels = np.full(total.shape, label_values[0], dtype=np.uint8)
    best = energy[0]
    for slot in range(1, len(label_values)):
        stronger = energy[slot] > best
        labels[stronger] = label_values[slot]
        best = np.maximum(best, energy[slot])
    labels[total <= _SIGNAL_EPSILON] = NO_ECHO_LABEL
    return labels


def _sidelobe_kernel(config: SonarConfig) -> np.ndarray:
    """Column kernel along the beam axis: 1 at the main lobe, level / k^2 at k beams away."""
    level = 10.0 ** (config.sidelobe_level_db / 10.0)
    offsets = np.arange(-config.sidelobe_extent_beams, config.sidelobe_extent_beams + 1, dtype=np.float64)
    kernel = level / np.maximum(offsets**2, 1.0)
    kernel[config.sidelobe_extent_beams] = 1.0
    return kernel.astype(np.float32).reshape(-1, 1)


def _speckle(config: SonarConfig, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Unit-mean multiplicative speckle: Gamma(looks, 1/looks) intensity per cell."""
    if config.speckle_looks == 1.0:
        return rng.standard_exponential(shape, dtype=np.float32)
    return rng.standard_gamma(config.speckle_looks, shape, dtype=np.float32) / np.float32(config.speckle_looks)


def intensity_to_uint8(config: SonarConfig, intensity: np.ndarray) -> np.ndarray:
    """Log-compress intensity into 8 bits: display_floor_db -> 0, floor + range -> 255."""
    decibels = 10.0 * np.log10(np.maximum(intensity, np.float32(1e-30)))
    scaled = (decibels - np.float32(config.display_floor_db)) * np.float32(255.0 / config.display_range_db)
    return np.clip(scaled, 0, 255).astype(np.uint8)


def label_box(labels: np.ndarray, label: int) -> ImageBox | None:
    """Tight box around the cells carrying `label`, or None when there are none."""
    rows = np.flatnonzero((labels == label).any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero((labels[rows[0] : rows[-1] + 1] == label).any(axis=0))
    return ImageBox(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
