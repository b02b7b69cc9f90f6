"""Physical truths of the sonar image formation, on analytic ray hits (no MuJoCo here)."""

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
    RayHits,
    SonarConfig,
    fan_converter,
    form_polar_image,
    intensity_to_uint8,
)

SURFACE_LABEL = 1
REFLECTIVITY = np.array([0.5])
LABELS = np.array([SURFACE_LABEL], dtype=np.uint8)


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
    per_beam = np.bincount(config.ray_beam_index, weights=config.ray_weights)
    assert np.allclose(per_beam, 1.0)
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
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_looks=looks)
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
    base = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, noise_intensity=0.0)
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
    row, col = np.unravel_index(np.argmax(fan), fan.shape)
    range_m, azimuth_deg = converter.pixel_to_range_azimuth(col, row)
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


@pytest.mark.parametrize("looks", [1.0, 4.0])
def test_speckle_is_independent_across_cells_and_frames(looks):
    # Nothing in range: the mean image is the flat noise floor, so intensity / mean is the speckle.
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_looks=looks)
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
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, noise_intensity=0.0)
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
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, noise_intensity=0.0)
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
    config = ARIS_EXPLORER_3000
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
