"""Image formation: from ray hits and secondary echo paths to a polar sonar image and its labels.

Model terms, in the order they act (each with its `SonarConfig` parameters):

1. Scattering, per ray that hits a surface inside the range window (and per `EchoPaths` echo):

       energy = reflectivity * ray_weight * range_gain(r) * path_gain * [(1 - f) cos(i) + f cos(s)^p]

   ``ray_weight`` is the elevation beam pattern (normalised so a beam's rays sum to 1),
   ``range_gain`` the two-way spreading and absorption with time-varied gain
   (`SonarConfig.range_gain`), ``i`` the incidence angle. The Lambertian term is Lambert's cos^2
   backscatter times the 1/cos(i) growth of the surface patch a ray intercepts; the specular lobe
   (share ``f``, per geom via ``geom_specular``, exponent ``p``) gives the glints of smooth objects.
   A rough support (plate, seafloor: f = 0) keeps returning at grazing incidence. For a bistatic
   echo (arriving along one direction, leaving towards the sensor along another: the double
   bounce) the diffuse cosine is the geometric mean of the two and ``s`` is the angle between the
   normal and their bisector; monostatic, both reduce to ``i``. ``path_gain`` is 1 for a first hit.
   A first hit's reflectivity is the surface's times ``RayHits.reflectivity_factor`` (a texture).

2. Footprint. A ray stands for a small cone, and on a surface seen at incidence ``i`` that cone's
   footprint spans ``r * (d_el |n.t_el| + d_az |n.t_az|) / cos(i)`` metres of range. Its energy is
   spread evenly over those bins (a volume echo over its ``extent_m`` if longer), so a grazing
   seafloor fills its range bins continuously; a surface facing the sensor puts all its energy
   into one bin.

3. Exact accumulation. Per-bin energies are rounded to integer multiples of a quantum (a power of
   two, 2^-51 of the frame's summed per-bin energy), so every sum stays an integer under 2^53 and
   float64 adds it without rounding. A difference image holds +e at each echo's first bin and -e
   past its last (one ``np.bincount``, one range-major image per label class, stacked); one
   ``cv2.integral`` and one column difference give the running sum along range. Cells no echo
   reaches are exactly zero. The specular part of the echoes whose lobe matters (the glints) is
   accumulated beside it, as the steady part of the cell's echo.

4. Shadow needs no special case: a ray's first hit ends it; what lies behind an object returns
   only through the secondary paths the caller hands in (thin shells, bounces: `EchoPaths`).

5. Coherent speckle (``speckle_model='coherent'``, the ARIS default). Each cell's echo is a complex
   amplitude: the diffuse part ``sqrt(D) * CN(0, 1)`` (random phase per cell: the sum of many
   scatterers) plus the steady part ``sqrt(S)`` (glints, ``glint_steady_fraction`` of the
   specular echo: Rician statistics). Before that, ``D`` gains the azimuth side lobes (a lens
   array's leakage, ``sidelobe_level_db * 2 / k`` of each cell's echo k = 2 .. extent + 1 beams
   out, the main lobe keeping the rest; leakage is diffuse), the far side-lobe pedestal
   (``sidelobe_floor_db`` of the row's summed echo in every beam: the faint line a strong glint
   draws across the fan) and the noise floor. The complex field is convolved with the separable
   amplitude point-spread function (Gaussian main lobe ``psf_beams`` across beams, pulse response
   ``psf_range_bins`` along range, both energy-preserving), then detected (``|.|^2``); the
   intensities of ``speckle_looks`` independent fields are averaged (the raw range samples averaged
   into one bin) and smoothed along range by ``detection_range_bins`` (the receiver's video
   bandwidth). Speckle is thus correlated across beams and range by the beam and pulse response,
   as in real frames. With speckle off, the expected intensity: (D + S) through the squared kernels.
   ``speckle_model='incoherent'`` keeps the older model: the mean (with an intensity side-lobe blur)
   times an independent Gamma(looks, 1/looks) draw per cell.

6. Display: `intensity_to_uint8` maps ``display_floor_db`` to 0 and floor + ``display_range_db`` to
   255, logarithmic in dB (``display_power`` 0) or linear in intensity^p (Box-Cox, p > 0).

Speckle draws. Every cell gets fresh bits from the caller's generator each frame (no pool, no
reuse across cells or frames). Coherent: ``-ln U`` and a phase ``2 pi V`` from 16-bit uniforms,
four per 64-bit word (`_rayleigh_phasor`). Incoherent, looks = 1: the inverse CDF
``-ln U`` of a uniform ``U = (k + 1/2) / 2^24`` with ``k`` 24 random bits: the distribution is the
exponential to within 2^-24 in probability, with its tail ending at ``ln 2^25 = 17.3`` times the
mean (beyond which the true tail holds 3e-8 of the mass). Integer looks up to `_MAX_PRODUCT_LOOKS`
use ``-ln(U_1 ... U_L) / L`` (a Gamma(L) variate is a sum of L exponentials); other looks use
numpy's ``standard_gamma``.

Labels: each cell gets the label of whichever label class put the most echo energy into it
(0 where no echo arrives), a per-bin ground truth of what the image shows (before the blur).

Speed: per-ray arithmetic is float32 on tables precomputed per configuration (`_ray_tables`) and
per surface table (`_surface_tables`); per-cell work is a handful of OpenCV and numpy passes into
per-thread scratch buffers. Nothing here calls BLAS, so numpy's thread pool never spins beside the
ray caster.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
from collections.abc import Sequence

import cv2
import numpy as np

from sonar_render.config import SonarConfig
from sonar_render.hits import EchoPaths, RayHits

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

_GLINT_THRESHOLD = 1e-3
"""An echo carries a steady (glint) part where its specular lobe exceeds this share of the lobe's
peak (cos^p > 1e-3); below, the lobe is negligible beside the diffuse part."""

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
    """(1, 2 extent + 1) float32 row kernel along the beam axis, or None (incoherent model)."""
    psf_beam_kernel: np.ndarray
    """(1, k) float32 amplitude point-spread function across beams (coherent model), sum of squares 1."""
    coherent_sidelobes: np.ndarray | None
    """(1, k) float32 intensity side-lobe leakage across beams (coherent model; centre 0), or None."""
    main_lobe_share: float
    """Share of a cell's echo left in the main lobe (1 minus the side lobes' total)."""
    psf_range_kernel: np.ndarray
    """(k, 1) float32 amplitude point-spread function along range (coherent model), sum of squares 1."""
    detection_kernel: np.ndarray | None
    """(k, 1) float32 intensity smoothing along range after detection (sum 1), or None."""


@functools.lru_cache(maxsize=16)
def _ray_tables(config: SonarConfig) -> _RayTables:
    per_bin = 1.0 / config.range_bin_m

    def vectors(array: np.ndarray, scale: float = 1.0) -> np.ndarray:
        return np.ascontiguousarray((array * scale).reshape(-1, 1, 3), dtype=np.float32)

    incoherent = config.speckle_model == "incoherent"
    kernel = None if config.sidelobe_level_db is None or not incoherent else _sidelobe_kernel(config).reshape(1, -1)
    sidelobes = None if incoherent else _coherent_sidelobe_kernel(config)
    tables = _RayTables(
        minus_direction=vectors(config.ray_directions, -1.0),
        elevation_tangent=vectors(config.ray_elevation_tangents, math.radians(config.elevation_spacing_deg) * per_bin),
        azimuth_tangent=vectors(config.ray_azimuth_tangents, math.radians(config.sub_beam_spacing_deg) * per_bin),
        weight=config.ray_weights.astype(np.float32),
        beam=config.ray_beam_index.astype(np.int32),
        gain=config.range_gain.astype(np.float32),
        sidelobe_kernel=kernel,
        psf_beam_kernel=_psf_beam_kernel(config).reshape(1, -1),
        coherent_sidelobes=None if sidelobes is None else sidelobes.reshape(1, -1),
        main_lobe_share=1.0 if sidelobes is None else float(1.0 - sidelobes.sum()),
        psf_range_kernel=_gaussian_amplitude_kernel(config.psf_range_bins).reshape(-1, 1),
        detection_kernel=None if config.detection_range_bins <= 0
        else (_gaussian_amplitude_kernel(config.detection_range_bins) ** 2).reshape(-1, 1),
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
    """Per-geom constants: reflectivity, specular share, and where each geom's label class accumulates."""

    reflectivity: np.ndarray
    """(1, 256) float32 lookup table by geom id, or (num_geoms,) float32 when ids do not fit 8 bits."""
    slot_offset: np.ndarray
    """The same for the int32 offset of the geom's label-class image in the stacked difference image."""
    label_values: tuple[int, ...]
    """Label of each class image (the labels of geoms with a positive reflectivity), ascending."""
    specular: np.ndarray | float
    """The same for the float32 specular share, or one float when every geom has the same."""

    def lookup(self, geom: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | float]:
        """Reflectivity, slot offset and specular share of each hit geom id (all ids >= 0; -1 reads 0)."""
        uniform = not isinstance(self.specular, np.ndarray)
        if self.reflectivity.ndim == 2:
            index = geom.astype(np.uint8)
            specular = self.specular if uniform else cv2.LUT(index, self.specular).reshape(-1)
            return cv2.LUT(index, self.reflectivity).reshape(-1), cv2.LUT(index, self.slot_offset).reshape(-1), specular
        specular = self.specular if uniform else np.take(self.specular, geom)
        return np.take(self.reflectivity, geom), np.take(self.slot_offset, geom), specular


