"""The sim-to-real experiment: does pretraining on rendered sonar help recognise real debris?

Arms, each over ``seeds`` seeds, all scored as single-look accuracy on the real sector-split TEST
frames (even sectors, guard bands dropped; models/splits.py):

- ``real_only`` at k: a fresh CNN trained on k real images per object, drawn from the training
  (odd) sectors of that object's sequences, for k in ``shots`` (``all``: every training frame);
- ``sim_only``: a CNN trained on a domain-randomised synthetic set alone (agents/simdata/synthetic.py);
- ``sim_pretrained`` at k: that sim CNN fine-tuned on the same k real images as ``real_only``.

Every fit runs a fixed number of optimiser steps (no early stopping, so no test or validation
frame steers training) with the augmentation and optimiser of models/train_cnn.py, the same
for every arm. Each arm/seed result is
cached as ``DIR/results/<arm>-<k>-seed<s>.json`` with the config hash, and each sim CNN as
``DIR/models/sim-seed<s>.pt``, so an interrupted run resumes where it stopped.

Active recognition (``DIR/active/``): the seed-0 sim CNN, calibrated on a held-out synthetic
set, becomes a checkpoint ``DIR/active/sim_cnn/cnn.pt``; a ``proposed`` PPO policy is trained on
the look table of that held-out sim set (sim episodes only) and evaluated, beside greedy_eig,
sweep and all_views, on real test episodes, (a) with the sim CNN's beliefs (a system trained
entirely in sim) and (b) with a real CNN's beliefs when one is given (policy transfer alone).

Outputs: ``DIR/sim2real.json`` (``{"arms": {...}, "active": {...}, ...}``),
``DIR/sim2real.png`` (accuracy against k per arm).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from agents.executors import Executor, LocalExecutor
from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import generate
from agents.evaluation.plots import plot_sim2real
from models.paths import cnn_checkpoint
from models.io import write_atomic
from models.calibration import confusion_counts, confusion_probabilities, fit_temperature, softmax
from models.cnn import CNNCheckpoint, load_weights, save_weights
from models.preprocess import preprocess
from models.splits import TEST, TRAIN
from models.train_cnn import FrameSet, fit, load_frames, predict_logits
from models.turntable import Task, TurntableDataset
from models.threads import set_torch_threads
from agents.experiments.sim2real_config import SHOTS, Sim2RealConfig

def _epochs_for(steps: int, images: int, batch_size: int) -> int:
    """Whole epochs closest to `steps` optimiser steps over `images` images (at least one)."""
    return max(1, round(steps / max(1, int(np.ceil(images / batch_size)))))


def k_shot_indices(frames: FrameSet, k: str, rng: np.random.Generator) -> np.ndarray:
    """k training-sector frames per class, uniformly from all of its sequences (``all``: every one)."""
    pool = np.flatnonzero(frames.partition == TRAIN)
    if k == "all":
        return pool
    picks = []
    for label in np.unique(frames.labels[pool]):
        candidates = pool[frames.labels[pool] == label]
        picks.append(rng.choice(candidates, size=min(int(k), candidates.size), replace=False))
    return np.sort(np.concatenate(picks))


class Sim2RealExperiment:
    """Runs (or resumes) the experiment of `config` into `out_dir`."""

    def __init__(self, config: Sim2RealConfig, out_dir: Path, data_dir: Path, sim_root: Path,
                 real_cnn_dir: Path | None = None, progress: bool = True) -> None:
        self.config = config
        self.out_dir = Path(out_dir)
        self.data_dir = Path(data_dir)
        self.sim_root = Path(sim_root)
        self.real_cnn_dir = real_cnn_dir
        self.progress = progress
        self._real: FrameSet | None = None
        self._sim: FrameSet | None = None
        self._test_views: list[np.ndarray] | None = None
        self._class_names: tuple[str, ...] = ()

    # ----- data ------------------------------------------------------------------------------

    def sim_dir(self, synthetic: SyntheticConfig) -> Path:
        return self.sim_root / f"synthetic-{synthetic.config_hash}"

    def _open(self, root: Path) -> TurntableDataset:
        return TurntableDataset.open(root, Task(self.config.cnn.grouping, self.config.cnn.crop))

    def real(self) -> FrameSet:
        if self._real is None:
            dataset = self._open(self.data_dir)
            self._class_names = dataset.class_names
            self._real = load_frames(dataset, "sector", 0)
            test = np.flatnonzero(self._real.partition == TEST)
            self._test_views = [preprocess(self._real.images[i]) for i in test]
        return self._real

    def sim(self, executor: Executor | None = None) -> FrameSet:
        if self._sim is None:
            generate(self.config.synthetic, self.sim_dir(self.config.synthetic), progress=self.progress,
                     executor=executor)
            dataset = self._open(self.sim_dir(self.config.synthetic))
            self.real()
            if dataset.class_names != self._class_names:
                raise ValueError(f"synthetic classes {dataset.class_names} differ from the real {self._class_names}")
            self._sim = load_frames(dataset, "sector", 0)
        return self._sim

    def test_accuracy(self, model) -> float:
        frames = self.real()
        labels = frames.labels[frames.partition == TEST]
        return float((predict_logits(model, self._test_views).argmax(1) == labels).mean())

    # ----- cached fits ------------------------------------------------------------------------

    def _result_path(self, arm: str, k: str | None, seed: int) -> Path:
        return self.out_dir / "results" / f"{arm}-{k or 'sim'}-seed{seed}.json"

    def _cached(self, path: Path) -> dict | None:
        if path.is_file():
            result = json.loads(path.read_text())
            if result.get("config_hash") == self.config.config_hash:
                return result
        return None

    def _store(self, path: Path, result: dict) -> dict:
        result = dict(result, config_hash=self.config.config_hash)
        write_atomic(path, json.dumps(result, indent=2).encode())
        return result

    def sim_model(self, seed: int):
        """The sim CNN of `seed` (trained once, then loaded from DIR/models)."""
        path = self.out_dir / "models" / f"sim-seed{seed}.pt"
        sim = self.sim()
        cfg = self.config
        if path.is_file():
            model, tag = load_weights(path)
            if tag == cfg.config_hash:
                return model
        index = np.arange(len(sim.labels))
        epochs = _epochs_for(cfg.sim_steps, index.size, cfg.cnn.batch_size)
        model = fit(sim, index, None, len(self._class_names), cfg.cnn, seed=1000 + seed, epochs=epochs,
                    desc=f"sim cnn seed {seed}").model
        path.parent.mkdir(parents=True, exist_ok=True)
        save_weights(path, model, cfg.config_hash)
        return model

    def run_arm(self, arm: str, k: str | None, seed: int) -> dict:
        path = self._result_path(arm, k, seed)
        cached = self._cached(path)
        if cached is not None:
            return cached
        cfg = self.config
        started = time.perf_counter()
        if arm == "sim_only":
            model = self.sim_model(seed)
            images = len(self.sim().labels)
        else:
            real = self.real()
            index = k_shot_indices(real, k, np.random.default_rng([seed, SHOTS.index(k)]))
            images = int(index.size)
            if arm == "real_only":
                epochs = _epochs_for(cfg.real_steps, index.size, cfg.cnn.batch_size)
                model = fit(real, index, None, len(self._class_names), cfg.cnn, seed=seed, epochs=epochs,
                            desc=f"real k={k} seed {seed}").model
            else:
                init = self.sim_model(seed).state_dict()
                epochs = _epochs_for(cfg.finetune_steps, index.size, cfg.cnn.batch_size)
                model = fit(real, index, None, len(self._class_names), cfg.cnn, seed=seed, epochs=epochs,
                            desc=f"fine-tune k={k} seed {seed}", init_state_dict=init).model
        return self._store(path, {"arm": arm, "k": k, "seed": seed, "train_images": images,
                                  "test_accuracy": self.test_accuracy(model),
                                  "seconds": round(time.perf_counter() - started, 1)})

    # ----- the active-recognition part ---------------------------------------------------------

    def sim_cnn_checkpoint(self) -> Path:
        """The seed-0 sim CNN as a look-table checkpoint, calibrated on the held-out sim set."""
        cnn_dir = self.out_dir / "active" / "sim_cnn"
        checkpoint = cnn_checkpoint(cnn_dir)
        heldout_dir = generate(self.config.heldout_synthetic, self.sim_dir(self.config.heldout_synthetic),
                               progress=self.progress)
        if checkpoint.is_file():
            if CNNCheckpoint.load(checkpoint).experiment_hash == self.config.config_hash:
                return cnn_dir
        model = self.sim_model(0)
        train = self.sim()
        heldout = load_frames(self._open(heldout_dir), "sector", 0)
        logits = predict_logits(model, [preprocess(image) for image in heldout.images])
        temperature = fit_temperature(logits, heldout.labels)
        classes = len(self._class_names)
        counts = confusion_counts(heldout.labels, softmax(logits, temperature).argmax(1), classes)
        CNNCheckpoint(
            cnn_config=dataclasses.asdict(model.config), state_dict=model.state_dict(),
            class_names=tuple(self._class_names),
            class_prior=np.bincount(train.labels, minlength=classes) / len(train.labels),
            temperature=temperature, heldout_confusion=confusion_probabilities(counts),
            data_manifest_hash=self._open(self.sim_dir(self.config.synthetic)).manifest_hash(),
            train_config=dataclasses.asdict(self.config.cnn), experiment_hash=self.config.config_hash,
        ).save(checkpoint)
        return cnn_dir

    def active(self) -> dict:
        """Train a PPO policy on sim episodes; evaluate it and baselines on real test episodes."""
        from agents.evaluation.evaluate import EvaluateConfig, evaluate
        from agents.training.config import TrainConfig
        from agents.training.ppo import train_policy
        from models.look_table_builder import load_or_build_look_table

        cfg = self.config
        active_dir = self.out_dir / "active"
        cnn_dir = self.sim_cnn_checkpoint()
        heldout_dir = self.sim_dir(cfg.heldout_synthetic)
        sim_table = load_or_build_look_table(cnn_dir, heldout_dir, cfg.perturbed_draws, self.progress, other_data=True)
        policy_dir = active_dir / "policy_sim"
        train_policy(TrainConfig(agent="proposed", out_dir=policy_dir, cnn_dir=cnn_dir, data_dir=heldout_dir,
                                 timesteps=cfg.policy_timesteps, seed=0, n_envs=4, n_steps=64, batch_size=64,
                                 checkpoint_every=max(cfg.policy_timesteps // 2, 1), bench_steps=200),
                     table=sim_table)
        agents = ("proposed", "greedy_eig", "sweep", "all_views")
        tables = {
            "sim_episodes": sim_table,
            "real_episodes_sim_cnn": load_or_build_look_table(cnn_dir, self.data_dir, cfg.perturbed_draws,
                                                              self.progress, other_data=True),
        }
        if self.real_cnn_dir is not None and cnn_checkpoint(self.real_cnn_dir).is_file():
            tables["real_episodes_real_cnn"] = load_or_build_look_table(
                Path(self.real_cnn_dir), self.data_dir, cfg.perturbed_draws, self.progress)
        results = {}
        for name, table in tables.items():
            report = evaluate(EvaluateConfig(
                agents=agents, out_dir=active_dir / name, episodes=cfg.policy_episodes, seed=0,
                cnn_dir=cnn_dir, policy_dirs=(("proposed", policy_dir),), conditions=("clean",),
                live_timing_episodes=0, warmup_episodes=0, source="sim" if name == "sim_episodes" else "real"),
                table=table)
            results[name] = {agent: {key: m[key] for key in ("final_accuracy", "accuracy_by_observations",
                                                              "mean_observations", "steps_to_90")}
                             for agent, m in report["conditions"]["clean"]["agents"].items()}
        return {"policy_dir": str(policy_dir), "policy_timesteps": cfg.policy_timesteps,
                "episodes": cfg.policy_episodes, "condition": "clean", "results": results}

    # ----- everything ---------------------------------------------------------------------------

    def run(self, executor: Executor | None = None) -> dict:
        """Every arm, k and seed as one task (:func:`_arm_task`) on ``executor`` (default: this
        process): the sim CNNs first (sim_pretrained starts from them), then the rest. The
        experiment, with its real and synthetic frames loaded here, is the tasks' shared input
        (through Ray's object store once); each fit is seeded by its arm, k and seed alone."""
        cfg = self.config
        set_torch_threads(cfg.cnn.threads)
        executor = executor or LocalExecutor()
        self.real()
        self.sim(executor)
        sim_jobs = [("sim_only", None, s) for s in range(cfg.seeds)]
        jobs = [(arm, k, s) for s in range(cfg.seeds) for k in cfg.shots for arm in ("real_only", "sim_pretrained")]
        results = []
        for batch, desc in ((sim_jobs, "sim2real sim CNNs"), (jobs, "sim2real arms")):
            results += executor.map(_arm_task, batch, shared=self, desc=desc, unit="fit", progress=self.progress)
        self.real()
        summary: dict = {"arms": {"real_only": {}, "sim_pretrained": {}}}
        for arm in ("real_only", "sim_pretrained"):
            for k in cfg.shots:
                summary["arms"][arm][k] = _mean_std([r["test_accuracy"] for r in results if r["arm"] == arm and r["k"] == k])
        summary["arms"]["sim_only"] = _mean_std([r["test_accuracy"] for r in results if r["arm"] == "sim_only"])
        summary["chance"] = 1.0 / len(self._class_names)
        summary["per_seed"] = results
        summary["active"] = self.active() if cfg.policy_timesteps > 0 else None
        summary["config"] = cfg.to_json()
        summary["config_hash"] = cfg.config_hash
        summary["test_frames"] = int((self.real().partition == TEST).sum())
        write_atomic(self.out_dir / "sim2real.json", json.dumps(summary, indent=2).encode())
        plot_sim2real(summary, self.out_dir / "sim2real.png")
        return summary


def _arm_task(experiment: Sim2RealExperiment, job: tuple[str, str | None, int]) -> dict:
    """The task of one arm, k and seed (executor seam): its cached or freshly fitted result."""
    set_torch_threads(experiment.config.cnn.threads)
    return experiment.run_arm(*job)


def _mean_std(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)), "std": float(np.std(values)), "seeds": len(values)}
