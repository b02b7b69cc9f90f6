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
facing the sensor puts all its energy into one bin (the highlight).

Accumulation is exact. Per-bin energies are rounded to integer multiples of a quantum (a power
of two, 2^-51 of the frame's summed per-bin energy), so every sum below stays an integer under
2^53 and float64 adds it without rounding. A difference image holds +e at each ray's first bin
and -e past its last (one ``np.bincount``, one range-major image per label class, stacked); one
``cv2.integral`` and one column difference give the running sum along range. Cells that no echo
reaches are therefore exactly zero, with no cumulative-sum residue.

Acoustic shadow needs no special case: a ray ends at its first hit, so nothing behind an
object returns. An optional azimuth blur adds side-lobe leakage. The additive noise floor is
added to the expected intensity before speckle, as the coherent sum of echo and receiver noise
it is; speckle then multiplies each cell by an independent Gamma(looks, 1/looks) draw (looks = 1:
exponential intensity, i.e. Rayleigh amplitude).

Speckle draws. Every cell gets fresh bits from the caller's generator each frame (no pool, no
reuse across cells or frames). For looks = 1 the draw is the inverse CDF ``-ln U`` of a uniform
``U = (k + 1/2) / 2^24`` with ``k`` 24 random bits (numpy's own float32 uniforms have the same
24-bit grid): the distribution is the exponential to within 2^-24 in probability, with its tail
ending at ``ln 2^25 = 17.3`` times the mean (beyond which the true tail holds 3e-8 of the mass).
Integer looks up to `_MAX_PRODUCT_LOOKS` use ``-ln(U_1 ... U_L) / L`` (a Gamma(L) variate is a sum
of L exponentials); other looks use numpy's ``standard_gamma``.

Labels: each cell gets the label of whichever label class put the most echo energy into it
(0 where no echo arrives), a per-bin ground truth of what the image shows.

Speed: per-ray arithmetic is float32 on tables precomputed per configuration (`_ray_tables`) and
per surface table (`_surface_tables`); per-cell work is a handful of OpenCV passes. Nothing here
calls BLAS, so numpy's thread pool never spins beside the ray caster.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading

import cv2
import numpy as np

from sonar_render.config import SonarConfig
from sonar_render.hits import RayHits

NO_ECHO_LABEL = 0
"""Label of cells that receive no echo (noise only)."""

_SIGNAL_EPSILON = 1e-12
"""Echo energy at or below this counts as none (labels)."""

_MIN_COS_INCIDENCE = 1e-3
"""Floor on cos(incidence) so edge-on hits give a finite (capped) footprint."""

_EXACT_SUM_BITS = 51
"""The summed per-bin energy of a frame is 2^51 quanta, so every partial sum of the difference
image (at most twice that) stays below 2^53, where float64 integers are exact."""

_UNIFORM_BITS = 24
"""Random bits per uniform draw of the speckle."""

_MAX_PRODUCT_LOOKS = 8
"""Integer looks up to this draw Gamma speckle as a product of uniforms; beyond, standard_gamma."""


_WORKSPACE = threading.local()
"""Per-thread scratch images (the prefix sums), reused across frames: fresh megabyte-sized
allocations cost page faults every frame."""