@functools.lru_cache(maxsize=64)
def _surface_tables_cached(reflectivity: bytes, labels: bytes, specular: bytes, slot_stride: int) -> _SurfaceTables:
    reflectivity_array = np.frombuffer(reflectivity, dtype=np.float64)
    label_array = np.frombuffer(labels, dtype=np.int64)
    specular_array = np.frombuffer(specular, dtype=np.float64)
    # Geoms that cannot return energy need no class image of their own: their rays add zero.
    label_values = tuple(int(v) for v in np.unique(label_array[reflectivity_array > 0]))
    slot_of_label = {label: slot for slot, label in enumerate(label_values)}
    offsets = np.array([slot_of_label.get(int(label), 0) * slot_stride for label in label_array], dtype=np.int32)
    reflectivity32 = reflectivity_array.astype(np.float32)
    specular32: np.ndarray | float = specular_array.astype(np.float32)
    if np.all(specular_array == specular_array[0]):
        specular32 = float(specular_array[0])
    if len(label_array) <= _LUT_SIZE:
        pad = (0, _LUT_SIZE - len(label_array))
        reflectivity32 = np.pad(reflectivity32, pad).reshape(1, -1)
        offsets = np.pad(offsets, pad).reshape(1, -1)
        if isinstance(specular32, np.ndarray):
            specular32 = np.pad(specular32, pad).reshape(1, -1)
    elif isinstance(specular32, np.ndarray):
        specular32 = np.append(specular32, np.float32(0.0))  # id -1 reads the last entry
    return _SurfaceTables(reflectivity32, offsets, label_values, specular32)


