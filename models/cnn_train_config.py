"""The settings of one CNN training job (:class:`CNNTrainConfig`), apart from the trainer so that
reading them needs no torch."""

from __future__ import annotations

from dataclasses import dataclass

from models.splits import CROSSFIT_FOLD_COUNTS, SPLITS
from models.turntable import Task


@dataclass(frozen=True)
class CNNTrainConfig:
    """One CNN training job."""

    split: str = "sector"
    """``sector`` (leak-free, default) or ``random_frames_leaky`` (legacy, leaks)."""
    grouping: str = "objects17"
    """Label set: objects17, objects18, classes12 or materials6."""
    crop: str = "object"
    """Dataset crop: ``object`` or ``platform``."""
    width: int = 24
    """Channels of the first conv block (then 2w, 4w, 4w)."""
    dropout: float = 0.3
    max_epochs: int = 40
    """Epoch budget of the one-cycle schedule."""
    patience: int | None = None
    """Epochs without validation improvement before stopping; None runs the whole schedule and
    keeps the best epoch. Under the one-cycle schedule validation accuracy swings while the
    learning rate is high, so a short patience stops on a lucky early epoch before the rate comes
    down (README, Perception)."""
    batch_size: int = 64
    learning_rate: float = 3e-3
    weight_decay: float = 5e-4
    perturb_probability: float = 0.5
    """Share of training images that get the GUIDE's perturbation (occlusion + jitter)."""
    recrop_probability: float = 0.8
    """Share of training images randomly re-cropped (removes the crop size/aspect cue)."""
    appearance_probability: float = 0.0
    """Share of training images given the sonar-appearance augmentation (display power law, noise
    floor, point-spread width: `models.augment.sonar_appearance`) before preprocessing. Off for the
    real CNN; the sim-to-real fits set it (docs/sim2real.md)."""
    hflip: bool = True
    """Mirror across the bearing axis (a mirrored target is a plausible target)."""
    weight_average_decay: float = 0.0
    """Decay of an exponential moving average of the weights (and BatchNorm statistics), updated
    every optimiser step; the average is what is validated, early-stopped and returned. 0 turns it
    off (the raw weights). Averaging flattens the epoch-to-epoch swings of accuracy on another
    domain than the training one (a sim-trained CNN on real frames)."""
    crossfit_folds: int = 4
    """Cross-fit folds of the sector split (`models.splits`, 2 or 4): each cross-fit CNN fits about
    37% (2 folds) or 68% (4) of the training frames, so 4 give out-of-fold outputs (the training
    beliefs, the temperature, the fusion model) closer to the deployed CNN's; the cross-fits then
    train 3.7 times as many images, the whole CNN stage about 2.3 times (README, Perception)."""
    seed: int = 0
    threads: int = 2
    frames_per_sequence: int | None = None
    """Keep only every k-th frame so that this many remain per sequence (smoke tests)."""

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"unknown split {self.split!r}; choose one of {SPLITS}")
        Task(self.grouping, self.crop)  # validates both
        for name in ("width", "max_epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.crossfit_folds not in CROSSFIT_FOLD_COUNTS:
            raise ValueError(f"crossfit_folds must be one of {CROSSFIT_FOLD_COUNTS}, got {self.crossfit_folds!r}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {self.patience}")
        for name in ("perturb_probability", "recrop_probability", "appearance_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.weight_average_decay < 1.0:
            raise ValueError(f"weight_average_decay must lie in [0, 1), got {self.weight_average_decay}")
