"""Physical truths of the sonar image formation, on analytic ray hits (no MuJoCo here).

The ARIS preset forms images with the coherent speckle model (complex amplitudes, the beam and
pulse point-spread function, glints with a steady part, averaged looks). Tests of properties of
the echo accumulation itself (exact zeros, energy per beam, footprints) use `PLAIN`, the same sonar
with the point-spread function, side lobes and pedestal off, so each cell shows its own echo; tests
of the incoherent Gamma speckle use `INCOHERENT`.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from sonar_render import (
    ARIS_EXPLORER_3000,
    NO_ECHO_LABEL,
    PRESETS,
    EchoPaths,
    RayHits,
    SonarConfig,
    fan_converter,
    form_polar_image,
    intensity_to_uint8,
)

SURFACE_LABEL = 1
REFLECTIVITY = np.array([0.5])
LABELS = np.array([SURFACE_LABEL], dtype=np.uint8)
PLAIN = dataclasses.replace(ARIS_EXPLORER_3000, psf_range_bins=0.0, psf_beams=0.0, detection_range_bins=0.0,
                            sidelobe_level_db=None, sidelobe_floor_db=None, speckle_looks=1.0,
                            azimuth_edge_gain_db=0.0)
"""Coherent model with no point-spread function and every beam equally sensitive: each cell shows
its own echo."""
INCOHERENT = dataclasses.replace(PLAIN, speckle_model="incoherent")
"""The incoherent model: mean intensity times an independent Gamma(looks) draw per cell."""


def wall_hits(config: SonarConfig, distance_m: float) -> RayHits:
    """A flat wall facing the sensor at `distance_m` along its boresight (a box's face)."""
    directions = config.ray_directions
    normal = np.tile([-1.0, 0.0, 0.0], (config.num_rays, 1))
    return RayHits(distance_m / directions[:, 0], normal, np.zeros(config.num_rays, dtype=np.int32))


def seafloor_hits(config: SonarConfig, altitude_m: float, tilt_deg: float) -> RayHits:
    """A flat seafloor `altitude_m` below a sensor pitched down by `tilt_deg`."""
    tilt = math.radians(tilt_deg)
    # The world's up axis seen in the sensor frame (sensor pitched down about its y axis).
    up = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])
    descent = -(config.ray_directions @ up)
    distance = np.where(descent > 0, altitude_m / np.maximum(descent, 1e-12), -1.0)
    geom = np.where(descent > 0, 0, -1).astype(np.int32)
    return RayHits(distance, np.tile(up, (config.num_rays, 1)), geom)


def no_hits(config: SonarConfig) -> RayHits:
    return RayHits(np.full(config.num_rays, -1.0), np.zeros((config.num_rays, 3)), np.full(config.num_rays, -1, np.int32))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("range_min_m", -1.0),
        ("num_beams", 0),
        ("azimuth_fov_deg", float("nan")),
        ("range_max_m", 0.5),
        ("elevation_rays", 2.5),
        ("noise_intensity", -1e-3),
        ("speckle_looks", 0.0),
        ("sidelobe_level_db", 3.0),
    ],
)
def test_invalid_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(ARIS_EXPLORER_3000, **{field: value})


def test_presets_have_the_sizes_the_issue_names():
    aris, wide, heavy = PRESETS["aris"], PRESETS["wide"], PRESETS["heavy"]
    assert (aris.num_beams, aris.num_range_bins, aris.range_min_m, aris.range_max_m) == (128, 512, 0.7, 5.0)
    assert abs(aris.azimuth_fov_deg - 29) < 1 and aris.elevation_fov_deg == 14
    assert (wide.azimuth_fov_deg, wide.elevation_fov_deg, wide.range_max_m) == (130, 20, 10)
    assert (heavy.num_beams, heavy.elevation_rays, heavy.range_max_m) == (512, 114, 10)


