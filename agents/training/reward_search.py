"""Choosing the PPO reward weights on the validation partition (training sectors, out-of-fold looks).

`search_rewards` trains the ``proposed`` policy once per candidate `RewardWeights` (same seed,
budget and training mix as the demo), plays every candidate and the confidence-stop baselines on
the same training-sector episodes (``evaluate --partition train``: out-of-fold posteriors, the
beliefs PPO trained on), and chooses, among the candidates whose accuracy in every condition is
within `ACCURACY_MARGIN` of ``all_views`` (the accuracy the looks can give at all), the one with
the largest **mean over conditions of D**, its accuracy minus the baselines' accuracy-vs-looks
curve at its own mean looks (the report's frontier statement). D rewards an agent for being more
accurate than a stop rule that looks as often, which is what a viewpoint policy is for; but D
alone grows with the look cost, because the curve is steepest at few looks, and would pick a
policy that stops early, well below the accuracy the looks allow. The margin fixes the operating
point near the ceiling, where the issue's targets lie; raw accuracy alone would pick the
candidate that looks most. Test sectors are never read.

Outputs under ``out``: ``candidates/NAME/`` (one policy each; a rerun resumes them), ``validation/``
(the training-partition report) and ``reward_search.json`` (every candidate's D, accuracy and looks
per condition, and the chosen weights), written atomically.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np

from agents.env import RewardWeights
from agents.executors import Executor
from agents.training.config import TrainConfig, mixed_training_config, seed_name
from models.look_table import LookTable
from models.io import ensure_writable_dir, exclusive_lock, write_atomic
from models.paths import resolve_data_dir
from models.protocol import CONDITIONS

LOOK_COSTS = (0.003, 0.01, 0.03, 0.05, 0.1)
"""lambda_2 values searched (cost of one more look)."""
WRONG_REWARDS = (-1.0, -3.0)
"""R_class of a wrong declaration searched (a larger penalty asks for more certainty)."""
ACCURACY_MARGIN = 0.005
"""A candidate is eligible when its accuracy (mean over seeds) is at least ``all_views``' minus
this, in every condition."""
SEEDS = (0, 1, 2)
"""Training seeds per candidate: one PPO seed's D can differ from another's by a point or more."""
STOP_CONFIDENCES = (0.7, 0.8, 0.9, 0.95, 0.99, 0.995, 0.999)
"""Confidence stops of the baselines whose curve D is measured against (the demo's and 0.995)."""
BASELINES = ("greedy_eig", "random", "sweep", "all_views")
RESULT_NAME = "reward_search.json"


def candidate_name(weights: RewardWeights) -> str:
    return f"look{weights.look:g}_wrong{weights.wrong:g}"


def reward_grid(look_costs=LOOK_COSTS, wrong_rewards=WRONG_REWARDS,
                base: RewardWeights = RewardWeights()) -> tuple[RewardWeights, ...]:
    """Every (look cost, wrong reward) pair, the other weights those of ``base``."""
    return tuple(dataclasses.replace(base, look=look, wrong=wrong)
                 for look, wrong in itertools.product(look_costs, wrong_rewards))


def choose(scores: dict[str, dict[str, float]], shortfall: dict[str, dict[str, float]],
           margin: float = ACCURACY_MARGIN) -> str:
    """The eligible candidate with the largest mean D over its conditions (ties: the first listed).
    ``scores`` maps candidate -> condition -> D and ``shortfall`` candidate -> condition -> accuracy
    below ``all_views`` (both already averaged over seeds); a candidate is eligible when no
    shortfall exceeds ``margin``. With none eligible: the one whose worst shortfall is smallest."""
    if not scores:
        raise ValueError("no candidate was scored")
    eligible = [name for name in scores if max(shortfall[name].values()) <= margin]
    if not eligible:
        return min(scores, key=lambda name: max(shortfall[name].values()))
    return max(eligible, key=lambda name: sum(scores[name].values()) / len(scores[name]))


def training_template(cnn_dir: Path, data_dir: Path | None = None, timesteps: int = 200_000) -> TrainConfig:
    """The demo's ``proposed`` training job; candidates change its reward and seed."""
    return mixed_training_config(agent="proposed", cnn_dir=cnn_dir, data_dir=data_dir, timesteps=timesteps)


def search_rewards(out: Path, template: TrainConfig, candidates: tuple[RewardWeights, ...] | None = None,
                   seeds: tuple[int, ...] = SEEDS, episodes: int = 1000, conditions: tuple[str, ...] = tuple(CONDITIONS),
                   table: LookTable | None = None, executor: Executor | None = None) -> dict:
    """Train ``template`` once per candidate reward and seed, validate and choose (module
    docstring; a candidate's D is its mean over seeds); returns the written result. ``table``
    overrides the look table of ``template.cnn_dir``; the episodes are drawn with the first seed."""
    from agents.evaluation.config import EvaluateConfig
    from agents.evaluation.evaluate import evaluate
    from agents.training.fusion import load_or_fit_fusion
    from agents.training.ppo import train_policies

    candidates = reward_grid() if candidates is None else tuple(candidates)
    names = [candidate_name(w) for w in candidates]
    if len(set(names)) != len(names):
        raise ValueError(f"reward candidates must differ in look cost or wrong reward, got {names}")
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one, got {seeds}")
    out = ensure_writable_dir(out, "the reward search")
    with exclusive_lock(out / f"{RESULT_NAME}.lock"):
        fusion_cache = None
        if table is None:
            from models.look_table_builder import load_or_build_look_table

            template = dataclasses.replace(template, data_dir=resolve_data_dir(template.data_dir))
            table = load_or_build_look_table(template.cnn_dir, data_dir=template.data_dir, progress=True)
            fusion_cache = template.cnn_dir
        fusion, _ = load_or_fit_fusion(table, fusion_cache)
        jobs = {(name, seed): dataclasses.replace(template, out_dir=out / "candidates" / seed_name(name, seed, seeds[0]),
                                                  reward=weights, seed=seed)
                for name, weights in zip(names, candidates) for seed in seeds}
        train_policies(list(jobs.values()), table=table, executor=executor, fusion=fusion)
        policies = {(name, seed): seed_name(name, seed, seeds[0]) for name, seed in jobs}
        report = evaluate(EvaluateConfig(
            agents=BASELINES, out_dir=out / "validation", episodes=episodes, seed=seeds[0], cnn_dir=template.cnn_dir,
            data_dir=template.data_dir, policy_dirs=tuple((policies[key], c.out_dir) for key, c in jobs.items()),
            conditions=conditions, stop_confidences=STOP_CONFIDENCES, live_timing_episodes=0,
            partition="train", trajectory_agent=names[0]), table=table, fusion=fusion, executor=executor)

        def per_seed(condition: str, name: str, read) -> list[float]:
            return [read(condition, policies[name, seed]) for seed in seeds]

        def d(condition, policy):
            return report["frontier"][condition][policy]["accuracy_minus_curve"]

        def metric(key):
            return lambda condition, policy: report["conditions"][condition]["agents"][policy][key]

        rows = {name: {"weights": dataclasses.asdict(weights), "conditions": {
            condition: {"accuracy_minus_curve": per_seed(condition, name, d),
                        "final_accuracy": per_seed(condition, name, metric("final_accuracy")),
                        "mean_observations": per_seed(condition, name, metric("mean_observations"))}
            for condition in conditions}} for name, weights in zip(names, candidates)}
        scores = {name: {c: float(np.mean(v["accuracy_minus_curve"])) for c, v in row["conditions"].items()}
                  for name, row in rows.items()}
        ceiling = {c: report["conditions"][c]["agents"]["all_views"]["final_accuracy"] for c in conditions}
        shortfall = {name: {c: ceiling[c] - float(np.mean(v["final_accuracy"])) for c, v in row["conditions"].items()}
                     for name, row in rows.items()}
        chosen = choose(scores, shortfall)
        result = {
            "rule": f"among candidates whose accuracy is at most {ACCURACY_MARGIN} below all_views' in every "
                    "condition, the largest mean over conditions and seeds of D (accuracy minus the baselines' "
                    "curve at the candidate's mean looks), on training-sector episodes with out-of-fold posteriors",
            "all_views_accuracy": ceiling, "accuracy_margin": ACCURACY_MARGIN,
            "eligible": [n for n in rows if max(shortfall[n].values()) <= ACCURACY_MARGIN],
            "partition": "train", "episodes_per_condition": episodes, "timesteps": template.timesteps,
            "seeds": list(seeds), "cnn_dir": str(template.cnn_dir), "table_key": table.key,
            "candidates": rows, "mean_accuracy_minus_curve": {n: float(np.mean(list(s.values()))) for n, s in scores.items()},
            "chosen": chosen, "chosen_weights": rows[chosen]["weights"],
        }
        write_atomic(out / RESULT_NAME, (json.dumps(result, indent=2) + "\n").encode())
    return result
