"""The turntable plate's slow reflectivity texture (`sim.surface_texture`) and the per-ray
reflectivity factor that carries it into the image formation (`sonar_render.RayHits`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.evaluation.realism import read_real_training_crops
from sim.appearance import SimAppearance
from sim.catalogue import PLATFORM_NAME
from sim.crop_statistics import slow_variance_share
from sim.scene import SceneLabel
from sim.surface_texture import TEXTURE_CELLS, plate_texture, texture_at
from sim.view_source import SimTarget, turntable_view_source
from sonar_render import ARIS_EXPLORER_3000, RayHits, form_polar_image

REAL_PLATE_SLOW_SHARE = 0.169
"""`slow_variance_share` of the real empty plate, mean over its 38 training-sector crops
(`test_real_plate_slow_share_constant` recomputes it from the data)."""
FITTED_TEXTURE = {"plate_texture_db": 2.5, "plate_texture_length_m": 0.025}
"""The texture that reproduces it (a grid over 0-4 dB and 2-4 cm, 24 renders of the empty plate each)."""


def test_texture_has_unit_mean_its_level_in_db_and_its_correlation_length():
    side, length, level = 0.44, 0.03, 2.0
    texture = plate_texture(side, length, level)
    assert texture.shape == (TEXTURE_CELLS, TEXTURE_CELLS)
    assert texture.mean() == pytest.approx(1.0, abs=1e-5)
    decibels = 10.0 * np.log10(texture)
    assert decibels.std() == pytest.approx(level, rel=1e-3)
    # Gaussian covariance: exp(-1/2) one correlation length away, exp(-2) at two. A plate holds
    # only some 15 lengths a side, so the correlation is averaged over 16 plates (seeds).
    lag = round(length / (side / TEXTURE_CELLS))
    fields = [10.0 * np.log10(plate_texture(side, length, level, seed)) for seed in range(16)]
    fields = [(f - f.mean()) / f.std() for f in fields]
    for k, expected in ((lag, np.exp(-0.5)), (2 * lag, np.exp(-2.0))):
        along_x = np.mean([np.mean(g[:, k:] * g[:, :-k]) for g in fields])
        along_y = np.mean([np.mean(g[k:] * g[:-k]) for g in fields])
        assert along_x == pytest.approx(expected, abs=0.05) and along_y == pytest.approx(expected, abs=0.05)
    # 0 dB is a uniform plate; the same seed gives the same plate.
    assert np.allclose(plate_texture(side, length, 0.0), 1.0)
    assert np.array_equal(plate_texture(side, length, level), texture)


@pytest.mark.parametrize(("side", "length", "level", "match"), [
    (0.0, 0.03, 2.0, "side"), (0.44, -0.01, 2.0, "length"), (0.44, float("nan"), 2.0, "length"),
    (0.44, 0.03, -1.0, "level"), (0.44, 0.03, float("inf"), "level"),
])
def test_bad_texture_settings_are_refused(side, length, level, match):
    with pytest.raises(ValueError, match=match):
        plate_texture(side, length, level)


def test_texture_lookup_reads_the_cell_under_each_point():
    texture = np.arange(16, dtype=np.float32).reshape(4, 4)  # row = y cell, column = x cell
    points = np.array([[-0.49, -0.49], [0.49, -0.49], [-0.49, 0.49], [0.1, 0.3], [2.0, -3.0]])
    assert texture_at(texture, 1.0, points).tolist() == [0.0, 3.0, 12.0, 14.0, 3.0]


def test_reflectivity_factor_scales_each_rays_echo():
    config = dataclasses.replace(ARIS_EXPLORER_3000, speckle_enabled=False, noise_intensity=0.0, psf_range_bins=0.0,
                                 psf_beams=0.0, detection_range_bins=0.0, sidelobe_level_db=None,
                                 sidelobe_floor_db=None)
    normal = np.tile([-1.0, 0.0, 0.0], (config.num_rays, 1))
    distance = 3.0 / config.ray_directions[:, 0]
    geom = np.zeros(config.num_rays, dtype=np.int32)
    factor = np.where(config.ray_beam_index < config.num_beams // 2, 2.0, 0.5)
    args = (np.array([0.5]), np.array([1], dtype=np.uint8), np.random.default_rng(0))
    plain = form_polar_image(config, RayHits(distance, normal, geom), *args).intensity.sum(axis=0, dtype=np.float64)
    textured = form_polar_image(config, RayHits(distance, normal, geom, factor), *args).intensity.sum(axis=0,
                                                                                                   dtype=np.float64)
    half = config.num_beams // 2
    assert np.allclose(textured[:half], 2.0 * plain[:half], rtol=1e-5)
    assert np.allclose(textured[half:], 0.5 * plain[half:], rtol=1e-5)
    for bad in (np.full(config.num_rays, -1.0), np.full(config.num_rays, np.nan), np.ones(3)):
        with pytest.raises(ValueError, match="reflectivity_factor"):
            RayHits(distance, normal, geom, bad)


def _plate_crops(appearance: SimAppearance, count: int = 24) -> list[np.ndarray]:
    source, distance = turntable_view_source(appearance)
    target = SimTarget(PLATFORM_NAME, distance_m=distance)
    return [source.view(target, 17.0 * k, np.random.default_rng(k)).image for k in range(count)]


def test_fitted_texture_gives_the_real_plates_slow_variance_and_a_uniform_plate_does_not():
    uniform = np.mean([slow_variance_share(image) for image in _plate_crops(SimAppearance())])
    textured = np.mean([slow_variance_share(image) for image in _plate_crops(SimAppearance(**FITTED_TEXTURE))])
    assert uniform < REAL_PLATE_SLOW_SHARE - 0.08
    assert textured == pytest.approx(REAL_PLATE_SLOW_SHARE, abs=0.03)


def _expected_plate_images(appearance: SimAppearance, looks: list[tuple[float, float]]) -> list:
    """Speckle-free renders of the empty plate (the expected image: the texture shows as it is)
    at each (viewpoint, plate yaw)."""
    source, distance = turntable_view_source(appearance)
    scene = source.scene
    config = dataclasses.replace(scene.config, speckle_enabled=False)
    plain = type(scene)(config, appearance=appearance, sonar_tilt_deg=scene.sonar_tilt_deg)
    return [plain.render(PLATFORM_NAME, viewpoint, distance, yaw, np.random.default_rng(0))
            for viewpoint, yaw in looks]


def test_texture_is_fixed_to_the_plate_and_keeps_its_mean_level():
    looks = [(0.0, 0.0), (90.0, 90.0), (0.0, 90.0)]
    uniform = _expected_plate_images(SimAppearance(), looks)
    textured = _expected_plate_images(SimAppearance(**FITTED_TEXTURE), looks)
    plate = uniform[0].labels == SceneLabel.TARGET
    ratio = textured[0].polar[plate] / uniform[0].polar[plate]
    # Patches: the texture shows, and the plate's mean level stays the uniform plate's.
    assert ratio.std() > 0.2
    assert textured[0].polar[plate].mean() == pytest.approx(uniform[0].polar[plate].mean(), rel=0.1)
    # Sonar and plate turned together see the same patches; the plate turned alone, others.
    assert np.allclose(textured[0].polar, textured[1].polar, rtol=1e-3, atol=1e-9)
    both = plate & (uniform[2].labels == SceneLabel.TARGET)
    assert both.sum() > 0.9 * plate.sum()
    assert not np.allclose(textured[0].polar[both], textured[2].polar[both], rtol=0.1)


def test_real_plate_slow_share_constant(real_data_dir):
    crops = read_real_training_crops(real_data_dir, [PLATFORM_NAME])
    assert np.mean([slow_variance_share(image) for image in crops.images]) == pytest.approx(REAL_PLATE_SLOW_SHARE,
                                                                                           abs=5e-4)