def test_geometry_is_consistent():
    config = ARIS_EXPLORER_3000
    assert config.range_bin_edges_m[0] == config.range_min_m and config.range_bin_edges_m[-1] == config.range_max_m
    assert np.allclose(np.linalg.norm(config.ray_directions, axis=1), 1.0)
    flat = dataclasses.replace(config, azimuth_edge_gain_db=0.0)
    assert np.allclose(np.bincount(flat.ray_beam_index, weights=flat.ray_weights), 1.0)
    assert np.allclose(np.degrees(np.arctan2(-config.ray_directions[:, 1], config.ray_directions[:, 0])),
                       config.ray_azimuths_deg)


@pytest.mark.parametrize("distance_m", [1.3, 2.77, 4.6])
def test_wall_highlight_lands_in_its_range_bin(distance_m):
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False)
    image = form_polar_image(config, wall_hits(config, distance_m), REFLECTIVITY, LABELS, np.random.default_rng(0))
    centre_beam = config.num_beams // 2
    brightest_bin = int(np.argmax(image.intensity[:, centre_beam]))
    expected_bin = int((distance_m - config.range_min_m) / config.range_bin_m)
    assert abs(brightest_bin - expected_bin) <= 1
    assert image.labels[brightest_bin, centre_beam] == SURFACE_LABEL


def test_across_fan_pattern_dims_the_outer_beams_and_not_the_noise():
    """`azimuth_edge_gain_db` is a two-way Gaussian sensitivity across the fan: a wall seen by every
    beam returns, per beam, the pattern's mean over the beam's rays times what it returns with a flat
    pattern, so the outermost beams come out close to the edge gain; the receiver noise, added after
    the echo, is the same in every beam."""
    edge_db = -12.0
    flat = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0)
    dimmed = dataclasses.replace(flat, azimuth_edge_gain_db=edge_db)
    hits = wall_hits(flat, 2.0)
    rng = np.random.default_rng(0)
    per_beam = (form_polar_image(dimmed, hits, REFLECTIVITY, LABELS, rng).intensity.sum(axis=0)
                / form_polar_image(flat, hits, REFLECTIVITY, LABELS, rng).intensity.sum(axis=0))
    half = 0.5 * flat.azimuth_fov_deg
    ray_gain = 10.0 ** (edge_db * (flat.ray_azimuths_deg / half) ** 2 / 10.0)
    expected = np.bincount(flat.ray_beam_index, weights=ray_gain) / np.bincount(flat.ray_beam_index)
    assert np.allclose(per_beam, expected, rtol=1e-4)
    outer = 10.0 ** (edge_db * ((half - 0.5 * flat.beam_spacing_deg) / half) ** 2 / 10.0)
    assert per_beam[0] == pytest.approx(outer, rel=0.01) and per_beam[-1] == pytest.approx(outer, rel=0.01)
    assert per_beam[flat.num_beams // 2] == pytest.approx(1.0, abs=1e-3)
    noise_only = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, azimuth_edge_gain_db=edge_db)
    mean = form_polar_image(noise_only, no_hits(noise_only), REFLECTIVITY, LABELS, rng)
    assert np.allclose(mean.intensity, noise_only.noise_intensity)


def test_nothing_in_range_gives_only_noise():
    config = ARIS_EXPLORER_3000
    mean = form_polar_image(
        dataclasses.replace(config, speckle_enabled=False), no_hits(config), REFLECTIVITY, LABELS, np.random.default_rng(0)
    )
    assert np.allclose(mean.intensity, config.noise_intensity)
    assert np.all(mean.labels == NO_ECHO_LABEL)
    speckled = form_polar_image(config, no_hits(config), REFLECTIVITY, LABELS, np.random.default_rng(0))
    assert abs(speckled.intensity.mean() / config.noise_intensity - 1.0) < 0.03
    # Beyond the window counts as nothing too.
    far = wall_hits(config, config.range_max_m + 1.0)
    assert np.all(form_polar_image(config, far, REFLECTIVITY, LABELS, np.random.default_rng(0)).labels == 0)