def _surface_tables(
    config: SonarConfig, geom_reflectivity: np.ndarray, geom_label: np.ndarray,
    geom_specular: np.ndarray | None = None,
) -> _SurfaceTables:
    reflectivity = np.ascontiguousarray(geom_reflectivity, dtype=np.float64)
    labels = np.ascontiguousarray(geom_label, dtype=np.int64)
    if reflectivity.shape != labels.shape or reflectivity.ndim != 1:
        raise ValueError(f"geom_reflectivity {reflectivity.shape} and geom_label {labels.shape} must be 1-D alike")
    if geom_specular is None:
        specular = np.full(reflectivity.shape, float(config.specular_fraction))
    else:
        specular = np.ascontiguousarray(geom_specular, dtype=np.float64)
        if specular.shape != reflectivity.shape:
            raise ValueError(f"geom_specular {specular.shape} must match geom_reflectivity {reflectivity.shape}")
        if np.any((specular < 0) | (specular > 1)):
            raise ValueError("geom_specular must lie in [0, 1]")
    slot_stride = (config.num_range_bins + 1) * config.num_beams
    return _surface_tables_cached(reflectivity.tobytes(), labels.tobytes(), specular.tobytes(), slot_stride)


def form_polar_image(
    config: SonarConfig,
    hits: RayHits,
    geom_reflectivity: np.ndarray,
    geom_label: np.ndarray,
    rng: np.random.Generator,
    paths: Sequence[EchoPaths] = (),
    geom_specular: np.ndarray | None = None,
) -> PolarImage:
    """Form the polar image of `hits` (and of the secondary echo `paths`, if any).

    geom_reflectivity: per geom id, the surface's backscatter reflectivity (0..1).
    geom_label:        per geom id, a small non-negative integer label (uint8 range).
    rng:               source of the speckle; the only randomness.
    paths:             echoes beyond the first hits (shell back walls, bounces), each set formed
                       with the same scattering law as the first hits.
    geom_specular:     per geom id, the share of its reflectivity in the specular lobe (smooth
                       objects high, rough supports 0); None: `SonarConfig.specular_fraction` for all.
    """
    if hits.num_rays != config.num_rays:
        raise ValueError(f"hits has {hits.num_rays} rays, config {config.num_rays}")
    shape = (config.num_range_bins, config.num_beams)
    noise = float(config.noise_intensity)
    surfaces = _surface_tables(config, geom_reflectivity, geom_label, geom_specular)
    accumulated = _accumulate_echo(config, hits, tuple(paths), surfaces)

    if accumulated is None:
        echo = None
        steady = None
        labels = np.zeros(shape, dtype=np.uint8)
    else:
        label_values, class_quanta, steady_quanta, quantum = accumulated
        echo_quanta = class_quanta[0]
        for more in class_quanta[1:]:
            echo_quanta = cv2.add(echo_quanta, more)
        labels = _dominant_labels(label_values, class_quanta, echo_quanta, _SIGNAL_EPSILON / quantum)
        echo = cv2.addWeighted(echo_quanta, quantum, echo_quanta, 0.0, 0.0)
        steady = None if steady_quanta is None else cv2.addWeighted(steady_quanta, quantum, steady_quanta, 0.0, 0.0)

    if config.speckle_model == "coherent":
        intensity = _coherent_image(config, rng, echo, steady, noise, shape)
        return PolarImage(intensity=intensity, labels=labels)

    if echo is None:
        mean_intensity = np.full(shape, noise, dtype=np.float32)
    else:
        kernel = _ray_tables(config).sidelobe_kernel
        if kernel is not None:
            mean_intensity = cv2.filter2D(echo, cv2.CV_32F, kernel, delta=noise, borderType=cv2.BORDER_CONSTANT)
        else:
            mean_intensity = cv2.add(echo, noise)
    if config.speckle_enabled:
        intensity = _apply_speckle(config, rng, mean_intensity)
    else:
        intensity = mean_intensity
    return PolarImage(intensity=intensity, labels=labels)


