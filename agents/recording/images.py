"""The images of one look a recording shows: polar, fan, labels and the CNN's input."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from models.look_table import LookTable


@dataclass(frozen=True)
class SonarImages:
    """What the sonar showed at one look; any field may be None."""

    polar: np.ndarray | None = None
    """(range bins, beams) uint8 polar image (sim)."""
    fan: np.ndarray | None = None
    """uint8 fan image (sim) or the dataset's Cartesian crop (real)."""
    polar_labels: np.ndarray | None = None
    """Ground-truth ``SceneLabel`` per polar cell (sim only)."""
    fan_labels: np.ndarray | None = None
    """Ground-truth ``SceneLabel`` per fan pixel (sim only)."""
    cnn_input: np.ndarray | None = None
    """The preprocessed float image the CNN classified (perturbed where the look was)."""
    crop_box: tuple[int, int, int, int] | None = None
    """(row_start, row_stop, col_start, col_stop) in ``fan`` of the crop the CNN input came from (sim)."""
    note: str | None = None
    """Something the reviewer should know about these images (logged as a warning at the look)."""


class ImageSource(Protocol):
    """Gives the images of one look (the recording's only image I/O)."""

    def images(self, sequence_index: int, frame: int, draw: int) -> SonarImages: ...


class TurntableImages:
    """Real turntable looks: the dataset crop as the fan image, and the CNN's 64x64 input.

    For a perturbed draw ``d`` the CNN input is rebuilt the way the look table was built
    (:mod:`models.look_table_builder`: the clean preprocessed image perturbed ``d`` times in
    sequence from the generator seeded ``[PERTURBATION_SEED, sequence, frame]``), so the image
    shown is the one whose posterior the table holds.
    """

    def __init__(self, table: LookTable) -> None:
        self.table = table

    def images(self, sequence_index: int, frame: int, draw: int) -> SonarImages:
        from models.augment import perturb
        from models.look_table_builder import PERTURBATION_SEED
        from models.preprocess import preprocess
        from models.turntable import read_gray

        paths = self.table.sequences[sequence_index].frame_paths
        if not paths:
            return SonarImages()
        crop = read_gray(Path(paths[frame]))
        view = preprocess(crop)
        rng = np.random.default_rng([PERTURBATION_SEED, sequence_index, frame])
        perturbed = view
        for _ in range(draw):
            perturbed = perturb(view, rng)
        return SonarImages(fan=crop, cnn_input=perturbed)