@pytest.mark.parametrize("looks", [1.0, 4.0])
def test_seafloor_speckle_matches_the_configured_distribution(looks):
    config = dataclasses.replace(INCOHERENT, speckle_looks=looks)
    hits = seafloor_hits(config, altitude_m=1.2, tilt_deg=20.0)
    mean = form_polar_image(dataclasses.replace(config, speckle_enabled=False), hits, REFLECTIVITY, LABELS,
                            np.random.default_rng(0)).intensity
    speckled = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(1)).intensity
    floor = mean > 5 * config.noise_intensity
    assert floor.sum() > 10_000, "the seafloor should fill a good part of the image"
    ratio = (speckled[floor] / mean[floor]).astype(np.float64)
    assert abs(ratio.mean() - 1.0) < 0.03
    assert abs(ratio.var() - 1.0 / looks) < 0.08 / looks
    if looks == 1.0:
        # Exponential intensity, i.e. Rayleigh amplitude: compare the whole CDF.
        sorted_ratio = np.sort(ratio)
        empirical = np.arange(1, ratio.size + 1) / ratio.size
        assert np.max(np.abs(empirical - (1.0 - np.exp(-sorted_ratio)))) < 0.02
        assert abs(np.sqrt(ratio).mean() - math.sqrt(math.pi) / 2) < 0.02


def test_grazing_seafloor_fills_range_bins_without_gaps():
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False)
    image = form_polar_image(config, seafloor_hits(config, 1.2, 20.0), REFLECTIVITY, LABELS, np.random.default_rng(0))
    column = image.labels[:, config.num_beams // 2]
    lit = np.flatnonzero(column == SURFACE_LABEL)
    assert lit.size > 100 and np.all(np.diff(lit) == 1)


def test_same_seed_same_image_other_seed_other_image():
    config = ARIS_EXPLORER_3000
    hits = seafloor_hits(config, 1.2, 20.0)
    first = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(7)).intensity
    again = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(7)).intensity
    other = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(8)).intensity
    assert first.dtype == np.float32 and first.shape == (config.num_range_bins, config.num_beams)
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)


def test_sidelobes_leak_a_highlight_into_neighbouring_beams():
    base = dataclasses.replace(INCOHERENT, speckle_enabled=False, noise_intensity=0.0)
    hits = wall_hits(base, 3.0)
    narrow = dataclasses.replace(hits, geom_id=np.where(base.ray_beam_index == 64, 0, -1).astype(np.int32))
    plain = form_polar_image(base, narrow, REFLECTIVITY, LABELS, np.random.default_rng(0)).intensity
    blurred = form_polar_image(dataclasses.replace(base, sidelobe_level_db=-20.0), narrow, REFLECTIVITY, LABELS,
                               np.random.default_rng(0)).intensity
    row = int(np.argmax(plain[:, 64]))
    assert plain[row, 65] == 0 and blurred[row, 65] == pytest.approx(0.01 * blurred[row, 64], rel=1e-3)


def test_uint8_mapping_is_monotone_and_saturates():
    config = ARIS_EXPLORER_3000
    levels = 10.0 ** (np.linspace(config.display_floor_db - 10, config.display_floor_db + config.display_range_db + 10, 50) / 10)
    mapped = intensity_to_uint8(config, levels.astype(np.float32))
    assert mapped.dtype == np.uint8 and mapped[0] == 0 and mapped[-1] == 255
    assert np.all(np.diff(mapped.astype(int)) >= 0)


@pytest.mark.parametrize("preset", ["aris", "wide"])
@pytest.mark.parametrize(("bin_index", "beam"), [(100, 10), (300, 64), (480, 120)])
def test_fan_keeps_a_point_target_at_its_range_and_bearing(preset, bin_index, beam):
    config = PRESETS[preset]
    beam = min(beam, config.num_beams - 1)
    polar = np.zeros((config.num_range_bins, config.num_beams), dtype=np.float32)
    polar[bin_index, beam] = 1.0
    converter = fan_converter(config)
    fan = converter.image(polar)
    rows, cols = np.nonzero(fan == fan.max())  # a beam block (or a bilinear peak): its centre
    range_m, azimuth_deg = converter.pixel_to_range_azimuth(cols.mean(), rows.mean())
    assert abs(range_m - config.range_bin_centres_m[bin_index]) <= max(config.range_bin_m, converter.metres_per_px)
    pixel_deg = math.degrees(converter.metres_per_px / range_m)
    assert abs(azimuth_deg - config.beam_angles_deg[beam]) <= max(config.beam_spacing_deg, pixel_deg)
    # Labels go through nearest-cell mapping: never blended, and a small patch stays where it was.
    labels = np.zeros(polar.shape, dtype=np.uint8)
    labels[bin_index - 2 : bin_index + 3, max(beam - 1, 0) : beam + 2] = 3
    fan_labels = converter.labels(labels)
    assert set(np.unique(fan_labels)) == {0, 3}
    label_rows, label_cols = np.nonzero(fan_labels == 3)
    label_range, label_azimuth = converter.pixel_to_range_azimuth(label_cols, label_rows)
    assert abs(label_range.mean() - config.range_bin_centres_m[bin_index]) <= 2 * config.range_bin_m
    assert abs(label_azimuth.mean() - config.beam_angles_deg[beam]) <= config.beam_spacing_deg
    assert fan_converter(config) is converter


