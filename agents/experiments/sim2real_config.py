"""The settings of the sim-to-real experiment (:class:`Sim2RealConfig`) and its smoke-test preset."""

from __future__ import annotations

import dataclasses
import hashlib
import json

from agents.simdata.config import SyntheticConfig
from models.cnn_train_config import CNNTrainConfig
from sim.appearance import SimAppearance


SHOTS = ("5", "10", "30", "all")
"""Real images per object of the few-shot arms (``all``: every pool frame)."""


@dataclasses.dataclass(frozen=True)
class Sim2RealConfig:
    """One sim-to-real experiment (every knob; `fits_hash` keys the cached fits)."""

    seeds: int = 3
    """Seeds per arm (0..seeds-1): the k-shot draw, the init and the augmentation."""
    shots: tuple[str, ...] = SHOTS
    """k values of real_only and sim_pretrained."""
    synthetic: SyntheticConfig = dataclasses.field(
        default_factory=lambda: SyntheticConfig(per_object=6, frames=48, seed=0))
    """The sim training set, rendered with the calibrated appearance (:meth:`with_appearance`; the
    ``sim_only_uncalibrated`` arm renders the same settings with the physics defaults)."""
    heldout_synthetic: SyntheticConfig = dataclasses.field(
        default_factory=lambda: SyntheticConfig(per_object=2, frames=64, seed=1))
    """Sim targets the sim CNN never fits (same appearance as `synthetic`): the early stopping of
    ``sim_only_synthetic_val``, the sim CNN's temperature and the sim PPO episodes."""
    cnn: CNNTrainConfig = dataclasses.field(
        default_factory=lambda: CNNTrainConfig(width=16, batch_size=64, learning_rate=3e-3, threads=1,
                                               max_epochs=80, patience=30))
    """Architecture, optimiser and augmentation of every fit; its ``max_epochs`` is every fit's
    epoch budget (the one-cycle schedule's length) and its ``patience`` the early stopping's.
    Chosen on the real validation frames alone (docs/sim2real.md): under the one-cycle schedule
    validation accuracy swings until the learning rate has come down, so a patience of 8 (the
    CNN default then) stopped fits at epochs 23-26 of 40 whose validation accuracy, run on, kept
    rising to the end (0.70 to 0.81, 0.77 to 0.84), and real_only on every pool frame reached 0.90
    at 80 epochs against 0.88 at 40. A patience of 30 outlasts the gaps between improvements seen in those curves."""
    epoch_views: int = 1024
    """Training views per epoch at least: a smaller training set is repeated (each repeat freshly
    augmented) to about this many, so that an epoch, the patience and the budget mean a similar
    number of optimiser steps at every k (5 images per object would otherwise get 2 steps an epoch)."""
    synthetic_validation_every: int = 4
    """``sim_only_synthetic_val`` early-stops on every this many frames of each held-out synthetic
    sequence (all of them would make its epochs cost twice a sim_only epoch)."""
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
        for name in ("epoch_views", "synthetic_validation_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    def with_appearance(self, appearance: SimAppearance) -> Sim2RealConfig:
        """This config with both synthetic sets rendered with `appearance` (the calibrated one)."""
        return dataclasses.replace(self, synthetic=dataclasses.replace(self.synthetic, appearance=appearance),
                                   heldout_synthetic=dataclasses.replace(self.heldout_synthetic, appearance=appearance))

    @property
    def uncalibrated_synthetic(self) -> SyntheticConfig:
        """`synthetic` with the physics-default appearance (the ``sim_only_uncalibrated`` arm)."""
        return dataclasses.replace(self.synthetic, appearance=SimAppearance())

    @property
    def calibrated(self) -> bool:
        """Whether `synthetic` differs from the physics defaults at all."""
        return self.synthetic.appearance != SimAppearance()

    def to_json(self) -> dict:
        data = json.loads(json.dumps(dataclasses.asdict(self), default=str))
        for name in ("synthetic", "heldout_synthetic"):  # the appearance as its flat named parameters
            data[name] = getattr(self, name).to_json()
        return data

    @property
    def config_hash(self) -> str:
        return _hash(self.to_json())

    @property
    def fits_hash(self) -> str:
        """Hash of the settings a fit depends on (`config_hash` without `NOT_IN_FITS`): it keys the
        cached fits, so more seeds or shots, or another active part, reuse every fit already made."""
        return _hash({name: value for name, value in self.to_json().items() if name not in NOT_IN_FITS})


NOT_IN_FITS = ("seeds", "shots", "policy_timesteps", "policy_episodes", "perturbed_draws")
"""Settings no fit depends on (a fit's seeds and k-shot draw come from its own seed and k)."""


def _hash(data: dict) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


QUICK = Sim2RealConfig(
    seeds=1,
    shots=("5", "all"),
    synthetic=SyntheticConfig(per_object=1, frames=16, seed=0),
    heldout_synthetic=SyntheticConfig(per_object=1, frames=32, seed=1),
    cnn=CNNTrainConfig(width=4, batch_size=32, threads=1, max_epochs=2, patience=1),
    epoch_views=64,
    policy_timesteps=256,
    policy_episodes=20,
)
"""A smoke-test preset (seconds, meaningless numbers)."""