@dataclasses.dataclass
class _Echoes:
    """Per-echo quantities of one set of hits, ready for accumulation."""

    energy: np.ndarray
    """(n,) float32 echo energy per bin of its footprint (all parts)."""
    steady: tuple[np.ndarray, np.ndarray] | None
    """(indices, float32 energies) of the echoes with a steady (glint) part and that part, or None."""
    first_bin: np.ndarray
    stop_bin: np.ndarray
    beam: np.ndarray
    slot_offset: np.ndarray


def _accumulate_echo(
    config: SonarConfig, hits: RayHits, paths: tuple[EchoPaths, ...], surfaces: _SurfaceTables
) -> tuple[tuple[int, ...], list[np.ndarray], np.ndarray | None, float] | None:
    """Echo per label class and the steady (glint) part as (labels, [range-major float32 images in
    quanta], steady image in quanta or None where no echo has one, quantum), or None when nothing
    returns."""
    if not surfaces.label_values:
        return None
    tables = _ray_tables(config)
    num_bins, num_beams = config.num_range_bins, config.num_beams
    want_steady = config.speckle_model == "coherent" and config.glint_steady_fraction > 0
    sets = []
    primary = _primary_echoes(config, tables, surfaces, hits, want_steady)
    if primary is not None:
        sets.append(primary)
    for path in paths:
        echoes = _path_echoes(config, tables, surfaces, path, want_steady)
        if echoes is not None:
            sets.append(echoes)
    if not sets:
        return None

    # Float32 summation error is far below the 2x headroom between 2^51 and 2^52.
    total = sum(float(cv2.sumElems(e.energy)[0]) for e in sets)
    if want_steady:
        total += sum(float(np.sum(e.steady[1])) for e in sets if e.steady is not None)
    if not total > 0:
        return None
    quanta_per_unit = 2.0 ** math.floor(_EXACT_SUM_BITS - math.log2(total))
    num_classes = len(surfaces.label_values)
    # Keys and weights go straight into the arrays bincount reads (intp keys, float64 weights), per
    # set +quanta at each echo's first bin, then -quanta past its last.
    count = sum(e.energy.size for e in sets)
    keys = np.empty(2 * count, dtype=np.intp)
    weights = np.empty(2 * count)
    glint_keys, glint_weights = [], []
    start = 0
    for e in sets:
        size = e.energy.size
        first_keys, stop_keys = keys[start : start + size], keys[start + size : start + 2 * size]
        column = e.beam + e.slot_offset
        np.multiply(e.first_bin, num_beams, out=first_keys)
        first_keys += column
        np.multiply(e.stop_bin, num_beams, out=stop_keys)
        stop_keys += column
        quanta = e.energy
        quanta *= np.float32(quanta_per_unit)  # times a power of two: exact
        np.rint(quanta, out=quanta)
        weights[start : start + size] = quanta
        np.negative(quanta, out=weights[start + size : start + 2 * size])
        start += 2 * size
        if want_steady and e.steady is not None and e.steady[0].size:
            # Glints are few and cover a bin or two each: spread each over its footprint directly.
            glints, glint = e.steady
            spans = (e.stop_bin[glints] - e.first_bin[glints]).astype(np.int64)
            keep = spans > 0
            glints, glint, spans = glints[keep], glint[keep], spans[keep]
            starts = np.repeat((e.first_bin[glints] * num_beams + e.beam[glints]).astype(np.int64), spans)
            steps = np.arange(int(spans.sum()), dtype=np.int64) - np.repeat(np.cumsum(spans) - spans, spans)
            glint_keys.append(starts + steps * num_beams)
            glint_weights.append(np.repeat(glint, spans))

    rows = num_classes * (num_bins + 1)
    difference = np.bincount(keys, weights, minlength=rows * num_beams)
    sums = cv2.integral(difference.reshape(rows, num_beams), sum=_scratch("sums", (rows + 1, num_beams + 1), np.float64))
    running = cv2.subtract(
        sums[1:, 1:], sums[1:, :-1], dst=_scratch("running", (rows, num_beams), np.float32), dtype=cv2.CV_32F
    )
    stride = num_bins + 1
    class_quanta = [running[k * stride : k * stride + num_bins] for k in range(num_classes)]
    steady_quanta = None
    if glint_keys:
        steady_quanta = np.bincount(np.concatenate(glint_keys), np.concatenate(glint_weights) * quanta_per_unit,
                                    minlength=num_bins * num_beams).astype(np.float32).reshape(num_bins, num_beams)
    return surfaces.label_values, class_quanta, steady_quanta, 1.0 / quanta_per_unit


