"""Fixtures the tests build themselves (no real data needed)."""

from __future__ import annotations

import dataclasses

import numpy as np

from models.look_table import LookTable, SequenceLooks
from models.splits import sector_partition
from sonar_render import ARIS_EXPLORER_3000

PLAIN_ARIS = dataclasses.replace(ARIS_EXPLORER_3000, psf_range_bins=0.0, psf_beams=0.0, detection_range_bins=0.0,
                                 sidelobe_level_db=None, sidelobe_floor_db=None, speckle_looks=1.0,
                                 speckle_enabled=False, noise_intensity=0.0, elevation_jitter=False,
                                 azimuth_edge_gain_db=0.0)
"""The ARIS with expected images, every beam equally sensitive, and no blur, side lobes, noise or
jitter: each cell shows its own echo, so a test of a scene term knows where every echo lands."""


def synthetic_look_table(
    rng: np.random.Generator,
    num_classes: int = 4,
    sequences_per_class: int = 2,
    frames: int = 96,
    perturbed_draws: int = 2,
    accuracy: float = 0.7,
    occluded_draws: int = 2,
) -> LookTable:
    """A small table for tests: each frame's posterior peaks on the true class with probability
    ``accuracy`` (else on a random class); partitions follow the sector protocol."""
    names = tuple(f"class-{i}" for i in range(num_classes))
    sequences = []
    for label in range(num_classes):
        for s in range(sequences_per_class):
            azimuth = 360.0 * np.arange(frames) / frames
            peak = np.where(rng.random((frames, 1 + perturbed_draws + occluded_draws)) < accuracy, label,
                            rng.integers(0, num_classes, (frames, 1 + perturbed_draws + occluded_draws)))
            logits = rng.normal(0.0, 0.5, (frames, 1 + perturbed_draws + occluded_draws, num_classes))
            np.put_along_axis(logits, peak[..., None], 2.5, axis=-1)
            posterior = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
            sequences.append(SequenceLooks(
                sequence_id=f"{names[label]}/object-pose{s}",
                label=label,
                azimuth_deg=azimuth,
                partition=sector_partition(azimuth),
                posterior=posterior,
                orientation_deg=rng.uniform(0.0, 180.0, (frames, 1 + perturbed_draws + occluded_draws)),
                occluded_draws=occluded_draws,
            ))
    confusion = np.full((num_classes, num_classes), (1 - accuracy) / num_classes)
    confusion[np.diag_indices(num_classes)] += accuracy
    return LookTable(names, np.full(num_classes, 1.0 / num_classes), confusion, tuple(sequences), "synthetic")
