import numpy as np
import pytest

from models.splits import (DROPPED, GUARD_DEG, SECTOR_WIDTH_DEG, TEST, TRAIN, VAL, crossfit_fold,
                           random_frame_partition, sector_partition)


def test_sector_split_partitions_and_guard_bands():
    azimuth = np.linspace(0.0, 360.0, 3601, endpoint=False)
    codes = sector_partition(azimuth)
    sector = (azimuth // SECTOR_WIDTH_DEG).astype(int)
    offset = azimuth - sector * SECTOR_WIDTH_DEG
    near_edge = (offset < GUARD_DEG) | (offset > SECTOR_WIDTH_DEG - GUARD_DEG)
    assert np.all(codes[near_edge] == DROPPED)
    assert np.all(codes[~near_edge & (sector % 2 == 0)] == TEST)
    assert np.all(codes[~near_edge & (sector % 2 == 1)] == TRAIN)


def test_no_test_frame_within_four_degrees_of_a_training_frame():
    azimuth = np.linspace(0.0, 360.0, 7200, endpoint=False)
    codes = sector_partition(azimuth)
    train, test = azimuth[codes == TRAIN], azimuth[codes == TEST]
    gap = np.abs(test[:, None] - train[None, :]) % 360
    assert np.minimum(gap, 360 - gap).min() >= 2 * GUARD_DEG - 0.1


def test_viewpoints_45_degrees_apart_stay_in_one_partition():
    for phi in np.linspace(2.5, 20.0, 8):  # inside sector 0 (test), away from its edges
        codes = sector_partition(phi + 45.0 * np.arange(8))
        assert np.all(codes == TEST)
        assert np.all(sector_partition(phi + SECTOR_WIDTH_DEG + 45.0 * np.arange(8)) == TRAIN)


def test_crossfit_folds_are_sector_halves():
    assert crossfit_fold(np.array([22.5 + 3.0]))[0] == 0
    assert crossfit_fold(np.array([22.5 + 15.0]))[0] == 1


def test_random_split_is_deterministic_and_disjoint():
    a = random_frame_partition(1000, np.random.default_rng(3))
    b = random_frame_partition(1000, np.random.default_rng(3))
    assert np.array_equal(a, b)
    counts = np.bincount(a, minlength=3)
    assert counts[TRAIN] == 700 and counts[VAL] == 150 and counts[TEST] == 150
    with pytest.raises(ValueError, match="sum to 1"):
        random_frame_partition(10, np.random.default_rng(0), (0.5, 0.2, 0.2))
