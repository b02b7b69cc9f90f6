"""The settings of the sim-to-real experiment (:class:`Sim2RealConfig`) and its smoke-test preset."""

from __future__ import annotations

import dataclasses
import hashlib
import json

from agents.simdata.config import SyntheticConfig
from models.cnn_train_config import CNNTrainConfig


SHOTS = ("5", "10", "30", "all")
"""Real images per object of the few-shot arms (``all``: every training-sector frame)."""


@dataclasses.dataclass(frozen=True)
class Sim2RealConfig:
    """One sim-to-real experiment (every knob; its hash keys the cached results)."""

    seeds: int = 3
    """Seeds per arm (0..seeds-1): the k-shot draw, the init and the augmentation."""
    shots: tuple[str, ...] = SHOTS
    """k values of real_only and sim_pretrained."""
    synthetic: SyntheticConfig = dataclasses.field(
        default_factory=lambda: SyntheticConfig(per_object=6, frames=48, seed=0))
    """The sim training set."""
    heldout_synthetic: SyntheticConfig = dataclasses.field(
        default_factory=lambda: SyntheticConfig(per_object=2, frames=64, seed=1))
    """Sim targets the sim CNN never fits: its temperature and the sim PPO episodes."""
    cnn: CNNTrainConfig = dataclasses.field(
        default_factory=lambda: CNNTrainConfig(width=16, batch_size=64, learning_rate=3e-3, threads=1))
    """Architecture, optimiser and augmentation of every fit."""
    sim_steps: int = 500
    """Optimiser steps of sim training."""
    real_steps: int = 150
    """Optimiser steps of real-only training, at every k."""
    finetune_steps: int = 150
    """Optimiser steps of fine-tuning the sim CNN, at every k (same optimiser as from scratch:
    a lower peak learning rate, 1e-3, kept too much of the sim features; docs/sim2real.md)."""
    policy_timesteps: int = 30_000
    """PPO env steps of the sim-trained policy (0 skips the active-recognition part)."""
    policy_episodes: int = 1000
    """Real test episodes of the active-recognition evaluation."""
    perturbed_draws: int = 1
    """Perturbed draws per frame in the active part's look tables (the evaluation is clean)."""

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")
        unknown = set(self.shots) - set(SHOTS)
        if unknown:
            raise ValueError(f"unknown shots {sorted(unknown)}; choose from {SHOTS}")
        for name in ("sim_steps", "real_steps", "finetune_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    def to_json(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))

    @property
    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_json(), sort_keys=True).encode()).hexdigest()[:16]


QUICK = Sim2RealConfig(
    seeds=1,
    shots=("5", "all"),
    synthetic=SyntheticConfig(per_object=1, frames=16, seed=0),
    heldout_synthetic=SyntheticConfig(per_object=1, frames=32, seed=1),
    cnn=CNNTrainConfig(width=4, batch_size=32, threads=1),
    sim_steps=4,
    real_steps=4,
    finetune_steps=4,
    policy_timesteps=256,
    policy_episodes=20,
)
"""A smoke-test preset (seconds, meaningless numbers)."""
