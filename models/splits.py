"""The evaluation protocol's splits (GUIDE, "Evaluation protocol").

``sector`` (default, leak-free): per sequence, 16 sectors of 22.5 degrees of turntable azimuth;
even sectors are test, odd sectors train; frames within 2 degrees of a sector edge are dropped,
so no test frame has a training frame closer than 4 degrees.

Cross-fitting inside the training sectors, with 2 or 4 folds (`CROSSFIT_FOLD_COUNTS`). With 2,
fold 0 is the first half of every odd sector and fold 1 the second half; with 4, the odd sectors
form two groups (sectors 1, 5, 9, 13 and 3, 7, 11, 15) and fold ``2 * group + half`` is one half of
one group's sectors. Frames within ``CROSSFIT_GUARD_DEG / 2`` of the middle of an odd sector
belong to no fold (the cross-fit guard band; the deployed CNN still trains on them). Cross-fit
model k holds out fold k and fits every other training frame except the guard bands of fold k's
sectors (`crossfit_fit_mask`): with 2 folds that is the other fold (about 37% of the training
frames), with 4 about 68%, so the out-of-fold outputs come from CNNs closer to the deployed one.
Either way a held-out frame has the other half of its own sector, across the guard band, as its
nearest fitted frames, i.e. the angular distance from the fit that test frames have from the
training sectors: with the 5-degree guard, median 10.0 (p10-p90 6.7-13.2) degrees against test
10.2 (6.5-13.7) on the real data, where halves without a guard gave 6.5 (3.2-10.2) and a
temperature sharper than test wants. The guard was chosen from frame azimuths alone (no labels,
no CNN) as the value that matches the two distributions. Holding out whole odd sectors instead
would put held-out frames 24-45 degrees from training and make the CNN look worse than it is at
test time.

One fixed validation set (`validation_split`), for fits that early-stop on real frames without
cross-fitting (the sim-to-real experiment): in every other training sector (1, 5, 9, 13) cross-fit
fold 1 is validation and fold 0 may be trained on, with the cross-fit guard band between them in
neither; the other training sectors (3, 7, 11, 15) may be trained on whole. Validation frames then
sit at least ``CROSSFIT_GUARD_DEG`` (at the cross-fit held-out distances) from the nearest frame a
fit may draw, and about two thirds of the training frames stay available for training (fold 0 of
every sector alone would leave about a third).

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
"""Frames within this many degrees of a sector edge are dropped (so test and training frames
are at least 2 * GUARD_DEG apart)."""
CROSSFIT_GUARD_DEG = 5.0
"""Width of the band in the middle of every training sector that neither cross-fit fold holds."""
NO_FOLD = -1
"""Cross-fit membership of a frame in the cross-fit guard band (or outside the training sectors)."""
CROSSFIT_FOLD_COUNTS = (2, 4)
"""The numbers of cross-fit folds the split defines (module docstring)."""
SPLITS = ("sector", "random_frames_leaky")
TRAIN, VAL, TEST, DROPPED = (PARTITIONS.index(p) for p in ("train", "val", "test", "dropped"))


def _sector_position(azimuth_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    azimuth = np.mod(np.asarray(azimuth_deg, dtype=np.float64), 360.0)
    sector = np.floor(azimuth / SECTOR_WIDTH_DEG).astype(int) % SECTOR_COUNT
    offset = azimuth - sector * SECTOR_WIDTH_DEG
    return sector, offset


def sector_index(azimuth_deg: np.ndarray) -> np.ndarray:
    """Sector (0 .. SECTOR_COUNT - 1) of each azimuth; odd sectors are the training sectors."""
    return _sector_position(azimuth_deg)[0]


def sector_partition(azimuth_deg: np.ndarray) -> np.ndarray:
    """Partition code (index into PARTITIONS) per frame under the sector split."""
    sector, offset = _sector_position(azimuth_deg)
    near_edge = (offset < GUARD_DEG) | (offset > SECTOR_WIDTH_DEG - GUARD_DEG)
    codes = np.where(sector % 2 == 0, TEST, TRAIN).astype(np.int8)
    codes[near_edge] = DROPPED
    return codes


def _fold_of(sector: np.ndarray, half: np.ndarray, folds: int) -> np.ndarray:
    """Fold ``half + 2 * group`` of a half of a training sector, group ``(sector // 2) % (folds // 2)``."""
    if folds not in CROSSFIT_FOLD_COUNTS:
        raise ValueError(f"cross-fit folds must be one of {CROSSFIT_FOLD_COUNTS}, got {folds!r}")
    return (half + 2 * ((sector // 2) % (folds // 2))).astype(np.int8)


def crossfit_fold(azimuth_deg: np.ndarray, folds: int = 2) -> np.ndarray:
    """The fold of every azimuth, guard band included: ``half + 2 * group`` with half 0 for the first
    half of a sector and 1 for the second, and group ``(sector // 2) % (folds // 2)`` (always 0 with
    2 folds; with 4, sectors 1, 5, 9, 13 are group 0 and 3, 7, 11, 15 group 1). Meaningful for
    training frames; for a guard-band frame it is the fold of the half it lies in."""
    sector, offset = _sector_position(azimuth_deg)
    return _fold_of(sector, (offset >= SECTOR_WIDTH_DEG / 2).astype(int), folds)


def _in_crossfit_guard(azimuth_deg: np.ndarray) -> np.ndarray:
    _, offset = _sector_position(azimuth_deg)
    return np.abs(offset - SECTOR_WIDTH_DEG / 2) < CROSSFIT_GUARD_DEG / 2


def crossfit_member(azimuth_deg: np.ndarray, folds: int = 2) -> np.ndarray:
    """Cross-fit fold a training-sector frame belongs to: ``crossfit_fold``, or ``NO_FOLD`` inside
    the cross-fit guard band (``CROSSFIT_GUARD_DEG`` wide, centred on the sector's middle) and for
    frames outside the training partition (test sectors, edge guard bands)."""
    azimuth = np.asarray(azimuth_deg, dtype=np.float64)
    member = crossfit_fold(azimuth, folds)
    member[_in_crossfit_guard(azimuth)] = NO_FOLD
    member[sector_partition(azimuth) != TRAIN] = NO_FOLD
    return member


def crossfit_fit_mask(azimuth_deg: np.ndarray, model: int, folds: int) -> np.ndarray:
    """The frames cross-fit model `model` fits: training frames outside fold `model` and outside the
    guard bands of that fold's sectors (so its held-out frames keep the guard band between them and
    the nearest fitted frame)."""
    azimuth = np.asarray(azimuth_deg, dtype=np.float64)
    if not 0 <= model < folds:
        raise ValueError(f"cross-fit model must lie in [0, {folds}), got {model}")
    fold = crossfit_fold(azimuth, folds)
    same_sectors = fold // 2 == model // 2
    return (sector_partition(azimuth) == TRAIN) & (fold != model) & ~(_in_crossfit_guard(azimuth) & same_sectors)


def adjacent_crossfit_model(azimuth_deg: np.ndarray, folds: int) -> np.ndarray:
    """For test-sector frames: a cross-fit model that fitted the training half-sector next to the
    frame, the one its nearest training frames lie in (a frame in the first half of test sector e
    is nearest the second half of sector e - 1, which the model holding out the first halves of
    e - 1's group fitted; symmetrically for the second half)."""
    sector, offset = _sector_position(azimuth_deg)
    half = (offset >= SECTOR_WIDTH_DEG / 2).astype(int)
    return _fold_of(np.where(half == 0, sector - 1, sector + 1) % SECTOR_COUNT, half, folds)


VALIDATION_SECTOR_PERIOD = 4
"""`validation_split` takes its validation frames from the training sectors s with
``s % VALIDATION_SECTOR_PERIOD == 1`` (every other training sector)."""


def validation_split(azimuth_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(validation, pool) masks of the fixed validation split (module docstring): validation frames,
    and the training-sector frames a fit may train on; both empty outside the training partition."""
    azimuth = np.asarray(azimuth_deg, dtype=np.float64)
    sector, _ = _sector_position(azimuth)
    member = crossfit_member(azimuth)
    split_sector = sector % VALIDATION_SECTOR_PERIOD == 1
    validation = split_sector & (member == 1)
    pool = (sector_partition(azimuth) == TRAIN) & (~split_sector | (member == 0))
    return validation, pool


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