def test_sonar_render_never_imports_mujoco_or_torch():
    code = "import sys, sonar_render; bad = {'mujoco', 'torch'} & set(sys.modules); sys.exit(len(bad))"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.parametrize(("model", "looks"), [("incoherent", 1.0), ("incoherent", 4.0), ("coherent", 1.0),
                                            ("coherent", 4.0)])
def test_speckle_is_independent_across_cells_and_frames(model, looks):
    # Nothing in range: the mean image is the flat noise floor, so intensity / mean is the speckle.
    # Without a point-spread function both models draw every cell afresh.
    config = dataclasses.replace(PLAIN, speckle_model=model, speckle_looks=looks)
    rng = np.random.default_rng(3)
    frames = [form_polar_image(config, no_hits(config), REFLECTIVITY, LABELS, rng).intensity / config.noise_intensity
              for _ in range(3)]
    bound = 5.0 / math.sqrt(frames[0].size)  # five standard errors of a correlation of independent cells
    for speckle in frames:
        assert abs(speckle.mean() - 1.0) < 0.03 and abs(speckle.var() - 1.0 / looks) < 0.08 / looks
        flat = speckle.astype(np.float64)
        assert abs(np.corrcoef(flat[1:].ravel(), flat[:-1].ravel())[0, 1]) < bound  # along range
        assert abs(np.corrcoef(flat[:, 1:].ravel(), flat[:, :-1].ravel())[0, 1]) < bound  # along beams
    for first, second in [(0, 1), (1, 2), (0, 2)]:
        a, b = frames[first].astype(np.float64).ravel(), frames[second].astype(np.float64).ravel()
        assert abs(np.corrcoef(a, b)[0, 1]) < bound
        # Not a rearranged copy of one another either (a pool read at another offset would be).
        assert np.mean(a == b) < 0.01 and not np.array_equal(np.sort(a), np.sort(b))


def test_cells_the_echo_does_not_reach_are_exactly_zero():
    config = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0)
    hits = seafloor_hits(config, 1.2, 20.0)
    hits = dataclasses.replace(hits, geom_id=np.where(config.ray_beam_index % 2 == 0, hits.geom_id, -1).astype(np.int32))
    image = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(0))
    lit, dark = image.intensity[:, 0::2], image.intensity[:, 1::2]
    assert np.all(dark == 0) and np.all(image.labels[:, 1::2] == NO_ECHO_LABEL)
    assert np.all(lit >= 0) and np.all((lit > 0) == (image.labels[:, 0::2] == SURFACE_LABEL))
    # Before the first hit along each lit beam, nothing at all.
    for column in lit.T:
        first = int(np.flatnonzero(column)[0])
        assert first > 0 and np.all(column[:first] == 0)


def test_echo_energy_is_conserved_per_beam():
    # A wall at 3 m: every ray lands in the window, each beam's summed intensity is the sum of its
    # rays' energies (the footprint only spreads it over range bins).
    config = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0)
    hits = wall_hits(config, 3.0)
    image = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(0))
    cos_incidence = -np.einsum("ij,ij->i", hits.normal, config.ray_directions)
    f = config.specular_fraction
    scattering = (1 - f) * cos_incidence + f * cos_incidence**config.specular_exponent
    bins = ((hits.distance_m - config.range_min_m) / config.range_bin_m).astype(int)
    energy = REFLECTIVITY[0] * config.ray_weights * config.range_gain[bins] * scattering
    expected = np.bincount(config.ray_beam_index, weights=energy)
    assert np.allclose(image.intensity.sum(axis=0, dtype=np.float64), expected, rtol=1e-5)


