"""``active-fls demo``: the main job end to end on the real data.

Trains the CNN observation model (sector split, cross-fitted), builds its look table, trains the
PPO policies (proposed, model-free and the two ablations), evaluates every agent on the same
test episodes, clean and perturbed, and prints the paper's Tables 1 and 2. Each stage reuses
what an earlier run of the same preset left behind, so an interrupted demo resumes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from agents.commands.common import SEED, add_data_dir, add_executor, make_executor
from agents.evaluation.config import EvaluateConfig
from agents.training.config import mixed_training_config, seed_name
from models.cnn_train_config import CNNTrainConfig
from models.paths import CNN_REPORT_NAME, DEMO_DIR, RUNS_DIR, cnn_checkpoint, resolve_data_dir
from models.turntable import Task, TurntableDataset



@dataclass(frozen=True)
class Preset:
    """Budgets of one demo run."""

    cnn_max_epochs: int
    """Epoch budget of each CNN fit (early stopping on the cross-fit folds)."""
    ppo_timesteps: int
    """Env steps per PPO policy."""
    episodes: int
    """Test episodes per condition."""
    policy_seeds: int = 1
    """Training seeds per PPO policy (seed, seed + 1, ...): every seed is evaluated, and the report
    gives the mean and spread across seeds; the first keeps the policy's plain name."""
    pomcp_budgets: tuple[str, ...] = ("50", "200", "800")
    """POMCP rows: simulations per decision (or "NNms")."""
    stop_confidences: tuple[float, ...] = (0.7, 0.8, 0.9, 0.95, 0.99, 0.999)
    """Extra rows of the confidence-stop baselines (``sweep@0.99`` ...): the PPO policies choose
    when to stop, so they are compared with each baseline's accuracy/looks curve, not one point."""


PRESETS = {
    # 200k env steps: ~60 s per policy on a free core (TrainConfig defaults, log-belief features)
    "quick": Preset(cnn_max_epochs=40, ppo_timesteps=200_000, episodes=2000),
    "paper": Preset(cnn_max_epochs=60, ppo_timesteps=1_000_000, episodes=5000, policy_seeds=3),
}

