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


def test_noise_floor_greys_the_shadows_and_spares_the_bright_returns():
    rng = np.random.default_rng(0)
    levels = np.zeros((200, 200), np.float32)
    levels[:, 100:] = 0.9
    out = augment.add_noise_floor(levels, 0.2, rng)
    assert np.all(out >= levels)
    # no-echo pixels become Rayleigh speckle of the drawn mean (std = mean * sqrt(4 / pi - 1))
    assert out[:, :100].mean() == pytest.approx(0.2, rel=0.02)
    assert out[:, :100].std() == pytest.approx(0.2 * np.sqrt(4 / np.pi - 1), rel=0.03)
    # in power, 0.9 plus a floor of mean 0.2 (mean power 0.2^2 * 4 / pi) rises by about 0.028
    assert out[:, 100:].mean() - 0.9 == pytest.approx(np.sqrt(0.81 + 0.04 * 4 / np.pi) - 0.9, abs=0.005)


def test_display_power_law_keeps_the_ends_and_orders_the_levels():
    levels = np.linspace(0.0, 1.0, 11, dtype=np.float32)
    brighter = augment.display_power_law(levels, 0.6)
    assert brighter[0] == 0.0 and brighter[-1] == 1.0
    assert np.all(np.diff(brighter) > 0) and np.all(brighter[1:-1] > levels[1:-1])
    assert augment.display_power_law(levels, 1.6)[5] == pytest.approx(0.5 ** 1.6)


def test_psf_blur_correlates_only_the_blurred_axis():
    white = np.random.default_rng(1).random((256, 256)).astype(np.float32)
    blurred = augment.psf_blur(white, 1.2, 0.0)  # along range (rows) only

    def lag1(a, axis):
        a = a - a.mean()
        return float((a * np.roll(a, 1, axis)).mean() / (a * a).mean())

    assert lag1(blurred, 0) > 0.6 and abs(lag1(blurred, 1)) < 0.05
    assert blurred.mean() == pytest.approx(white.mean(), abs=1e-3)


def test_sonar_appearance_is_seeded_bounded_and_refuses_colour():
    crop = np.random.default_rng(2).integers(0, 256, (40, 30)).astype(np.uint8)
    a = augment.sonar_appearance(crop, np.random.default_rng(5))
    assert a.shape == crop.shape and a.dtype == np.float32 and 0.0 <= a.min() and a.max() <= 255.0
    assert np.array_equal(a, augment.sonar_appearance(crop, np.random.default_rng(5)))
    changed = [not np.allclose(augment.sonar_appearance(crop, np.random.default_rng(s)), crop) for s in range(20)]
    assert 14 <= sum(changed) < 20  # no term drawn with probability 1/8
    with pytest.raises(ValueError, match="2-D"):
        augment.sonar_appearance(np.zeros((4, 4, 3)), np.random.default_rng(0))