def test_uint8_mapping_matches_the_decibel_formula():
    config = dataclasses.replace(ARIS_EXPLORER_3000, display_power=0.0)
    rng = np.random.default_rng(0)
    decibels = rng.uniform(config.display_floor_db - 20, config.display_floor_db + config.display_range_db + 20, 100_000)
    intensity = (10.0 ** (decibels / 10.0)).astype(np.float32).reshape(250, 400)
    levels = (10.0 * np.log10(intensity.astype(np.float64)) - config.display_floor_db) * 255.0 / config.display_range_db
    expected = np.clip(np.floor(levels), 0, 255).astype(int)
    mapped = intensity_to_uint8(config, intensity).astype(int)
    assert mapped.shape == intensity.shape
    # Only values within float32 rounding of a level boundary may land one level off.
    off = mapped != expected
    assert np.all(np.abs(mapped - expected) <= 1) and off.mean() < 1e-3
    assert np.all(np.abs(levels[off] - np.round(levels[off])) < 1e-3)
    assert np.all(intensity_to_uint8(config, np.array([0.0, -1.0, np.nan], dtype=np.float32)) == 0)


# ----- the coherent model: point-spread function, glints, secondary paths, display -------------


def _kernel_correlation(kernel: np.ndarray, lag: int) -> float:
    """Intensity correlation at `lag` of a unit circular Gaussian field convolved with `kernel`: |rho|^2."""
    k = np.asarray(kernel, dtype=np.float64).ravel()
    rho = np.sum(k[: k.size - lag] * k[lag:]) / np.sum(k * k) if lag < k.size else 0.0
    return float(rho**2)


@pytest.mark.parametrize(("psf_range_bins", "psf_beams"), [(0.55, 0.6), (1.2, 0.0), (0.0, 1.0)])
def test_speckle_correlation_length_follows_the_point_spread_function(psf_range_bins, psf_beams):
    # Noise only (a flat mean), so the speckle's correlation is the point-spread function's alone.
    from sonar_render.formation import _gaussian_amplitude_kernel, _psf_beam_kernel

    config = dataclasses.replace(PLAIN, psf_range_bins=psf_range_bins, psf_beams=psf_beams, speckle_looks=2.0)
    rng = np.random.default_rng(5)
    speckle = np.stack([form_polar_image(config, no_hits(config), REFLECTIVITY, LABELS, rng).intensity
                        for _ in range(4)]).astype(np.float64) / config.noise_intensity
    assert abs(speckle.mean() - 1.0) < 0.03
    assert abs(speckle.var() - 0.5) < 0.05  # two looks: the point-spread function keeps the marginal
    flat = speckle - speckle.mean()
    range_kernel = _gaussian_amplitude_kernel(psf_range_bins)
    beam_kernel = _psf_beam_kernel(config)
    for lag in (1, 2):
        along_range = np.mean(flat[:, lag:] * flat[:, :-lag]) / flat.var()
        across_beams = np.mean(flat[:, :, lag:] * flat[:, :, :-lag]) / flat.var()
        assert along_range == pytest.approx(_kernel_correlation(range_kernel, lag), abs=0.03)
        assert across_beams == pytest.approx(_kernel_correlation(beam_kernel, lag), abs=0.03)
    if psf_range_bins >= 1.0:
        assert np.mean(flat[:, 1:] * flat[:, :-1]) / flat.var() > 0.5  # a wide pulse: correlated


def _point_echo(config: SonarConfig, beam: int = 64) -> RayHits:
    """A wall at 3 m seen by one beam only: a point echo."""
    hits = wall_hits(config, 3.0)
    return dataclasses.replace(hits, geom_id=np.where(config.ray_beam_index == beam, 0, -1).astype(np.int32))


