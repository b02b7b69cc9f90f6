"""PPO training of the viewpoint policies (``train_policy``), resumable and seeded.

Training runs on the train partition of the look table, whose posteriors are out-of-fold
(cross-fitted), so belief dynamics match those at test time. Ablations of ``proposed`` switch
off the orientation features or the information reward (:class:`TrainConfig`).

A policy folder holds ``config.json`` (the :class:`TrainConfig`, run name, env options,
measured speeds), ``policy.zip`` (the final MaskablePPO), ``checkpoints/`` (resumed from the
latest), ``training_curve.json`` and ``training_curve.png``.
"""

from __future__ import annotations

import io
import json
import re
import time
from pathlib import Path

import numpy as np
from sb3_contrib import MaskablePPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from tqdm.auto import tqdm

from agents.env import ActiveFLSEnv
from agents.executors import Executor, LocalExecutor
from agents.evaluation.plots import plot_training_curve
from agents.policies.ppo import LogBeliefFeatures
from agents.training.config import TrainConfig
from models.io import ensure_writable_dir, write_atomic
from models.look_table import LookTable
from models.fusion import FusionModel
from models.paths import POLICY_CONFIG_NAME, POLICY_MODEL_NAME
from models.protocol import STOP_ACTION
from models.threads import set_torch_threads

CHECKPOINT_PATTERN = re.compile(r"ppo_(\d+)\.zip$")


