"""The empty turntable in the real recordings' geometry looks like the real ``rotating-platform``
frames: the display and speckle defaults (`sonar_render.SonarConfig`, `sim.appearance`) were fitted
to these statistics of the real training-sector frames, recorded here as constants so the test
needs no data.

Real statistics (38 platform crops of the odd sectors): levels inside the plate (eroded mask, away
from the centre's bolts) median 130, standard deviation 27; the tank floor around it median 64,
standard deviation 22; intensity autocorrelation of the plate across pixels 0.71 0.43 0.17 at lags
1-3 and along range 0.38 at lag 1 (object crops of the empty plate).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sim.catalogue import PLATFORM_NAME
from sim.scene import SceneLabel
from sim.view_source import turntable_view_source

REAL = {"plate_median": 130, "plate_std": 27.3, "floor_median": 64, "floor_std": 22.2,
        "acf_across": (0.71, 0.43, 0.17), "acf_range": 0.38}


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


def test_plate_speckle_is_correlated_like_the_real_sonar(plate_frames):
    _, frames = plate_frames
    across, along = [], []
    for frame in frames:
        mask = cv2.erode((frame.fan_labels == SceneLabel.TARGET).astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
        rows, cols = np.nonzero(mask)
        r, c = int(rows.mean()), int(cols.mean())
        patch = frame.fan[r - 30 : r + 30, c - 30 : c + 30].astype(np.float64)
        x = patch - cv2.blur(patch, (15, 15))
        across.append([np.mean(x[:, k:] * x[:, :-k]) / x.var() for k in (1, 2, 3)])
        along.append(np.mean(x[1:] * x[:-1]) / x.var())
    assert np.mean(across, axis=0) == pytest.approx(REAL["acf_across"], abs=0.07)
    assert np.mean(along) == pytest.approx(REAL["acf_range"], abs=0.08)