def test_point_spread_function_has_its_side_lobes_and_pedestal():
    # Side lobes alone (no main-lobe blur): k beams out (k >= 2) a point echo leaks level * 2 / k of
    # itself, the main lobe keeps the rest, and nothing lands beyond the last side lobe.
    config = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0, sidelobe_level_db=-18.0,
                                 sidelobe_extent_beams=12)
    level = 10 ** (config.sidelobe_level_db / 10)
    share = 1 - 2 * sum(level * 2 / k for k in range(2, 14))
    image = form_polar_image(config, _point_echo(config), REFLECTIVITY, LABELS, np.random.default_rng(0)).intensity
    plain = form_polar_image(dataclasses.replace(config, sidelobe_level_db=None), _point_echo(config), REFLECTIVITY,
                             LABELS, np.random.default_rng(0)).intensity
    rows = plain[:, 64] > 0
    assert np.allclose(image[rows, 64], share * plain[rows, 64], rtol=1e-4)
    assert np.all(image[:, 65] == 0) and np.all(image[:, 64 + 14] == 0)
    for k in (2, 5, 13):
        assert np.allclose(image[rows, 64 + k], level * 2 / k * plain[rows, 64], rtol=1e-4)
        assert np.allclose(image[rows, 64 - k], image[rows, 64 + k])
    # With the ARIS main lobe and pulse response too, the blur moves energy and makes none.
    aris = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, noise_intensity=0.0, sidelobe_floor_db=None,
                               azimuth_edge_gain_db=0.0)
    blurred = form_polar_image(aris, _point_echo(aris), REFLECTIVITY, LABELS, np.random.default_rng(0)).intensity
    assert blurred.sum(dtype=np.float64) == pytest.approx(plain.sum(dtype=np.float64), rel=1e-4)
    assert blurred[:, 63].sum() > 0.05 * blurred[:, 64].sum()  # the main lobe spreads into the next beam
    # The far side-lobe pedestal: every beam of the row gets that share of the row's echo.
    pedestal = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0, sidelobe_floor_db=-30.0)
    lifted = form_polar_image(pedestal, _point_echo(config), REFLECTIVITY, LABELS, np.random.default_rng(0)).intensity
    assert np.allclose(lifted[rows, 10], 1e-3 * plain[rows].sum(axis=1), rtol=1e-3)


@pytest.mark.parametrize("steady_fraction", [0.0, 1.0])
def test_glints_are_rician_with_their_steady_part(steady_fraction):
    # A wall square-on: its specular lobe (share 0.9 of the echo) is a glint. Rician intensity
    # I = |s + n|^2 has mean S + D and variance D^2 + 2 S D; with no steady part it is Rayleigh.
    config = dataclasses.replace(PLAIN, noise_intensity=0.0, glint_steady_fraction=steady_fraction)
    hits = wall_hits(config, 3.0)
    specular = np.array([0.9])
    mean = form_polar_image(dataclasses.replace(config, speckle_enabled=False), hits, REFLECTIVITY, LABELS,
                            np.random.default_rng(0), geom_specular=specular).intensity
    rng = np.random.default_rng(1)
    samples = np.stack([form_polar_image(config, hits, REFLECTIVITY, LABELS, rng, geom_specular=specular).intensity
                        for _ in range(200)])
    beams = np.arange(40, 88)
    rows = np.argmax(mean[:, beams], axis=0)  # each beam's highlight (the wall is flat, not a sphere)
    ratio = (samples[:, rows, beams] / mean[rows, beams]).astype(np.float64).ravel()
    steady = steady_fraction * 0.9  # share of the cell's echo that is steady
    diffuse = 1.0 - steady
    assert ratio.mean() == pytest.approx(1.0, abs=0.05)
    # 9600 samples: the sample variance's standard error is under 0.03 for Rayleigh, 0.01 for the glint.
    assert ratio.var() == pytest.approx(diffuse**2 + 2 * steady * diffuse, abs=0.1)