def make_env(table: LookTable, config: TrainConfig, partition: str = "train",
             perturbed_probability: float | None = None, fusion: FusionModel | None = None) -> ActiveFLSEnv:
    """The env a policy was (or is being) trained on, on ``partition``."""
    return ActiveFLSEnv(
        table, partition=partition,
        perturbed_probability=config.perturbed_probability if perturbed_probability is None else perturbed_probability,
        arc_probability=config.arc_probability, fusion=fusion,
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


class _TrainingMonitor(BaseCallback):
    """Progress bar, training curve rows and atomic checkpoints."""

    def __init__(self, config: TrainConfig, curve: list[dict], progress: bool = True) -> None:
        super().__init__()
        self.config = config
        self.progress = progress
        self.curve = curve
        self._bar: tqdm | None = None
        self._next_checkpoint = 0

    def _on_training_start(self) -> None:
        done = self.model.num_timesteps
        self._bar = tqdm(total=self.config.timesteps, initial=done, unit="step", desc=f"PPO {self.config.agent}",
                         disable=not self.progress)
        self._next_checkpoint = (done // self.config.checkpoint_every + 1) * self.config.checkpoint_every

    def _on_step(self) -> bool:
        if self._bar is not None:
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


def changed_settings(config: TrainConfig) -> list[str]:
    """Settings of ``config`` that differ from those recorded in its policy folder (written before
    the first step, so an interrupted run has them too); empty when there is nothing to compare."""
    summary_path = Path(config.out_dir) / POLICY_CONFIG_NAME
    if not summary_path.is_file():
        return []
    before = json.loads(summary_path.read_text())["config"]
    now = config.to_json()
    return sorted(k for k in now if k not in RESUME_FREE_FIELDS and before.get(k) != now[k])


def _check_resumable(config: TrainConfig) -> None:
    """Refuse to continue a policy folder whose recorded settings differ."""
    changed = changed_settings(config)
    if changed:
        raise ValueError(f"{config.out_dir} holds a policy trained with other settings ({', '.join(changed)}); "
                         "resume with the same settings or choose a new --out")


def _new_model(config: TrainConfig, vec_env: DummyVecEnv, num_classes: int) -> MaskablePPO:
    arch = list(config.net_arch)
    policy_kwargs = {"net_arch": {"pi": arch, "vf": arch}, "activation_fn": nn.Tanh}
    if config.log_belief_features:
        policy_kwargs.update(features_extractor_class=LogBeliefFeatures,
                             features_extractor_kwargs={"num_classes": num_classes})
    return MaskablePPO(
        "MlpPolicy", vec_env, learning_rate=config.learning_rate, n_steps=config.n_steps,
        batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
        gae_lambda=config.gae_lambda, ent_coef=config.ent_coef, seed=config.seed, device="cpu",
        policy_kwargs=policy_kwargs, verbose=0)


def _load_or_create(config: TrainConfig, vec_env: DummyVecEnv, table: LookTable,
                    resume_from: Path | None) -> tuple[MaskablePPO, list[dict]]:
    """The model to train (the latest checkpoint, or a new one) and its training curve so far."""
    curve_path = Path(config.out_dir) / "training_curve.json"
    if resume_from is None:
        return _new_model(config, vec_env, table.num_classes), []
    model = MaskablePPO.load(resume_from, env=vec_env, device="cpu")
    curve = [row for row in json.loads(curve_path.read_text())
             if row["timesteps"] <= model.num_timesteps] if curve_path.is_file() else []
    return model, curve


def train_policy(config: TrainConfig, table: LookTable | None = None, fusion: FusionModel | None = None,
                 progress: bool = True) -> Path:
    """Train (or resume) one PPO policy; returns the policy folder.

    ``table`` overrides the look table (tests pass a synthetic one); otherwise the cached table
    of ``config.cnn_dir`` is loaded or built. ``fusion`` is the multi-look fusion model of the
    env (None: the table's fitted one, agents/training/fusion.py, cached in ``cnn_dir`` when the
    table came from there).
    """
    from agents.training.fusion import load_or_fit_fusion

    started = time.time()
    set_torch_threads(1)
    out_dir = ensure_writable_dir(config.out_dir, "the policy")
    summary_path = out_dir / POLICY_CONFIG_NAME
    _check_resumable(config)
    fusion_cache = None
    if table is None:
        from models.look_table_builder import load_or_build_look_table

        table = load_or_build_look_table(config.cnn_dir, data_dir=config.data_dir, progress=True)
        fusion_cache = config.cnn_dir
    if fusion is None:
        fusion, _ = load_or_fit_fusion(table, fusion_cache)
    if summary_path.is_file():  # written before the first step, so interrupted runs are checked too
        summary = json.loads(summary_path.read_text())
        if (summary.get("table_key"), summary.get("fusion")) != (table.key, fusion.to_json()):
            raise ValueError(f"{out_dir} holds a policy trained on other beliefs (look table "
                             f"{summary.get('table_key')}, fusion {summary.get('fusion')}); choose a new --out")
        if (out_dir / POLICY_MODEL_NAME).is_file() and summary["timesteps_done"] >= config.timesteps:
            return out_dir  # finished with these settings: nothing to do

    # Seeding: one seed for python/numpy/torch, per-env seeds derived from it.
    set_random_seed(config.seed)
    env_steps_per_s = measure_env_steps_per_s(make_env(table, config, fusion=fusion), config.bench_steps, config.seed)
    vec_env = DummyVecEnv([lambda: Monitor(make_env(table, config, fusion=fusion), info_keywords=("correct",))
                           for _ in range(config.n_envs)])
    vec_env.seed(config.seed)
    resume_from = latest_checkpoint(out_dir)
    model, curve = _load_or_create(config, vec_env, table, resume_from)
    summary = {"run_name": config.run_name(started), "config": config.to_json(), "env_options": config.env_options,
               "table_key": table.key, "fusion": fusion.to_json(),
               "resumed_from": None if resume_from is None else resume_from.name,
               "timesteps_done": int(model.num_timesteps), "env_steps_per_s": env_steps_per_s}
    write_atomic(summary_path, json.dumps(summary, indent=2).encode())  # the settings, before the first step
    already = model.num_timesteps
    remaining = max(config.timesteps - already, 0)
    train_start = time.perf_counter()
    if remaining:
        # Progress and curves come from _TrainingMonitor; SB3's default logger would leave an
        # empty SB3-<date> folder in the temp dir on every call.
        model.set_logger(Logger(folder=None, output_formats=[]))
        model.learn(remaining, callback=_TrainingMonitor(config, curve, progress), reset_num_timesteps=False)
    train_seconds = time.perf_counter() - train_start
    # The final model is also the latest checkpoint, so a longer run resumes from it (not from
    # an earlier checkpoint that would then overwrite policy.zip).
    save_model(model, checkpoint_dir(out_dir) / f"ppo_{model.num_timesteps:09d}.zip")
    save_model(model, out_dir / POLICY_MODEL_NAME)
    write_atomic(out_dir / "training_curve.json", json.dumps(curve).encode())
    plot_training_curve(curve, out_dir / "training_curve.png", title=f"PPO {config.agent}")
    summary.update(timesteps_done=int(model.num_timesteps), train_seconds=train_seconds,
                   ppo_steps_per_s=(model.num_timesteps - already) / train_seconds if remaining else None,
                   final_accuracy_train=curve[-1]["accuracy"] if curve else None)
    write_atomic(summary_path, json.dumps(summary, indent=2).encode())
    return out_dir



def _train_task(shared: tuple[LookTable, FusionModel | None], config: TrainConfig) -> str:
    """The task of one policy (executor seam): train or resume ``config``; its policy folder."""
    table, fusion = shared
    return str(train_policy(config, table=table, fusion=fusion, progress=False))


def train_policies(configs: list[TrainConfig], table: LookTable | None = None,
                   executor: Executor | None = None, fusion: FusionModel | None = None) -> list[Path]:
    """Train (or resume) several policies, one task each (e.g. one per seed), on ``executor``
    (default: this process, one after another); the look table (and ``fusion``, the env's fusion
    model; None: each task fits the table's) is loaded once here and goes through Ray's object
    store once. Each config carries its own seed and folder."""
    if not configs:
        return []
    if table is None:
        from models.look_table_builder import load_or_build_look_table

        table = load_or_build_look_table(configs[0].cnn_dir, data_dir=configs[0].data_dir, progress=True)
    done = (executor or LocalExecutor()).map(_train_task, list(configs), shared=(table, fusion), desc="PPO policies",
                                             unit="policy")
    return [Path(folder) for folder in done]
