import numpy as np
import pytest

from models import augment
from models.preprocess import INPUT_SIZE, _median_and_percentile, preprocess


def test_shape_range_and_background():
    rng = np.random.default_rng(0)
    for shape in [(60, 90), (200, 120), (64, 64, 3)]:
        image = rng.integers(0, 40, shape).astype(np.uint8)
        x = preprocess(image)
        assert x.shape == (INPUT_SIZE, INPUT_SIZE) and x.dtype == np.float32
        assert np.isfinite(x).all()
        assert abs(np.median(x)) < 0.2  # background at 0
        assert x.min() >= -3.0 and x.max() <= 10.0


def test_one_partial_sort_gives_numpys_median_and_percentile_exactly():
    """Bit for bit and dtype for dtype, on odd and even sizes, ties (8-bit levels), both halves of
    numpy's interpolation and the ends."""
    rng = np.random.default_rng(4)
    for trial in range(600):
        n = int(rng.integers(1, 5000))
        values = (rng.integers(0, 256, n) if trial % 2 else rng.normal(0.0, 50.0, n)).astype(np.float32)
        for q in (99.0, 50.0, 37.5, 0.0, 100.0):
            median, top = _median_and_percentile(values, q)
            expected_median, expected_top = np.median(values), np.percentile(values, q)
            assert median == expected_median and median.dtype == expected_median.dtype
            assert top == expected_top and top.dtype == expected_top.dtype, (n, q)


def test_gain_does_not_change_the_output():
    rng = np.random.default_rng(1)
    image = rng.rayleigh(10.0, (80, 70))
    image[30:50, 20:40] += 100
    assert np.allclose(preprocess(image), preprocess(image * 2.0), atol=1e-4)


def test_no_padding_outlines_the_crop():
    """A crop whose content fills it leaves no constant border, whatever its aspect."""
    rng = np.random.default_rng(2)
    for shape in [(60, 180), (180, 60)]:
        x = preprocess(rng.rayleigh(10.0, shape))
        for edge in (x[0], x[-1], x[:, 0], x[:, -1]):
            assert edge.std() > 0.05


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="NaN"):
        preprocess(np.full((10, 10), np.nan))
    with pytest.raises(ValueError, match="too small"):
        preprocess(np.zeros((1, 10)))
    with pytest.raises(ValueError, match="shape"):
        preprocess(np.zeros((4, 4, 4, 4)))


def test_perturbation_follows_the_guide():
    rng = np.random.default_rng(3)
    image = np.zeros((64, 64), np.float32)
    image[20:44, 20:44] = 5.0
    noisy = rng.uniform(0.0, 1.0, (64, 64)).astype(np.float32)
    for _ in range(20):
        occluded = augment.occlude(noisy, rng)
        covered = np.mean(occluded != noisy)
        assert 0.09 <= covered <= 0.31
        assert np.allclose(occluded[occluded != noisy], np.median(noisy))
    shifted = augment.jitter(image, np.random.default_rng(4))
    rows, cols = np.nonzero(shifted == 5.0)
    assert abs(rows.min() - 20) <= 6 and abs(cols.min() - 20) <= 6


def test_recrop_sizes():
    rng = np.random.default_rng(5)
    image = np.zeros((100, 50))
    for _ in range(20):
        crop = augment.recrop(image, rng)
        assert 70 <= crop.shape[0] <= 100 and 35 <= crop.shape[1] <= 50