def test_a_transmitted_echo_is_weaker_by_its_path_gain():
    # The same wall once as first hits and once as a secondary path of gain t^2 = 0.25.
    config = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0)
    hits = wall_hits(config, 3.0)
    direct = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(0)).intensity
    rays = np.arange(config.num_rays)
    back = EchoPaths(rays, hits.distance_m + 0.2, hits.normal, hits.geom_id, np.full(config.num_rays, 0.25))
    both = form_polar_image(config, hits, REFLECTIVITY, LABELS, np.random.default_rng(0), (back,)).intensity
    behind = both - direct
    offset = int(round(0.2 / config.range_bin_m))
    # The back wall's echo lands 0.2 m further and carries a quarter of the front wall's energy.
    assert behind.sum(dtype=np.float64) == pytest.approx(0.25 * direct.sum(dtype=np.float64), rel=1e-4)
    assert abs(int(np.argmax(behind[:, 64])) - int(np.argmax(direct[:, 64])) - offset) <= 1


def test_a_bistatic_path_along_the_ray_is_the_monostatic_echo():
    config = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0)
    hits = wall_hits(config, 3.0)
    rays = np.arange(config.num_rays)
    gain = np.ones(config.num_rays)
    tilted = hits.normal + np.array([0.0, 0.3, 0.1])
    tilted /= np.linalg.norm(tilted, axis=1, keepdims=True)
    mono = EchoPaths(rays, hits.distance_m, tilted, hits.geom_id, gain)
    bi = EchoPaths(rays, hits.distance_m, tilted, hits.geom_id, gain, incident=config.ray_directions,
                   scattered=-config.ray_directions, beam=config.ray_beam_index)
    nothing = no_hits(config)
    first = form_polar_image(config, nothing, REFLECTIVITY, LABELS, np.random.default_rng(0), (mono,)).intensity
    second = form_polar_image(config, nothing, REFLECTIVITY, LABELS, np.random.default_rng(0), (bi,)).intensity
    assert first.sum() > 0 and np.allclose(first, second, rtol=1e-5, atol=0)


