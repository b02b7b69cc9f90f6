"""The settings of the realism report's domain classifier (:class:`RealismConfig`), apart from the
report so that reading them (the command line's flags) needs no torch."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RealismConfig:
    """How the domain classifier (agents/evaluation/realism.py) is trained."""

    epochs: int = 12
    """Training epochs of each fold's classifier (one-cycle schedule, no early stopping: the
    held-out part is only ever scored)."""
    width: int = 8
    """Channels of the first conv block of the recogniser's architecture (`models.cnn.SonarCNN`;
    the recogniser uses 24): small and fast on one CPU thread."""
    batch_size: int = 64
    learning_rate: float = 3e-3
    seed: int = 0
    """Seeds the balancing draws and each fold's training."""
    threads: int = 1
    """Torch threads."""

    def __post_init__(self) -> None:
        for name in ("epochs", "width", "batch_size", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