def _footprint_bins(config: SonarConfig, r: np.ndarray, cos_incidence: np.ndarray, elevation_slope: np.ndarray,
                    azimuth_slope: np.ndarray) -> np.ndarray:
    """Range bins a ray's cone covers on a surface (see the module docstring), int32 in [1, cap]."""
    footprint = np.abs(elevation_slope, out=elevation_slope)
    footprint += np.abs(azimuth_slope, out=azimuth_slope)
    footprint *= r
    footprint /= cos_incidence
    np.ceil(footprint, out=footprint)
    np.fmax(footprint, np.float32(1.0), out=footprint)  # fmax/fmin: a NaN (no normal) gives 1 bin
    np.fmin(footprint, np.float32(config.max_footprint_bins), out=footprint)
    return footprint.astype(np.int32)


def _lobe(config: SonarConfig, cos_angle: np.ndarray) -> np.ndarray:
    """The specular lobe's shape cos^p of a float32 array of cosines in [1e-3, 1]."""
    lobe = cv2.log(cos_angle)
    lobe *= np.float32(config.specular_exponent)
    lobe = cv2.exp(lobe, dst=lobe)
    return lobe.reshape(-1)


def _finish_echoes(
    config: SonarConfig,
    tables: _RayTables,
    surfaces: _SurfaceTables,
    r: np.ndarray,
    geom: np.ndarray,
    cos_incidence: np.ndarray,
    lobe_shape: np.ndarray,
    footprint_bins: np.ndarray,
    weight: np.ndarray,
    beam: np.ndarray,
    path_gain: np.ndarray | None,
    outside: np.ndarray | None,
    want_steady: bool,
) -> _Echoes:
    """Energy per footprint bin, steady part, bin span and slot of every echo.

    cos_incidence: the diffuse law's cosine (bistatic: the geometric mean of the two); lobe_shape:
    cos^p of the specular angle. The scattering is (1 - f) cos + f lobe with f the geom's specular share.
    """
    num_bins = config.num_range_bins
    centre_bin = r - np.float32(config.range_min_m)
    centre_bin *= np.float32(1.0 / config.range_bin_m)
    centre_bin = centre_bin.astype(np.int32)
    np.clip(centre_bin, 0, num_bins - 1, out=centre_bin)  # float32 rounding just below range_max_m

    base, slot_offset, specular = surfaces.lookup(geom)
    base *= weight
    base *= np.take(tables.gain, centre_bin)
    if path_gain is not None:
        base *= path_gain
    # A float32 division: the same correctly rounded quotient as float64's rounded to float32 (53 >= 2 * 24 + 2).
    base /= footprint_bins.astype(np.float32)
    if outside is not None:
        np.copyto(base, np.float32(0.0), where=outside)
    if isinstance(specular, np.ndarray):
        lobe = lobe_shape * specular
        scattering = cos_incidence - cos_incidence * specular
        scattering += lobe
    else:
        lobe = lobe_shape * np.float32(specular) if specular > 0 else None
        scattering = cos_incidence * np.float32(1.0 - specular)
        if lobe is not None:
            scattering += lobe
    energy = scattering
    energy *= base
    steady = None
    if want_steady and lobe is not None:
        # Only echoes whose lobe matters carry a steady part (the rest would add zeros).
        glints = np.flatnonzero(lobe_shape > np.float32(_GLINT_THRESHOLD))
        steady = (glints, base[glints] * lobe[glints] * np.float32(config.glint_steady_fraction))

    first_bin = centre_bin - (footprint_bins >> 1)
    np.clip(first_bin, 0, num_bins, out=first_bin)
    stop_bin = np.minimum(first_bin + footprint_bins, num_bins)
    return _Echoes(energy, steady, first_bin, stop_bin, beam, slot_offset)


def _primary_echoes(
    config: SonarConfig, tables: _RayTables, surfaces: _SurfaceTables, hits: RayHits, want_steady: bool
) -> _Echoes | None:
    """The first hit of every ray, straight back (the classic image)."""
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
    count = r.shape[0]

    # Per-ray dot products of the normal with -direction and the two scaled tangents.
    normal = normal.reshape(count, 1, 3)
    cos_incidence, elevation_slope, azimuth_slope = (
        cv2.transform(cv2.multiply(normal, vectors), _SUM_CHANNELS).reshape(count)
        for vectors in (tables.minus_direction, tables.elevation_tangent, tables.azimuth_tangent)
    )
    np.maximum(cos_incidence, np.float32(_MIN_COS_INCIDENCE), out=cos_incidence)
    np.minimum(cos_incidence, np.float32(1.0), out=cos_incidence)
    footprint_bins = _footprint_bins(config, r, cos_incidence, elevation_slope, azimuth_slope)
    lobe_shape = _lobe(config, cos_incidence)
    weight = tables.weight
    if hits.reflectivity_factor is not None:
        weight = weight * hits.reflectivity_factor.astype(np.float32)
    return _finish_echoes(config, tables, surfaces, r, geom, cos_incidence, lobe_shape, footprint_bins,
                          weight, tables.beam, None, outside, want_steady)


