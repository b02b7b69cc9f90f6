"""The empty turntable in the real recordings' geometry looks like the real ``rotating-platform``
frames: the display and speckle defaults (`sonar_render.SonarConfig`, `sim.appearance`) were fitted
to these statistics of the real training-sector frames, recorded here as constants so the test
needs no data.

Real statistics (38 platform crops of the odd sectors): levels inside the plate (eroded mask, away
from the centre's bolts) median 130, standard deviation 27; the tank floor around it median 64,
standard deviation 22. Speckle autocorrelation of the plate (`sim.crop_statistics.speckle_autocorrelation`
of the 38 training-sector ``object`` crops of the empty plate; `test_real_plate_speckle_constants`
recomputes it from the data): along range 0.411 0.105 -0.001 -0.020, across beams 0.741 0.508
0.290 0.235 at lags 1-4 px. A range response of 0.4 / 0.7 bins (`SonarConfig.psf_range_bins`,
`detection_range_bins`) reproduces it; the defaults keep the first release's 0.3 / 0.6 (the
sim-only CNN scored lower with the fitted one). Across beams the real plate also correlates at
lags no beam response reaches (its own texture), so only lag 1 is held to it there.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agents.evaluation.realism import read_real_training_crops
from sim.appearance import SimAppearance
from sim.catalogue import PLATFORM_NAME
from sim.crop_statistics import speckle_autocorrelation
from sim.scene import SceneLabel
from sim.view_source import SimTarget, SimViewSource, turntable_view_source

REAL = {"plate_median": 130, "plate_std": 27.3, "floor_median": 64, "floor_std": 22.2,
        "speckle_along_range": (0.411, 0.105, -0.001, -0.020), "speckle_across_beams": (0.741, 0.508, 0.290, 0.235)}


@pytest.fixture(scope="module")
def plate_frames():
    source, distance = turntable_view_source()
    return source.scene, [source.scene.render(PLATFORM_NAME, 0.0, distance, yaw, np.random.default_rng(int(yaw)))
                          for yaw in (0.0, 20.0, 45.0, 70.0)]


def _region(frames, label: int, erosion: int = 9) -> np.ndarray:
    values = []
    for frame in frames:
        mask = cv2.erode((frame.fan_labels == label).astype(np.uint8), np.ones((erosion, erosion), np.uint8)) > 0
        values.append(frame.fan[mask].astype(np.float64))
    return np.concatenate(values)


def test_plate_and_floor_levels_match_the_real_frames(plate_frames):
    _, frames = plate_frames
    plate = _region(frames, SceneLabel.TARGET)
    floor = _region(frames, SceneLabel.SEAFLOOR)
    assert np.median(plate) == pytest.approx(REAL["plate_median"], abs=10)
    assert plate.std() == pytest.approx(REAL["plate_std"], abs=5)
    assert np.median(floor) == pytest.approx(REAL["floor_median"], abs=10)
    assert floor.std() == pytest.approx(REAL["floor_std"], abs=5)
    # The plate stands out from the floor by about as much as the real one (66 levels).
    assert np.median(plate) - np.median(floor) == pytest.approx(66, abs=12)


def _mean_speckle(images) -> tuple[np.ndarray, np.ndarray]:
    """Mean speckle autocorrelation (along range, across beams) over crops."""
    pairs = [speckle_autocorrelation(image) for image in images]
    return tuple(np.mean([pair[axis] for pair in pairs], axis=0) for axis in (0, 1))


def _plate_speckle(source: SimViewSource, distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The same over 24 rendered crops of the empty plate."""
    target = SimTarget(PLATFORM_NAME, distance_m=distance_m)
    return _mean_speckle(source.view(target, 17.0 * k, np.random.default_rng(k)).image for k in range(24))


FITTED_RANGE_RESPONSE = {"psf_range_bins": 0.4, "detection_range_bins": 0.7}
"""The pulse and detection widths (range bins) that reproduce the real plate's speckle along range."""


def test_the_fitted_range_response_reproduces_the_real_plate_speckle():
    along, across = _plate_speckle(*turntable_view_source(SimAppearance(**FITTED_RANGE_RESPONSE)))
    # The correlation length along range (lags 1-2 summed: 0.516 real) and the first lag across beams.
    assert along[:2].sum() == pytest.approx(sum(REAL["speckle_along_range"][:2]), abs=0.05)
    assert across[0] == pytest.approx(REAL["speckle_across_beams"][0], abs=0.05)


def test_the_default_range_response_gives_shorter_speckle_than_the_real_sonar():
    # The defaults (0.3 / 0.6 bins) are kept for the sim-only CNN's sake: about 0.40 against 0.52.
    along, across = _plate_speckle(*turntable_view_source())
    assert sum(REAL["speckle_along_range"][:2]) - along[:2].sum() > 0.08
    assert across[0] == pytest.approx(REAL["speckle_across_beams"][0], abs=0.05)


def test_real_plate_speckle_constants(real_data_dir):
    crops = read_real_training_crops(real_data_dir, [PLATFORM_NAME])
    assert len(crops.images) == 38
    along, across = _mean_speckle(crops.images)
    assert along == pytest.approx(REAL["speckle_along_range"], abs=5e-4)
    assert across == pytest.approx(REAL["speckle_across_beams"], abs=5e-4)


def test_speckle_autocorrelation_of_independent_pixels_is_near_zero_and_bad_crops_are_refused():
    noise = np.random.default_rng(0).integers(40, 200, size=(120, 120), dtype=np.uint8)
    along, across = speckle_autocorrelation(noise)
    # A 6 px local mean makes independent pixels correlate by about -1/(4 pi 6^2) at short lags.
    assert np.all(np.abs(along) < 0.03) and np.all(np.abs(across) < 0.03)
    with pytest.raises(ValueError, match="too small"):
        speckle_autocorrelation(noise[:12, :12])
    with pytest.raises(ValueError, match="no texture"):
        speckle_autocorrelation(np.full((40, 40), 90, dtype=np.uint8))
    with pytest.raises(ValueError, match="8-bit"):
        speckle_autocorrelation(noise.astype(np.float32))
