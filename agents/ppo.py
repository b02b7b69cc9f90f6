"""PPO viewpoint policies: training (``train_policy``) and the deployed agent (``PPOAgent``).

Two policies share this code: ``proposed`` (MaskablePPO on the belief state, with the
information reward) and ``model_free`` (MaskablePPO on the latest CNN posterior alone, no
fusion, no information reward). Ablations of ``proposed`` switch off the orientation features
or the information reward. Training runs on the train partition of the look table, whose
posteriors are out-of-fold (cross-fitted), so belief dynamics match those at test time.

A policy folder holds ``config.json`` (the :class:`TrainConfig`, run name, env options,
measured speeds), ``policy.zip`` (the final MaskablePPO), ``checkpoints/`` (resumed from the
latest), ``training_curve.json`` and ``training_curve.png``.

At deployment :class:`PPOAgent` runs the actor network as a few numpy matrix products (exported
from the trained torch policy and checked against ``MaskablePPO.predict``), because SB3's
``predict`` spends most of its ~0.3 ms in input handling, not in the network.

The observation stays the paper's policy state; what the network *sees* of the belief is the
features extractor's business (:class:`LogBeliefFeatures`, on by default): in probability space
a belief of 0.99 and one of 0.999 differ by 0.009, a tenth of the spread PPO's tanh units need to
tell them apart, while the stop decision hinges on exactly that difference (the error rate drops
tenfold). The extractor appends the scaled log-belief, log(1 - max b) and the log-margin between
the two most likely classes; :class:`NumpyActor` applies the same transform.
"""

from __future__ import annotations

import io
import json
import re
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from sb3_contrib import MaskablePPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from tqdm.auto import tqdm

from agents.env import DEFAULT_RADIUS_M, ENV_ID, STOP_ACTION, ActiveFLSEnv, DecisionState, RewardWeights
from agents.plots import plot_training_curve
from models.atomic_file import write_atomic
from models.look_table import LookTable
from models.paths import RUNS_DIR

PPO_AGENTS = ("proposed", "model_free")
DEFAULT_POLICY_ROOT = RUNS_DIR / "demo" / "ppo"
"""Default policy folders: DEFAULT_POLICY_ROOT / agent name."""
CHECKPOINT_PATTERN = re.compile(r"ppo_(\d+)\.zip$")


@dataclass(frozen=True)
class TrainConfig:
    """One PPO training job (CleanRL style: every knob here, JSON-serialised next to the policy)."""

    agent: str = "proposed"
    """``proposed`` (belief state + information reward) or ``model_free`` (latest posterior only)."""
    out_dir: Path = DEFAULT_POLICY_ROOT / "proposed"
    """Policy folder (checkpoints, final policy, curve, config)."""
    cnn_dir: Path = RUNS_DIR / "demo" / "cnn"
    """CNN run whose cached look table feeds the env."""
    data_dir: Path | None = None
    """Real dataset folder (None: models.paths resolution)."""
    timesteps: int = 200_000
    """Total env steps of PPO training (resuming counts the steps already done)."""
    seed: int = 0
    """Seeds numpy, torch, the envs and PPO."""
    perturbed_probability: float = 0.0
    """Share of training episodes with perturbed draws (``--perturbed`` sets 0.5)."""
    orientation_features: bool = True
    """Ablation switch: cos/sin of the aspect change in the observation (proposed only)."""
    info_reward: bool = True
    """Ablation switch: the entropy-reduction reward (always off for model_free)."""
    radius_m: float = DEFAULT_RADIUS_M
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
    data.setdefault("log_belief_features", False)  # policies trained before the field existed
    data["reward"] = RewardWeights(**data["reward"])
    data["net_arch"] = tuple(data["net_arch"])
    for key in ("out_dir", "cnn_dir", "data_dir"):
        data[key] = None if data[key] is None else Path(data[key])
    return TrainConfig(**data)


def make_env(table: LookTable, config: TrainConfig, partition: str = "train",
             perturbed_probability: float | None = None) -> ActiveFLSEnv:
    """The env a policy was (or is being) trained on, on ``partition``."""
    return ActiveFLSEnv(
        table, partition=partition,
        perturbed_probability=config.perturbed_probability if perturbed_probability is None else perturbed_probability,
        radius_m=config.radius_m, reward=config.effective_reward, **config.env_options)