def _dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of two (n, 3) float32 arrays."""
    return np.einsum("ij,ij->i", a, b)


def _path_echoes(
    config: SonarConfig, tables: _RayTables, surfaces: _SurfaceTables, paths: EchoPaths, want_steady: bool
) -> _Echoes | None:
    """Echoes of secondary paths, with the scattering law of the first hits (bistatic where the
    path arrives and leaves along different directions)."""
    r = np.asarray(paths.range_m, dtype=np.float32)
    geom = np.asarray(paths.geom_id)
    in_window = (geom >= 0) & (r >= config.range_min_m) & (r < config.range_max_m)
    if paths.beam is not None:
        in_window &= (paths.beam >= 0) & (paths.beam < config.num_beams)
    if not in_window.any():
        return None
    keep = np.flatnonzero(in_window)
    ray = np.asarray(paths.ray_index)[keep]
    r = r[keep]
    geom = geom[keep]
    normal = np.asarray(paths.normal, dtype=np.float32)[keep]
    minus_direction = tables.minus_direction.reshape(-1, 3)[ray]
    elevation_slope = _dots(normal, tables.elevation_tangent.reshape(-1, 3)[ray])
    azimuth_slope = _dots(normal, tables.azimuth_tangent.reshape(-1, 3)[ray])
    if paths.incident is None:
        cos_incidence = _dots(normal, minus_direction)
        np.clip(cos_incidence, np.float32(_MIN_COS_INCIDENCE), np.float32(1.0), out=cos_incidence)
        diffuse = cos_incidence
        half_cos = cos_incidence
    else:
        incident = np.asarray(paths.incident, dtype=np.float32)[keep]
        scattered = np.asarray(paths.scattered, dtype=np.float32)[keep]
        # float32 throughout (the dots of float32 vectors, clipped to float32 bounds): no casts needed.
        cos_in = np.clip(-_dots(normal, incident), _MIN_COS_INCIDENCE, 1.0)
        cos_out = np.clip(_dots(normal, scattered), _MIN_COS_INCIDENCE, 1.0)
        # Bistatic Lambert (the geometric mean of the two cosines: cos i when they coincide) and the
        # specular lobe about the bisector of the two directions.
        diffuse = np.sqrt(cos_in * cos_out)
        half = scattered - incident
        half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), np.float32(1e-12))
        half_cos = np.clip(_dots(normal, half), _MIN_COS_INCIDENCE, 1.0)
        cos_incidence = cos_in
    footprint_bins = _footprint_bins(config, r, np.maximum(cos_incidence, np.float32(_MIN_COS_INCIDENCE)),
                                     elevation_slope, azimuth_slope)
    if paths.extent_m is not None:
        extent_bins = np.ceil(np.asarray(paths.extent_m, dtype=np.float32)[keep] / np.float32(config.range_bin_m))
        footprint_bins = np.maximum(footprint_bins, extent_bins.astype(np.int32))
    lobe_shape = _lobe(config, half_cos)
    beam = tables.beam[ray] if paths.beam is None else np.asarray(paths.beam, dtype=np.int32)[keep]
    path_gain = np.asarray(paths.path_gain, dtype=np.float32)[keep]
    return _finish_echoes(config, tables, surfaces, r, geom, diffuse, lobe_shape,
                          footprint_bins, tables.weight[ray], beam, path_gain, None, want_steady)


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


_BORDER = cv2.BORDER_REFLECT
"""Border rule of the point-spread filters: the image edge mirrors, so a flat noise floor stays flat
up to the edge (the field beyond the window is unknown, not silent)."""

_ONE = np.ones((1, 1), dtype=np.float32)
"""Identity kernel (the unfiltered axis of a separable filter)."""


def _gaussian_amplitude_kernel(sigma: float) -> np.ndarray:
    """Gaussian amplitude kernel of standard deviation `sigma` cells, sum of squares 1 ([1] for 0)."""
    if sigma <= 0:
        return np.ones(1, dtype=np.float32)
    half = max(1, int(math.ceil(3.0 * sigma)))
    offsets = np.arange(-half, half + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (offsets / sigma) ** 2)
    return (kernel / np.sqrt(np.sum(kernel**2))).astype(np.float32)


def _psf_beam_kernel(config: SonarConfig) -> np.ndarray:
    """Amplitude point-spread function across beams: the Gaussian main lobe (sum of squares 1)."""
    return _gaussian_amplitude_kernel(config.psf_beams)


def _coherent_sidelobe_kernel(config: SonarConfig) -> np.ndarray | None:
    """Intensity leakage across beams in the coherent model: 0 at the centre and the next beam (the
    main lobe), level * 2 / k at k = 2 .. sidelobe_extent_beams + 1 beams (a lens array's slowly
    falling side lobes); None when side lobes are off."""
    if config.sidelobe_level_db is None:
        return None
    level = 10.0 ** (config.sidelobe_level_db / 10.0)
    reach = config.sidelobe_extent_beams + 1
    offsets = np.abs(np.arange(-reach, reach + 1, dtype=np.float64))
    kernel = np.where(offsets >= 2, level * 2.0 / np.maximum(offsets, 1.0), 0.0)
    return kernel.astype(np.float32)


def _rayleigh_phasor(rng: np.random.Generator, minus_log_u: np.ndarray, phase: np.ndarray) -> None:
    """Fill `minus_log_u` with -ln U and `phase` with 2 pi V, U and V independent uniforms (float32,
    in place): sqrt(-ln U) exp(i 2 pi V) is a unit circular complex Gaussian (Box-Muller).

    U and V lie on the 16-bit grid (k + 1/2) / 2^16, four per 64-bit word of the generator: the
    exponential -ln U is exact to within 2^-16 in probability and its tail ends at ln 2^17 = 11.8
    times the mean (beyond which the true tail holds 8e-6 of the mass); 2^16 phases are far finer
    than any interference the point-spread function can resolve. (The 24-bit draws of the
    incoherent model cost twice the generator time per cell, and the coherent model draws two
    numbers per cell per look.)
    """
    shape = minus_log_u.shape
    count = shape[0] * shape[1]
    halves = rng.bit_generator.random_raw((count + 1) // 2).view(np.uint16)
    # numpy's mixed-type ufuncs run these passes faster than cv2's scalar arithmetic; k + 1/2 is
    # exact in float32, and the phase is the float32 rounding of the float64 product, as cv2 has it.
    np.add(halves[:count].reshape(shape), np.float32(0.5), out=minus_log_u)
    cv2.log(minus_log_u, dst=minus_log_u)
    np.subtract(np.float32(_PHASOR_BITS * math.log(2.0)), minus_log_u, out=minus_log_u)  # -ln((k + 1/2) / 2^16)
    phase64 = _scratch("phasor_phase64", shape, np.float64)
    np.add(halves[count : 2 * count].reshape(shape), 0.5, out=phase64)
    np.multiply(phase64, 2.0 * math.pi / 2**_PHASOR_BITS, out=phase64)
    np.copyto(phase, phase64, casting="same_kind")


_PHASOR_BITS = 16
"""Bits per uniform of the coherent speckle's draws."""


