"""The evaluation protocol's splits (GUIDE, "Evaluation protocol").

``sector`` (default, leak-free): per sequence, 16 sectors of 22.5 degrees of turntable azimuth;
even sectors are test, odd sectors train; frames within 2 degrees of a sector edge are dropped,
so no test frame has a training frame closer than 4 degrees.

Cross-fitting inside the training sectors: fold 0 is the first half of every odd sector, fold 1
the second half. A CNN fitted on one fold and applied to the other sees held-out frames whose
distance to its nearest training frame (0-11 degrees, in the same sector) resembles a test
frame's distance to the training set (4-12 degrees), which is what temperature scaling and PPO
training beliefs need. Holding out whole odd sectors instead would put validation frames 24-45
degrees from training and make the CNN look worse than it is at test time.

``random_frames_leaky``: the legacy frame-level random 70/15/15 split of the paper's public
code. Neighbouring frames are 3.5 degrees apart and nearly identical, so it leaks.
"""

from __future__ import annotations

import numpy as np

PARTITIONS = ("train", "val", "test", "dropped")
"""Partition codes stored per frame (index into this tuple)."""
SECTOR_COUNT = 16
SECTOR_WIDTH_DEG = 360.0 / SECTOR_COUNT
GUARD_DEG = 2.0
SPLITS = ("sector", "random_frames_leaky")
TRAIN, VAL, TEST, DROPPED = (PARTITIONS.index(p) for p in ("train", "val", "test", "dropped"))


def _sector_position(azimuth_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    azimuth = np.mod(np.asarray(azimuth_deg, dtype=np.float64), 360.0)
    sector = np.floor(azimuth / SECTOR_WIDTH_DEG).astype(int) % SECTOR_COUNT
    offset = azimuth - sector * SECTOR_WIDTH_DEG
    return sector, offset


def sector_partition(azimuth_deg: np.ndarray) -> np.ndarray:
    """Partition code (index into PARTITIONS) per frame under the sector split."""
    sector, offset = _sector_position(azimuth_deg)
    near_edge = (offset < GUARD_DEG) | (offset > SECTOR_WIDTH_DEG - GUARD_DEG)
    codes = np.where(sector % 2 == 0, TEST, TRAIN).astype(np.int8)
    codes[near_edge] = DROPPED
    return codes


def crossfit_fold(azimuth_deg: np.ndarray) -> np.ndarray:
    """0 for the first half of a sector, 1 for the second (meaningful for training frames)."""
    _, offset = _sector_position(azimuth_deg)
    return (offset >= SECTOR_WIDTH_DEG / 2).astype(np.int8)


def random_frame_partition(num_frames: int, rng: np.random.Generator,
                           fractions: tuple[float, float, float] = (0.70, 0.15, 0.15)) -> np.ndarray:
    """Legacy leaking split: each frame independently shuffled into train/val/test."""
    if not np.isclose(sum(fractions), 1.0):
        raise ValueError(f"split fractions must sum to 1, got {fractions}")
    order = rng.permutation(num_frames)
    n_train = int(round(fractions[0] * num_frames))
    n_val = int(round(fractions[1] * num_frames))
    codes = np.full(num_frames, TEST, dtype=np.int8)
    codes[order[:n_train]] = TRAIN
    codes[order[n_train:n_train + n_val]] = VAL
    return codes


def usable_sector_range(sector: int) -> tuple[float, float]:
    """Azimuth interval (degrees) of usable frames in one sector, guard bands removed."""
    start = sector * SECTOR_WIDTH_DEG
    return start + GUARD_DEG, start + SECTOR_WIDTH_DEG - GUARD_DEG