def _scratch(name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """This thread's scratch array `name` of `shape` (contents undefined; never handed out)."""
    array = getattr(_WORKSPACE, name, None)
    if array is None or array.shape != shape or array.dtype != dtype:
        array = np.empty(shape, dtype=dtype)
        setattr(_WORKSPACE, name, array)
    return array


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


@dataclasses.dataclass(frozen=True, eq=False)
class _RayTables:
    """Per-ray constants of one configuration, in the layouts the formation reads."""

    minus_direction: np.ndarray
    """(num_rays, 1, 3) float32: -direction; its dot with the normal is cos(incidence)."""
    elevation_tangent: np.ndarray
    """(num_rays, 1, 3) float32 elevation tangent times the cone's elevation size per range bin."""
    azimuth_tangent: np.ndarray
    """(num_rays, 1, 3) float32 azimuth tangent times the cone's azimuth size per range bin (the
    two dots with the normal, summed in absolute value, give the footprint per metre of range)."""
    weight: np.ndarray
    """(num_rays,) float32 elevation beam pattern (`SonarConfig.ray_weights`)."""
    beam: np.ndarray
    """(num_rays,) int32 image column of each ray."""
    gain: np.ndarray
    """(num_range_bins,) float32 `SonarConfig.range_gain`."""
    sidelobe_kernel: np.ndarray | None
    """(1, 2 extent + 1) float32 row kernel along the beam axis, or None."""


@functools.lru_cache(maxsize=16)
def _ray_tables(config: SonarConfig) -> _RayTables:
    per_bin = 1.0 / config.range_bin_m

    def vectors(array: np.ndarray, scale: float = 1.0) -> np.ndarray:
        return np.ascontiguousarray((array * scale).reshape(-1, 1, 3), dtype=np.float32)

    kernel = None if config.sidelobe_level_db is None else _sidelobe_kernel(config).reshape(1, -1)
    tables = _RayTables(
        minus_direction=vectors(config.ray_directions, -1.0),
        elevation_tangent=vectors(config.ray_elevation_tangents, math.radians(config.elevation_spacing_deg) * per_bin),
        azimuth_tangent=vectors(config.ray_azimuth_tangents, math.radians(config.sub_beam_spacing_deg) * per_bin),
        weight=config.ray_weights.astype(np.float32),
        beam=config.ray_beam_index.astype(np.int32),
        gain=config.range_gain.astype(np.float32),
        sidelobe_kernel=kernel,
    )
    for array in (tables.minus_direction, tables.elevation_tangent, tables.azimuth_tangent, tables.weight,
                  tables.beam, tables.gain):
        array.flags.writeable = False
    return tables


_SUM_CHANNELS = np.ones((1, 3), dtype=np.float32)
"""cv2.transform matrix that sums the three channels of a vector image: per-ray dot products."""

_LUT_SIZE = 256
"""Geom tables are read through cv2.LUT (8-bit index) when every geom id fits; np.take otherwise."""


@dataclasses.dataclass(frozen=True, eq=False)
class _SurfaceTables:
    """Per-geom constants: reflectivity, and where each geom's label class accumulates."""

    reflectivity: np.ndarray
    """(1, 256) float32 lookup table by geom id, or (num_geoms,) float32 when ids do not fit 8 bits."""
    slot_offset: np.ndarray
    """The same for the int32 offset of the geom's label-class image in the stacked difference image."""
    label_values: tuple[int, ...]
    """Label of each class image (the labels of geoms with a positive reflectivity), ascending."""

    def lookup(self, geom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reflectivity and slot offset of each hit geom id (all ids >= 0)."""
        if self.reflectivity.ndim == 2:
            index = geom.astype(np.uint8)
            return cv2.LUT(index, self.reflectivity).reshape(-1), cv2.LUT(index, self.slot_offset).reshape(-1)
        return np.take(self.reflectivity, geom), np.take(self.slot_offset, geom)


@functools.lru_cache(maxsize=64)
def _surface_tables_cached(reflectivity: bytes, labels: bytes, slot_stride: int) -> _SurfaceTables:
    reflectivity_array = np.frombuffer(reflectivity, dtype=np.float64)
    label_array = np.frombuffer(labels, dtype=np.int64)
    # Geoms that cannot return energy need no class image of their own: their rays add zero.
    label_values = tuple(int(v) for v in np.unique(label_array[reflectivity_array > 0]))
    slot_of_label = {label: slot for slot, label in enumerate(label_values)}
    offsets = np.array([slot_of_label.get(int(label), 0) * slot_stride for label in label_array], dtype=np.int32)
    reflectivity32 = reflectivity_array.astype(np.float32)
    if len(label_array) <= _LUT_SIZE:
        reflectivity32 = np.pad(reflectivity32, (0, _LUT_SIZE - len(label_array))).reshape(1, -1)
        offsets = np.pad(offsets, (0, _LUT_SIZE - len(label_array))).reshape(1, -1)
    return _SurfaceTables(reflectivity32, offsets, label_values)


def _surface_tables(
    config: SonarConfig, geom_reflectivity: np.ndarray, geom_label: np.ndarray
) -> _SurfaceTables:
    reflectivity = np.ascontiguousarray(geom_reflectivity, dtype=np.float64)
    labels = np.ascontiguousarray(geom_label, dtype=np.int64)
    if reflectivity.shape != labels.shape or reflectivity.ndim != 1:
        raise ValueError(f"geom_reflectivity {reflectivity.shape} and geom_label {labels.shape} must be 1-D alike")
    slot_stride = (config.num_range_bins + 1) * config.num_beams
    return _surface_tables_cached(reflectivity.tobytes(), labels.tobytes(), slot_stride)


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
    shape = (config.num_range_bins, config.num_beams)
    noise = float(config.noise_intensity)
    accumulated = _accumulate_echo(config, hits, _surface_tables(config, geom_reflectivity, geom_label))

    if accumulated is None:
        mean_intensity = np.full(shape, noise, dtype=np.float32)
        labels = np.zeros(shape, dtype=np.uint8)
    else:
        label_values, class_quanta, quantum = accumulated
        echo_quanta = class_quanta[0]
        for more in class_quanta[1:]:
            echo_quanta = cv2.add(echo_quanta, more)
        labels = _dominant_labels(label_values, class_quanta, echo_quanta, _SIGNAL_EPSILON / quantum)
        kernel = _ray_tables(config).sidelobe_kernel
        if kernel is not None:
            mean_intensity = cv2.filter2D(
                echo_quanta, cv2.CV_32F, kernel * np.float32(quantum), delta=noise, borderType=cv2.BORDER_CONSTANT
            )
        else:
            mean_intensity = cv2.addWeighted(echo_quanta, quantum, echo_quanta, 0.0, noise)
    if config.speckle_enabled:
        intensity = _apply_speckle(config, rng, mean_intensity)
    else:
        intensity = mean_intensity
    return PolarImage(intensity=intensity, labels=labels)


def _accumulate_echo(
    config: SonarConfig, hits: RayHits, surfaces: _SurfaceTables
) -> tuple[tuple[int, ...], list[np.ndarray], float] | None:
    """Echo per label class as (labels, [range-major float32 images in quanta], quantum), or None."""
    if not surfaces.label_values:
        return None
    tables = _ray_tables(config)
    num_bins, num_beams = config.num_range_bins, config.num_beams
    distance, geom = hits.distance_m, hits.geom_id
    in_window = (geom >= 0) & (distance >= config.range_min_m) & (distance < config.range_max_m)
    if not in_window.any():
        return None
    # Rays outside the window are carried along (cheaper than gathering the rest) at a safe range
    # and with their energy set to zero.
    outside = None if in_window.all() else ~in_window
    r = distance.astype(np.float32)
    if outside is not None:
        np.copyto(r, np.float32(config.range_min_m), where=outside)
    normal = np.asarray(hits.normal, dtype=np.float32)
    tangents = (tables.minus_direction, tables.elevation_tangent, tables.azimuth_tangent)
    weight, beam = tables.weight, tables.beam
    count = r.shape[0]

    # Per-ray dot products of the normal with -direction and the two scaled tangents.
    normal = normal.reshape(count, 1, 3)
    cos_incidence, elevation_slope, azimuth_slope = (
        cv2.transform(cv2.multiply(normal, vectors), _SUM_CHANNELS).reshape(count) for vectors in tangents
    )
    np.maximum(cos_incidence, np.float32(_MIN_COS_INCIDENCE), out=cos_incidence)
    np.minimum(cos_incidence, np.float32(1.0), out=cos_incidence)
    footprint = np.abs(elevation_slope, out=elevation_slope)
    footprint += np.abs(azimuth_slope, out=azimuth_slope)
    footprint *= r
    footprint /= cos_incidence
    np.ceil(footprint, out=footprint)
    np.fmax(footprint, np.float32(1.0), out=footprint)  # fmax/fmin: a NaN (no normal) gives 1 bin
    np.fmin(footprint, np.float32(config.max_footprint_bins), out=footprint)
    footprint_bins = footprint.astype(np.int32)

    centre_bin = r - np.float32(config.range_min_m)
    centre_bin *= np.float32(1.0 / config.range_bin_m)
    centre_bin = centre_bin.astype(np.int32)
    np.minimum(centre_bin, num_bins - 1, out=centre_bin)  # float32 rounding just below range_max_m

    f = config.specular_fraction
    scattering = cos_incidence * np.float32(1.0 - f)
    if f > 0:
        lobe = cv2.log(cos_incidence)
        lobe *= np.float32(config.specular_exponent)
        lobe = cv2.exp(lobe, dst=lobe)
        lobe *= np.float32(f)
        scattering += lobe.reshape(count)
    energy, slot_offset = surfaces.lookup(geom)
    energy *= weight
    energy *= np.take(tables.gain, centre_bin)
    energy *= scattering
    energy /= footprint
    if outside is not None:
        np.copyto(energy, np.float32(0.0), where=outside)

    # Float32 summation error is far below the 2x headroom between 2^51 and 2^52.
    total = float(cv2.sumElems(energy)[0])
    if not total > 0:
        return None
    quanta_per_unit = 2.0 ** math.floor(_EXACT_SUM_BITS - math.log2(total))
    quanta = energy
    quanta *= np.float32(quanta_per_unit)  # times a power of two: exact
    np.rint(quanta, out=quanta)

    first_bin = centre_bin - (footprint_bins >> 1)
    np.clip(first_bin, 0, num_bins, out=first_bin)
    stop_bin = np.minimum(first_bin + footprint_bins, num_bins)
    first_key = first_bin * num_beams
    first_key += beam
    first_key += slot_offset
    stop_key = (stop_bin - first_bin) * num_beams
    stop_key += first_key

    num_classes = len(surfaces.label_values)
    rows = num_classes * (num_bins + 1)
    keys = np.concatenate([first_key, stop_key])
    weights = np.concatenate([quanta, -quanta])
    difference = np.bincount(keys, weights, minlength=rows * num_beams)
    sums = cv2.integral(difference.reshape(rows, num_beams), sum=_scratch("sums", (rows + 1, num_beams + 1), np.float64))
    running = cv2.subtract(
        sums[1:, 1:], sums[1:, :-1], dst=_scratch("running", (rows, num_beams), np.float32), dtype=cv2.CV_32F
    )
    stride = num_bins + 1
    class_quanta = [running[k * stride : k * stride + num_bins] for k in range(num_classes)]
    return surfaces.label_values, class_quanta, 1.0 / quanta_per_unit


def _dominant_labels(
    label_values: tuple[int, ...], class_energy: list[np.ndarray], total: np.ndarray, threshold: float
) -> np.ndarray:
    """Per cell, the label whose energy is largest (first wins ties); NO_ECHO_LABEL at or below threshold."""
    echo = cv2.compare(total, threshold, cv2.CMP_GT)
    if len(label_values) == 1:
        return cv2.bitwise_and(echo, label_values[0])
    labels = np.full(total.shape, label_values[0], dtype=np.uint8)
    best = class_energy[0]
    for slot in range(1, len(label_values)):
        stronger = cv2.compare(class_energy[slot], best, cv2.CMP_GT)
        # labels = where(stronger, value, labels), as labels ^ (stronger & (labels ^ value)).
        change = cv2.bitwise_and(cv2.bitwise_xor(labels, label_values[slot]), stronger)
        cv2.bitwise_xor(labels, change, dst=labels)
        if slot + 1 < len(label_values):
            best = cv2.max(best, class_energy[slot])
    return cv2.bitwise_and(labels, echo, dst=labels)


def _sidelobe_kernel(config: SonarConfig) -> np.ndarray:
    """Column kernel along the beam axis: 1 at the main lobe, level / k^2 at k beams away."""
    level = 10.0 ** (config.sidelobe_level_db / 10.0)
    offsets = np.arange(-config.sidelobe_extent_beams, config.sidelobe_extent_beams + 1, dtype=np.float64)
    kernel = level / np.maximum(offsets**2, 1.0)
    kernel[config.sidelobe_extent_beams] = 1.0
    return kernel.astype(np.float32).reshape(-1, 1)


def _log_uniform(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """ln U for independent uniforms U = (k + 1/2) / 2^24 on a 24-bit grid, float32 of `shape`.

    Two draws per 64-bit word of the generator; the top 24 bits of each 32-bit half are used.
    """
    count = shape[0] * shape[1]
    words = rng.bit_generator.random_raw((count + 1) // 2)
    top_bits = np.right_shift(words.view(np.int32)[:count], 32 - _UNIFORM_BITS).reshape(shape)
    # Signed 24-bit integers plus 2^23 + 1/2 are exact in float32: k + 1/2, k in [0, 2^24).
    half_integers = cv2.add(top_bits, float(2 ** (_UNIFORM_BITS - 1)) + 0.5, dtype=cv2.CV_32F)
    log_half_integers = cv2.log(half_integers, dst=half_integers)
    return cv2.subtract(log_half_integers, _UNIFORM_BITS * math.log(2.0), dst=log_half_integers)


def _apply_speckle(config: SonarConfig, rng: np.random.Generator, mean: np.ndarray) -> np.ndarray:
    """mean times unit-mean Gamma(looks, 1/looks) speckle, one independent draw per cell."""
    looks = config.speckle_looks
    if looks == 1.0:
        # Exponential: -ln U.
        return cv2.multiply(mean, _log_uniform(rng, mean.shape), scale=-1.0)
    if float(looks).is_integer() and looks <= _MAX_PRODUCT_LOOKS:
        log_product = _log_uniform(rng, mean.shape)
        for _ in range(int(looks) - 1):
            cv2.add(log_product, _log_uniform(rng, mean.shape), dst=log_product)
        return cv2.multiply(mean, log_product, scale=-1.0 / looks)
    gamma = rng.standard_gamma(looks, mean.shape, dtype=np.float32)
    return cv2.multiply(mean, gamma, scale=1.0 / looks)


def intensity_to_uint8(config: SonarConfig, intensity: np.ndarray) -> np.ndarray:
    """Log-compress intensity into 8 bits: display_floor_db -> 0, floor + range -> 255.

    The level is floor((10 log10(intensity) - floor_db) * 255 / range_db), clipped to [0, 255];
    intensities at or below zero give 0.
    """
    values = np.asarray(intensity, dtype=np.float32)
    shape = values.shape
    grid = values.reshape(1, -1) if values.ndim != 2 else values
    scale = 255.0 / config.display_range_db * 10.0 / math.log(10.0)
    offset = -config.display_floor_db * 255.0 / config.display_range_db
    # Clamping ln(intensity) where the level is 1/4 keeps the level positive before
    # convertScaleAbs (which takes |x|) without moving anything off level 0; rounding x - 1/2 to
    # the nearest integer is the floor of x.
    log_floor = (0.25 - offset) / scale
    logs = cv2.log(grid)
    np.fmax(logs, np.float32(log_floor), out=logs)  # also maps ln 0 = -inf and NaN (x <= 0) to the floor
    return cv2.convertScaleAbs(logs, alpha=scale, beta=offset - 0.5).reshape(shape)


def label_box(labels: np.ndarray, label: int) -> ImageBox | None:
    """Tight box around the cells carrying `label`, or None when there are none."""
    rows = np.flatnonzero((labels == label).any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero((labels[rows[0] : rows[-1] + 1] == label).any(axis=0))
    return ImageBox(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