def _coherent_image(
    config: SonarConfig,
    rng: np.random.Generator,
    echo: np.ndarray | None,
    steady: np.ndarray | None,
    noise: float,
    shape: tuple[int, int],
) -> np.ndarray:
    """Detected intensity of the coherent model (see the module docstring).

    Per cell: complex amplitude sqrt(D) * CN(0, 1) + sqrt(S) * exp(i phi), with D the diffuse echo
    plus the far side-lobe pedestal plus the noise floor and S the steady (glint) echo; then the
    separable amplitude point-spread function (beam x pulse); then |.|^2. With speckle off, the
    expected value of that: (D + S) convolved with the squared kernels.
    """
    tables = _ray_tables(config)
    if echo is None:
        diffuse = np.full(shape, noise, dtype=np.float32)
        steady = None
    else:
        if steady is None:  # a steady part of zeros, without the passes over them
            diffuse = np.maximum(echo, np.float32(0.0))
        else:
            diffuse = cv2.subtract(echo, steady)
            np.maximum(diffuse, np.float32(0.0), out=diffuse)  # float32 rounding of a glint-only cell
        if tables.coherent_sidelobes is not None or config.sidelobe_floor_db is not None:
            row_sum = cv2.reduce(echo, 1, cv2.REDUCE_SUM)  # zero exactly on the rows no echo reaches
        if tables.coherent_sidelobes is not None:
            # Side lobes: the main lobe keeps its share; the leakage is diffuse (it carries speckle).
            share = np.float32(tables.main_lobe_share)
            diffuse *= share
            if steady is not None:
                steady = steady * share
            # The leakage runs along rows, so rows without echo leak nothing: only the band from the
            # first row with echo to the last is filtered (the same sums, cell for cell).
            rows = np.flatnonzero(row_sum)
            if rows.size:
                band = slice(rows[0], rows[-1] + 1)
                diffuse[band] += cv2.filter2D(echo[band], cv2.CV_32F, tables.coherent_sidelobes,
                                              borderType=cv2.BORDER_CONSTANT)
        if config.sidelobe_floor_db is not None:
            diffuse += row_sum * np.float32(10.0 ** (config.sidelobe_floor_db / 10.0))
        diffuse = cv2.add(diffuse, noise) if noise > 0 else diffuse
    beam_kernel, range_kernel = tables.psf_beam_kernel, tables.psf_range_kernel
    blurs = beam_kernel.size > 1 or range_kernel.size > 1
    detection = tables.detection_kernel
    if not config.speckle_enabled:
        mean = diffuse if steady is None else cv2.add(diffuse, steady)
        if blurs:
            mean = cv2.sepFilter2D(mean, cv2.CV_32F, beam_kernel**2, range_kernel**2, borderType=_BORDER)
        if detection is not None:
            mean = cv2.sepFilter2D(mean, cv2.CV_32F, _ONE, detection, borderType=_BORDER)
        return mean
    looks = int(config.speckle_looks)
    # The steady (glint) part has a deterministic amplitude; only its phase relative to the diffuse
    # part matters, and that part's phase is uniform and fresh every look, so the glint can be
    # given phase 0: |s + n| is Rician whatever s's phase (and one facet's glint spread by the
    # point-spread function is coherent with itself, as it should be).
    glint_amplitude = cv2.sqrt(steady) if steady is not None and cv2.countNonZero(steady) > 0 else None
    # Big temporaries live in per-thread scratch buffers (fresh megabyte-sized arrays every frame
    # cost page faults); only the returned intensity is a new array.
    magnitude, phase = _scratch("coherent_u", shape, np.float32), _scratch("coherent_phase", shape, np.float32)
    real, imaginary = _scratch("coherent_re", shape, np.float32), _scratch("coherent_im", shape, np.float32)
    real_blurred = _scratch("coherent_re_psf", shape, np.float32)
    imaginary_blurred = _scratch("coherent_im_psf", shape, np.float32)
    look = _scratch("coherent_look", shape, np.float32)
    intensity = np.empty(shape, dtype=np.float32)
    for index in range(looks):
        _rayleigh_phasor(rng, magnitude, phase)  # magnitude holds -ln U, U uniform on (0, 1]
        cv2.multiply(magnitude, diffuse, dst=magnitude)
        cv2.sqrt(magnitude, dst=magnitude)
        cv2.polarToCart(magnitude, phase, x=real, y=imaginary)
        if glint_amplitude is not None:
            cv2.add(real, glint_amplitude, dst=real)
        if blurs:
            re = cv2.sepFilter2D(real, cv2.CV_32F, beam_kernel, range_kernel, dst=real_blurred, borderType=_BORDER)
            im = cv2.sepFilter2D(imaginary, cv2.CV_32F, beam_kernel, range_kernel, dst=imaginary_blurred,
                                 borderType=_BORDER)
        else:
            re, im = real, imaginary
        if index == 0:
            cv2.multiply(re, re, dst=intensity)  # 0 + re^2, exactly
        else:
            cv2.multiply(re, re, dst=look)
            cv2.add(intensity, look, dst=intensity)
        cv2.multiply(im, im, dst=look)
        cv2.add(intensity, look, dst=intensity)
    if looks > 1:
        intensity *= np.float32(1.0 / looks)
    if detection is not None:
        intensity = cv2.sepFilter2D(intensity, cv2.CV_32F, _ONE, detection, borderType=_BORDER)
    return intensity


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
    if config.display_power > 0:
        return _power_to_uint8(config, grid).reshape(shape)
    scale = 255.0 / config.display_range_db * 10.0 / math.log(10.0)
    offset = -config.display_floor_db * 255.0 / config.display_range_db
    # Clamping ln(intensity) where the level is 1/4 keeps the level positive before
    # convertScaleAbs (which takes |x|) without moving anything off level 0; rounding x - 1/2 to
    # the nearest integer is the floor of x.
    log_floor = (0.25 - offset) / scale
    logs = cv2.log(grid)
    np.fmax(logs, np.float32(log_floor), out=logs)  # also maps ln 0 = -inf and NaN (x <= 0) to the floor
    return cv2.convertScaleAbs(logs, alpha=scale, beta=offset - 0.5).reshape(shape)