def measure_env_steps_per_s(env: ActiveFLSEnv, steps: int, seed: int) -> float:
    """Env-only speed: reset/step with random allowed actions (choice time excluded)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    elapsed = 0.0
    for _ in range(steps):
        mask = env.action_masks()
        action = int(rng.choice(np.flatnonzero(mask))) if rng.random() < 0.85 else STOP_ACTION
        start = time.perf_counter()
        _, _, terminated, _, _ = env.step(action)
        if terminated:
            env.reset()
        elapsed += time.perf_counter() - start
    return steps / elapsed


LOG_FLOOR = 1e-6
"""Smallest probability the log features resolve (the belief update's likelihood floor)."""


def log_belief_features(observation, num_classes: int, xp=np):
    """``[observation, s(b), s(1 - max b), s(b_1) - s(b_2)]`` with s(p) = 1 + log(max(p, LOG_FLOOR)) / 13.8.

    ``observation`` is (..., D) with the belief (or latest posterior) in its first ``num_classes``
    entries; s maps [1e-6, 1] onto [0, 1]; b_1 >= b_2 are the two largest entries. ``xp`` is
    ``numpy`` or ``torch``: the one definition serves training (torch) and deployment (numpy).
    """
    scale = -float(np.log(LOG_FLOOR))
    if xp is np:
        def log(v):
            return np.log(np.maximum(v, LOG_FLOOR))
        cat, top2 = np.concatenate, lambda b: -np.sort(-b, axis=-1)[..., :2]
    else:
        def log(v):
            return xp.log(xp.clamp(v, min=LOG_FLOOR))
        cat, top2 = xp.cat, lambda b: xp.topk(b, 2, dim=-1).values
    belief = observation[..., :num_classes]
    top = top2(belief)
    logs = log(belief) / scale + 1.0
    error = log(1.0 - top[..., :1]) / scale + 1.0
    margin = (log(top[..., :1]) - log(top[..., 1:2])) / scale
    return cat([observation, logs, error, margin], -1)


class LogBeliefFeatures(BaseFeaturesExtractor):
    """SB3 features extractor: :func:`log_belief_features` of the observation (no parameters)."""

    def __init__(self, observation_space, num_classes: int) -> None:
        super().__init__(observation_space, int(observation_space.shape[0]) + num_classes + 2)
        self.num_classes = int(num_classes)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return log_belief_features(observations, self.num_classes, xp=torch)


class NumpyActor:
    """The actor of a trained SB3 policy as numpy arrays: features extractor (identity or
    :class:`LogBeliefFeatures`), MLP, masked argmax of the logits."""

    _ACTIVATIONS = {nn.Tanh: np.tanh, nn.ReLU: lambda x: np.maximum(x, 0.0)}

    def __init__(self, policy) -> None:
        extractor = policy.pi_features_extractor
        if isinstance(extractor, LogBeliefFeatures):
            self.log_features_classes: int | None = extractor.num_classes
        elif isinstance(extractor, FlattenExtractor):
            self.log_features_classes = None
        else:
            raise ValueError(f"cannot export features extractor {extractor!r}")
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        self.activations = []
        modules = list(policy.mlp_extractor.policy_net) + [policy.action_net]
        for module in modules:
            if isinstance(module, nn.Linear):
                self.layers.append((module.weight.detach().numpy().T.astype(np.float64),
                                    module.bias.detach().numpy().astype(np.float64)))
                self.activations.append(None)
            elif type(module) in self._ACTIVATIONS:
                self.activations[-1] = self._ACTIVATIONS[type(module)]
            else:
                raise ValueError(f"cannot export policy layer {module!r}")

    def act(self, observation: np.ndarray, action_mask: np.ndarray) -> int:
        x = np.asarray(observation, dtype=np.float32)  # what SB3's predict feeds the network
        if self.log_features_classes is not None:
            x = log_belief_features(x, self.log_features_classes)
        x = x.astype(np.float64)
        for (weight, bias), activation in zip(self.layers, self.activations):
            x = x @ weight + bias
            if activation is not None:
                x = activation(x)
        return int(np.argmax(np.where(action_mask, x, -np.inf)))


class PPOAgent:
    """A trained policy, deterministic (argmax of the masked action distribution)."""

    def __init__(self, model: MaskablePPO, env_options: dict, name: str, training: dict | None = None) -> None:
        self.model = model
        self.env_options = dict(env_options)
        self.name = name
        self.training = training or {}
        """How the policy was trained (variant flags), for reports."""
        self._actor = NumpyActor(model.policy)

    @classmethod
    def load(cls, policy_dir: str | Path) -> "PPOAgent":
        policy_dir = Path(policy_dir)
        config_path, model_path = policy_dir / "config.json", policy_dir / "policy.zip"
        if not config_path.is_file() or not model_path.is_file():
            raise FileNotFoundError(f"no trained policy in {policy_dir} (expected config.json and "
                                    f"policy.zip; run `active-fls train-policy --out {policy_dir}`)")
        config = config_from_json(json.loads(config_path.read_text())["config"])
        training = {"agent": config.agent, "orientation_features": config.orientation_features,
                    "info_reward": config.effective_reward.info > 0,
                    "perturbed_probability": config.perturbed_probability, "timesteps": config.timesteps,
                    "log_belief_features": config.log_belief_features}
        return cls(MaskablePPO.load(model_path, device="cpu"), config.env_options, config.agent, training)

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def act(self, state: DecisionState) -> int:
        return self._actor.act(state.observation, state.action_mask)


class _TrainingMonitor(BaseCallback):
    """Progress bar, training curve rows and atomic checkpoints."""

    def __init__(self, config: TrainConfig, curve: list[dict]) -> None:
        super().__init__()
        self.config = config
        self.curve = curve
        self._bar: tqdm | None = None
        self._next_checkpoint = 0

    def _on_training_start(self) -> None:
        done = self.model.num_timesteps
        self._bar = tqdm(total=self.config.timesteps, initial=done, unit="step", desc=f"PPO {self.config.agent}")
        self._next_checkpoint = (done // self.config.checkpoint_every + 1) * self.config.checkpoint_every

    def _on_step(self) -> bool:
        assert self._bar is not None
        self._bar.update(self.training_env.num_envs)
        if self.num_timesteps >= self._next_checkpoint:
            save_model(self.model, checkpoint_dir(self.config.out_dir) / f"ppo_{self.num_timesteps:09d}.zip")
            write_atomic(self.config.out_dir / "training_curve.json", json.dumps(self.curve).encode())
            self._next_checkpoint += self.config.checkpoint_every
        return True

    def _on_rollout_end(self) -> None:
        episodes = list(self.model.ep_info_buffer)
        if not episodes:
            return
        self.curve.append({
            "timesteps": int(self.num_timesteps),
            "episode_reward_mean": float(np.mean([e["r"] for e in episodes])),
            "episode_length_mean": float(np.mean([e["l"] for e in episodes])),
            "accuracy": float(np.mean([e["correct"] for e in episodes])),
        })

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()


def checkpoint_dir(out_dir: Path) -> Path:
    return Path(out_dir) / "checkpoints"


def latest_checkpoint(out_dir: Path) -> Path | None:
    """The checkpoint with the most env steps in ``out_dir/checkpoints``, if any."""
    found = [(int(m.group(1)), p) for p in checkpoint_dir(out_dir).glob("ppo_*.zip")
             if (m := CHECKPOINT_PATTERN.search(p.name))]
    return max(found)[1] if found else None


def save_model(model: MaskablePPO, path: Path) -> None:
    buffer = io.BytesIO()
    model.save(buffer)
    write_atomic(path, buffer.getvalue())


RESUME_FREE_FIELDS = ("timesteps", "checkpoint_every", "bench_steps", "out_dir", "cnn_dir", "data_dir")
"""Fields that may change between a run and its resumption; any other change is refused."""


def _check_resumable(config: TrainConfig, summary_path: Path) -> None:
    if not summary_path.is_file():
        return  # interrupted before the first summary: the checkpoint is all there is
    before = json.loads(summary_path.read_text())["config"]
    now = config.to_json()
    changed = sorted(k for k in now if k not in RESUME_FREE_FIELDS and before.get(k) != now[k])
    if changed:
        raise ValueError(f"{config.out_dir} holds a policy trained with other settings ({', '.join(changed)}); "
                         "resume with the same settings or choose a new --out")


def train_policy(config: TrainConfig, table: LookTable | None = None) -> Path:
    """Train (or resume) one PPO policy; returns the policy folder.

    ``table`` overrides the look table (tests pass a synthetic one); otherwise the cached table
    of ``config.cnn_dir`` is loaded or built.
    """
    started = time.time()
    torch.set_num_threads(1)
    if table is None:
        from models.look_table_builder import load_or_build_look_table

        table = load_or_build_look_table(config.cnn_dir, data_dir=config.data_dir, progress=True)
    out_dir = Path(config.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary_path = out_dir / "config.json"
    if (out_dir / "policy.zip").is_file() and summary_path.is_file():
        _check_resumable(config, summary_path)
        if json.loads(summary_path.read_text())["timesteps_done"] >= config.timesteps:
            return out_dir  # finished with these settings: nothing to do

    # Seeding: one seed for python/numpy/torch, per-env seeds derived from it.
    set_random_seed(config.seed)
    env_steps_per_s = measure_env_steps_per_s(make_env(table, config), config.bench_steps, config.seed)
    vec_env = DummyVecEnv([lambda: Monitor(make_env(table, config), info_keywords=("correct",))
                           for _ in range(config.n_envs)])
    vec_env.seed(config.seed)

    curve_path = out_dir / "training_curve.json"
    resume_from = latest_checkpoint(out_dir)
    if resume_from is not None:
        _check_resumable(config, out_dir / "config.json")
        model = MaskablePPO.load(resume_from, env=vec_env, device="cpu")
        curve = [row for row in json.loads(curve_path.read_text())
                 if row["timesteps"] <= model.num_timesteps] if curve_path.is_file() else []
    else:
        arch = list(config.net_arch)
        policy_kwargs = {"net_arch": {"pi": arch, "vf": arch}, "activation_fn": nn.Tanh}
        if config.log_belief_features:
            policy_kwargs.update(features_extractor_class=LogBeliefFeatures,
                                 features_extractor_kwargs={"num_classes": table.num_classes})
        model = MaskablePPO(
            "MlpPolicy", vec_env, learning_rate=config.learning_rate, n_steps=config.n_steps,
            batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
            gae_lambda=config.gae_lambda, ent_coef=config.ent_coef, seed=config.seed, device="cpu",
            policy_kwargs=policy_kwargs, verbose=0)
        curve = []
    already = model.num_timesteps
    remaining = max(config.timesteps - already, 0)
    train_start = time.perf_counter()
    if remaining:
        model.learn(remaining, callback=_TrainingMonitor(config, curve), reset_num_timesteps=False)
    train_seconds = time.perf_counter() - train_start
    # The final model is also the latest checkpoint, so a longer run resumes from it (not from
    # an earlier checkpoint that would then overwrite policy.zip).
    save_model(model, checkpoint_dir(out_dir) / f"ppo_{model.num_timesteps:09d}.zip")
    save_model(model, out_dir / "policy.zip")
    write_atomic(curve_path, json.dumps(curve).encode())
    plot_training_curve(curve, out_dir / "training_curve.png", title=f"PPO {config.agent}")
    summary = {
        "run_name": config.run_name(started),
        "config": config.to_json(),
        "env_options": config.env_options,
        "table_key": table.key,
        "resumed_from": None if resume_from is None else resume_from.name,
        "timesteps_done": int(model.num_timesteps),
        "env_steps_per_s": env_steps_per_s,
        "ppo_steps_per_s": (model.num_timesteps - already) / train_seconds if remaining else None,
        "train_seconds": train_seconds,
        "final_accuracy_train": curve[-1]["accuracy"] if curve else None,
    }
    write_atomic(summary_path, json.dumps(summary, indent=2).encode())
    return out_dir

