"""The settings of one PPO training job (:class:`TrainConfig`) and their JSON form.

Kept apart from the trainer so that loading a trained policy needs neither SB3's trainer nor
the env factories.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from agents.env import ENV_ID, RewardWeights
from models.paths import DEFAULT_CNN_DIR, DEFAULT_POLICY_ROOT
from models.protocol import TRAINING_CONDITION, VIEWPOINT_RADIUS_M

PPO_AGENTS = ("proposed", "model_free")


@dataclass(frozen=True)
class TrainConfig:
    """One PPO training job (CleanRL style: every knob here, JSON-serialised next to the policy)."""

    agent: str = "proposed"
    """``proposed`` (belief state + information reward) or ``model_free`` (latest posterior only)."""
    out_dir: Path = DEFAULT_POLICY_ROOT / "proposed"
    """Policy folder (checkpoints, final policy, curve, config)."""
    cnn_dir: Path = DEFAULT_CNN_DIR
    """CNN run whose cached look table feeds the env."""
    data_dir: Path | None = None
    """Real dataset folder (None: models.paths resolution)."""
    timesteps: int = 200_000
    """Total env steps of PPO training (resuming counts the steps already done)."""
    seed: int = 0
    """Seeds numpy, torch, the envs and PPO."""
    perturbed_probability: float = 0.0
    """Share of training episodes with perturbed draws (``--perturbed`` sets 0.5)."""
    arc_probability: float = 0.0
    """Share of the non-perturbed training episodes with an occluded arc (models.protocol)."""
    orientation_features: bool = True
    """Ablation switch: cos/sin of the aspect change in the observation (proposed only)."""
    info_reward: bool = True
    """Ablation switch: the entropy-reduction reward (always off for model_free)."""
    radius_m: float = VIEWPOINT_RADIUS_M
    """Radius of the viewpoint circle (metres)."""
    reward: RewardWeights = field(default_factory=RewardWeights)
    """Reward weights (``info`` is zeroed when the information reward is off)."""
    n_envs: int = 8
    """Parallel envs (one process, DummyVecEnv)."""
    n_steps: int = 256
    """Rollout length per env per PPO update."""
    batch_size: int = 256
    """PPO minibatch size."""
    n_epochs: int = 10
    """PPO epochs per update."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    gamma: float = 1.0
    """Discount; episodes are at most 8 steps, so the objective is left undiscounted."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    ent_coef: float = 0.01
    """Entropy bonus of the PPO loss."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the actor and of the critic (tanh)."""
    log_belief_features: bool = True
    """Feed the networks :class:`LogBeliefFeatures` (observation + log-belief features) instead of
    the raw observation; the observation space is the same either way."""
    checkpoint_every: int = 50_000
    """Env steps between checkpoints."""
    bench_steps: int = 20_000
    """Env steps of the env-only speed measurement written to config.json."""

    def __post_init__(self) -> None:
        if self.agent not in PPO_AGENTS:
            raise ValueError(f"agent must be one of {PPO_AGENTS}, got {self.agent!r}")
        if self.timesteps < 1 or self.checkpoint_every < 1:
            raise ValueError("timesteps and checkpoint_every must be positive")

    @property
    def env_options(self) -> dict:
        """Env constructor flags of this policy's observation."""
        if self.agent == "model_free":
            return {"observation_mode": "model_free", "orientation_features": False}
        return {"observation_mode": "belief", "orientation_features": self.orientation_features}

    @property
    def effective_reward(self) -> RewardWeights:
        if self.agent == "model_free" or not self.info_reward:
            return replace(self.reward, info=0.0)
        return self.reward

    def run_name(self, started: float) -> str:
        return f"{ENV_ID}__{self.agent}__{self.seed}__{int(started)}"

    def to_json(self) -> dict:
        return json.loads(json.dumps(asdict(self), default=str))


def config_from_json(data: dict) -> TrainConfig:
    data = dict(data)
    data.setdefault("log_belief_features", False)
    data.setdefault("arc_probability", 0.0)  # policies trained before the field existed
    data["reward"] = RewardWeights(**data["reward"])
    data["net_arch"] = tuple(data["net_arch"])
    for key in ("out_dir", "cnn_dir", "data_dir"):
        data[key] = None if data[key] is None else Path(data[key])
    return TrainConfig(**data)


def mixed_training_config(**settings) -> TrainConfig:
    """A job on the training mix of clean, perturbed and occluded-arc episodes that the demo's
    policies and the fusion model use (`models.protocol.TRAINING_CONDITION`)."""
    return TrainConfig(perturbed_probability=TRAINING_CONDITION.perturbed_probability,
                       arc_probability=TRAINING_CONDITION.arc_probability, **settings)


def seed_name(name: str, seed: int, first_seed: int) -> str:
    """The policy name of one training seed: the first keeps ``name``, the others ``name_seedS``."""
    return name if seed == first_seed else f"{name}_seed{seed}"