# name -> (agent, orientation features, information reward)
POLICIES = {
    "proposed": ("proposed", True, True),
    "model_free": ("model_free", False, False),
    "proposed_no_orientation": ("proposed", False, True),
    "proposed_no_info": ("proposed", True, False),
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demo", help="train CNN and policies, evaluate all agents, print Tables 1 and 2",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="quick", help="training and evaluation budgets")
    parser.add_argument("--out", type=Path, default=None, help="run folder (None: runs/demo, or runs/PRESET)")
    parser.add_argument("--seed", type=SEED, default=0, help="seeds the CNN, the policies and the episodes")
    add_data_dir(parser)
    add_executor(parser)
    parser.set_defaults(func=run)


def _cnn_is_current(cnn_dir: Path, config: CNNTrainConfig, data_dir: Path) -> bool:
    """A finished CNN run with this config on this data (same manifest hash)."""
    report_path = cnn_dir / CNN_REPORT_NAME
    if not cnn_checkpoint(cnn_dir).is_file() or not report_path.is_file():
        return False
    report = json.loads(report_path.read_text())
    manifest = TurntableDataset.open(data_dir, Task(config.grouping, config.crop)).manifest_hash()
    return report["config"] == asdict(config) and report["data_manifest_hash"] == manifest


def _stage(title: str) -> float:
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def run(args: argparse.Namespace) -> int:
    from agents.evaluation.evaluate import evaluate
    from agents.training.fusion import load_or_fit_fusion
    from agents.training.ppo import changed_settings, train_policies
    from models.look_table import confidence_summary
    from models.look_table_builder import load_or_build_look_table
    from models.train_cnn import train_cnn

    preset = PRESETS[args.preset]
    out = args.out or (DEMO_DIR if args.preset == "quick" else RUNS_DIR / args.preset)
    data_dir = resolve_data_dir(args.data_dir)
    cnn_dir = out / "cnn"
    started = time.perf_counter()

    t = _stage("1/4 CNN observation model (sector split, cross-fitted, calibrated)")
    cnn_config = CNNTrainConfig(max_epochs=preset.cnn_max_epochs, seed=args.seed)
    if _cnn_is_current(cnn_dir, cnn_config, data_dir):
        print(f"reusing {cnn_checkpoint(cnn_dir)}")
        report = json.loads((cnn_dir / CNN_REPORT_NAME).read_text())
    else:
        report = train_cnn(cnn_config, data_dir, cnn_dir)
    print(f"single look, test sectors: clean {report['test_accuracy']:.3f}, perturbed "
          f"{report['test_accuracy_perturbed']:.3f}, re-cropped {report['test_accuracy_recropped']:.3f}; "
          f"ECE {report['ece_before']:.3f} -> {report['ece_after']:.3f} (T = {report['temperature']:.2f}) "
          f"[{time.perf_counter() - t:.0f} s]")

    t = _stage("2/4 look table (CNN outputs of every frame, clean and perturbed draws)")
    table = load_or_build_look_table(cnn_dir, data_dir)
    print(f"{sum(len(s.azimuth_deg) for s in table.sequences)} frames, key {table.key} [{time.perf_counter() - t:.0f} s]")
    summary = confidence_summary(table)
    print("single look, mean top probability (accuracy): " + "; ".join(
        f"{part} {kind} {v['mean_top_probability']:.3f} ({v['accuracy']:.3f})"
        for part, kinds in summary.items() for kind, v in kinds.items()))
    fusion, record = load_or_fit_fusion(table, cnn_dir)
    print(f"fusion (chosen on training-sector episodes by held-out NLL): {record['chosen']}, exponents "
          + ", ".join(f"{a:.2f}" for a in fusion.exponents) + "; held-out NLL "
          + ", ".join(f"{k} {v['heldout_nll_mean']:.4f}" for k, v in record["candidates"].items()))

    t = _stage(f"3/4 PPO policies ({preset.ppo_timesteps} env steps each, {preset.policy_seeds} seed(s))")
    jobs = {}
    for k in range(preset.policy_seeds):
        for base, (agent, orientation, info) in POLICIES.items():
            name = seed_name(base, args.seed + k, args.seed)
            jobs[name] = mixed_training_config(
                agent=agent, out_dir=out / "ppo" / name, cnn_dir=cnn_dir, data_dir=data_dir,
                timesteps=preset.ppo_timesteps, seed=args.seed + k, orientation_features=orientation, info_reward=info)
    for name, config in jobs.items():
        changed = changed_settings(config)
        if changed:  # the demo owns its folders: a policy from other settings is retrained, not resumed
            print(f"{name}: settings changed since {config.out_dir} was trained ({', '.join(changed)}); retraining")
            shutil.rmtree(config.out_dir)
    with make_executor(args) as executor:
        policy_dirs = list(zip(jobs, train_policies(list(jobs.values()), table=table, executor=executor,
                                                             fusion=fusion)))
        for name, policy_dir in policy_dirs:
            print(f"{name}: {policy_dir}")
        print(f"[{time.perf_counter() - t:.0f} s]")

        t = _stage(f"4/4 evaluation ({preset.episodes} test episodes per condition, every agent on the same ones)")
        evaluate(EvaluateConfig(out_dir=out, episodes=preset.episodes, seed=args.seed, cnn_dir=cnn_dir,
                                data_dir=data_dir, policy_dirs=tuple(policy_dirs), pomcp_budgets=preset.pomcp_budgets,
                                stop_confidences=preset.stop_confidences),
                 table=table, fusion=fusion, executor=executor)

    print(f"[{time.perf_counter() - t:.0f} s]\n")
    print((out / "report.md").read_text())
    print(f"outputs in {out}: report.json, report.md, accuracy_vs_looks.png, accuracy_vs_looks_pareto.png, "
          f"trajectories.png, timing.png; "
          f"CNN report {cnn_dir / CNN_REPORT_NAME}; policies under {out / 'ppo'}")
    print(f"demo finished in {(time.perf_counter() - started) / 60:.1f} min")
    return 0