def _power_to_uint8(config: SonarConfig, grid: np.ndarray) -> np.ndarray:
    """The Box-Cox display law of power p > 0: level = 255 (I^p - F^p) / (W^p - F^p), clipped,
    with F and W the intensities of the display floor and of floor + span."""
    p = config.display_power
    floor_p = 10.0 ** (p * config.display_floor_db / 10.0)
    white_p = 10.0 ** (p * (config.display_floor_db + config.display_range_db) / 10.0)
    scale = 255.0 / (white_p - floor_p)
    offset = -floor_p * scale
    # I^p as exp(p ln I) (two SIMD passes, faster than cv2.pow); ln of I <= 0 is -inf or NaN, whose
    # exp is 0 or NaN, and the floor clamp below maps both to level 0.
    powered = cv2.log(grid)
    powered *= np.float32(p)
    cv2.exp(powered, dst=powered)
    np.fmax(powered, np.float32((0.25 - offset) / scale), out=powered)  # level >= 1/4 before |.|; NaN -> floor
    return cv2.convertScaleAbs(powered, alpha=scale, beta=offset - 0.5)


def label_box(labels: np.ndarray, label: int) -> ImageBox | None:
    """Tight box around the cells carrying `label`, or None when there are none."""
    rows = np.flatnonzero((labels == label).any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero((labels[rows[0] : rows[-1] + 1] == label).any(axis=0))
    return ImageBox(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