def test_a_volume_echo_spreads_over_its_extent():
    config = dataclasses.replace(PLAIN, speckle_enabled=False, noise_intensity=0.0)
    ray = np.array([config.num_rays // 2])
    extent = 0.1
    path = EchoPaths(ray, np.array([3.0]), np.array([[-1.0, 0.0, 0.0]]), np.zeros(1, dtype=np.int32), np.ones(1),
                     extent_m=np.array([extent]))
    image = form_polar_image(config, no_hits(config), REFLECTIVITY, LABELS, np.random.default_rng(0), (path,))
    column = image.intensity[:, config.ray_beam_index[ray[0]]]
    lit = np.flatnonzero(column > 0)
    assert lit.size == math.ceil(extent / config.range_bin_m) and np.all(np.diff(lit) == 1)
    assert np.allclose(column[lit], column[lit[0]])


def test_echo_paths_validate_their_shapes():
    with pytest.raises(ValueError, match="normal"):
        EchoPaths(np.zeros(2, int), np.ones(2), np.zeros((3, 3)), np.zeros(2, int), np.ones(2))
    with pytest.raises(ValueError, match="together"):
        EchoPaths(np.zeros(1, int), np.ones(1), np.zeros((1, 3)), np.zeros(1, int), np.ones(1),
                  incident=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="path_gain"):
        EchoPaths(np.zeros(1, int), np.ones(1), np.zeros((1, 3)), np.zeros(1, int), -np.ones(1))


def test_beam_blocks_draw_each_beam_as_one_column_of_the_polar_image():
    config = dataclasses.replace(ARIS_EXPLORER_3000, fan_width_px=512)
    polar = np.random.default_rng(0).integers(1, 255, (config.num_range_bins, config.num_beams), dtype=np.uint8)
    # Constant along range: then a blocky fan pixel is exactly its beam's value.
    polar = np.repeat(polar[:1], config.num_range_bins, axis=0)
    converter = fan_converter(config)
    fan = converter.image(polar)
    rows, cols = np.nonzero(converter.inside)
    _, azimuth = converter.pixel_to_range_azimuth(cols, rows)
    beam = np.clip(np.rint((azimuth - config.beam_angles_deg[0]) / config.beam_spacing_deg), 0, config.num_beams - 1)
    assert np.mean(fan[rows, cols] == polar[0, beam.astype(int)]) > 0.99
    smooth = fan_converter(dataclasses.replace(config, beam_blocks=False)).image(polar)
    assert np.mean(smooth[rows, cols] == polar[0, beam.astype(int)]) < 0.6  # bilinear blends beams


def test_every_row_of_a_beam_block_is_one_value_as_in_aris_frames():
    config = dataclasses.replace(ARIS_EXPLORER_3000, fan_width_px=480)
    polar = np.random.default_rng(1).integers(1, 255, (config.num_range_bins, config.num_beams), dtype=np.uint8)
    converter = fan_converter(config)
    fan = converter.image(polar)  # varies along range too: a pixel's own range would blend samples
    _, azimuth = converter.pixel_to_range_azimuth(*np.meshgrid(np.arange(converter.width_px),
                                                               np.arange(converter.height_px)))
    beam = np.rint((azimuth - config.beam_angles_deg[0]) / config.beam_spacing_deg)
    same_block = converter.inside[:, 1:] & converter.inside[:, :-1] & (beam[:, 1:] == beam[:, :-1])
    assert np.mean(fan[:, 1:][same_block] == fan[:, :-1][same_block]) > 0.99


def test_power_display_law_matches_its_formula():
    config = dataclasses.replace(ARIS_EXPLORER_3000, display_power=0.5)
    floor = 10 ** (config.display_floor_db / 10)
    white = 10 ** ((config.display_floor_db + config.display_range_db) / 10)
    intensity = np.geomspace(floor / 10, white * 10, 2001).astype(np.float32)
    expected = np.clip(np.floor(255 * (intensity.astype(np.float64) ** 0.5 - floor**0.5) / (white**0.5 - floor**0.5)),
                       0, 255)
    mapped = intensity_to_uint8(config, intensity).astype(int)
    assert np.all(np.abs(mapped - expected) <= 1) and np.mean(mapped != expected) < 0.01
    assert mapped[0] == 0 and mapped[-1] == 255 and np.all(np.diff(mapped) >= 0)
    # Linear in amplitude: half the span in amplitude is half the levels.
    half = ((floor**0.5 + white**0.5) / 2) ** 2
    assert abs(int(intensity_to_uint8(config, np.array([half], dtype=np.float32))[0]) - 127) <= 1


@pytest.mark.parametrize(("field", "value"), [("speckle_model", "gamma"), ("psf_beams", -1.0),
                                              ("display_power", 3.0), ("glint_steady_fraction", 1.5),
                                              ("speckle_looks", 1.5), ("sidelobe_floor_db", 1.0)])
def test_invalid_coherent_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(ARIS_EXPLORER_3000, **{field: value})


def test_detection_smoothing_lowers_speckle_contrast_along_range_only():
    # Averaging the detected intensity over neighbouring range samples is like averaging looks:
    # the variance falls by the kernel's sum of squares, and only range samples become correlated.
    from sonar_render.formation import _gaussian_amplitude_kernel

    config = dataclasses.replace(PLAIN, detection_range_bins=1.0)
    kernel = _gaussian_amplitude_kernel(1.0).astype(np.float64) ** 2  # sums to 1
    rng = np.random.default_rng(9)
    speckle = np.stack([form_polar_image(config, no_hits(config), REFLECTIVITY, LABELS, rng).intensity
                        for _ in range(3)]).astype(np.float64) / config.noise_intensity
    assert speckle.mean() == pytest.approx(1.0, abs=0.03)
    assert speckle.var() == pytest.approx(np.sum(kernel**2), abs=0.03)
    flat = speckle - speckle.mean()
    along_range = np.mean(flat[:, 1:] * flat[:, :-1]) / flat.var()
    across_beams = np.mean(flat[:, :, 1:] * flat[:, :, :-1]) / flat.var()
    assert along_range == pytest.approx(np.sum(kernel[1:] * kernel[:-1]) / np.sum(kernel**2), abs=0.03)
    assert abs(across_beams) < 0.02
