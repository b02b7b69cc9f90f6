import cv2
import numpy as np
import pytest

from models.orientation import OrientationEstimator, axial_difference_deg, orientation_reference


def bar(direction_deg: float, size: int = 64) -> np.ndarray:
    """A bright bar through the centre; direction counter-clockwise from +x with y up."""
    image = np.zeros((size, size), np.float32)
    c = np.array([size / 2, size / 2])
    d = 22 * np.array([np.cos(np.deg2rad(direction_deg)), -np.sin(np.deg2rad(direction_deg))])
    cv2.line(image, tuple(np.round(c - d).astype(int)), tuple(np.round(c + d).astype(int)), 4.0, 3)
    return image


@pytest.mark.parametrize("direction", [0, 20, 45, 75, 90, 110, 135, 160])
def test_projection_angle_is_bar_direction_plus_90(direction):
    estimator = OrientationEstimator()
    expected = (direction + 90) % 180
    assert abs(axial_difference_deg(orientation_reference(bar(direction)), expected)) <= 2
    assert abs(axial_difference_deg(estimator(bar(direction)), expected)) <= 2


def test_fast_path_matches_reference_on_noisy_blobs():
    rng = np.random.default_rng(0)
    estimator = OrientationEstimator()
    for _ in range(20):
        image = bar(rng.uniform(0, 180)) + rng.rayleigh(0.5, (64, 64)).astype(np.float32)
        assert abs(axial_difference_deg(estimator(image), orientation_reference(image))) <= 2


def test_axial_difference_folds_the_180_degree_ambiguity():
    assert axial_difference_deg(10, 170) == pytest.approx(20)
    assert axial_difference_deg(170, 10) == pytest.approx(-20)
    assert axial_difference_deg(100, 100 + 180) == pytest.approx(0)
    assert -90 <= axial_difference_deg(0, 90) < 90
