"""``active-fls choose-reward``: choose the PPO reward weights on training-sector episodes
(one ``proposed`` policy per candidate, scored against the baselines' accuracy-vs-looks curve)."""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.commands.common import (COUNT, SEED, add_cnn_dir, add_data_dir, add_executor, comma_list,
                                    make_executor, number)
from agents.training.reward_search import LOOK_COSTS, RESULT_NAME, SEEDS, WRONG_REWARDS
from models.protocol import CONDITIONS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("choose-reward", help="choose the PPO reward weights on training-sector episodes",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="search folder (reruns resume the candidates)")
    add_cnn_dir(parser)
    add_data_dir(parser)
    parser.add_argument("--look-costs", type=comma_list(number(float, 0.0)), default=LOOK_COSTS,
                        help="comma-separated lambda_2 values (cost of one more look)")
    parser.add_argument("--wrong-penalties", type=comma_list(number(float, 0.0)),
                        default=tuple(-r for r in WRONG_REWARDS),
                        help="comma-separated penalties of a wrong declaration (its reward is minus the penalty)")
    parser.add_argument("--timesteps", type=COUNT, default=200_000, help="PPO env steps per candidate")
    parser.add_argument("--episodes", type=COUNT, default=1000, help="training-sector episodes per condition")
    parser.add_argument("--conditions", type=comma_list(str), default=tuple(CONDITIONS),
                        help=f"subset of {','.join(CONDITIONS)}")
    parser.add_argument("--seeds", type=comma_list(SEED), default=SEEDS,
                        help="comma-separated training seeds per candidate (the first also draws the episodes)")
    add_executor(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from agents.training.reward_search import reward_grid, search_rewards, training_template

    if not args.look_costs or not args.wrong_penalties:
        raise ValueError("--look-costs and --wrong-penalties need at least one value each")
    unknown = set(args.conditions) - set(CONDITIONS)
    if unknown or not args.conditions:
        raise ValueError(f"--conditions: unknown {sorted(unknown)}; choose from {','.join(CONDITIONS)}")
    candidates = reward_grid(args.look_costs, tuple(-p for p in args.wrong_penalties))
    with make_executor(args) as executor:
        result = search_rewards(args.out, training_template(args.cnn, args.data_dir, args.timesteps),
                                candidates, seeds=args.seeds, episodes=args.episodes, conditions=tuple(args.conditions),
                                executor=executor)
    print("| candidate | " + " | ".join(f"{c} D (accuracy, looks), mean over seeds" for c in args.conditions)
          + " | mean D |")
    print("| --- | " + " | ".join("---" for _ in args.conditions) + " | --- |")
    for name, row in result["candidates"].items():
        cells = [f"{np.mean(v['accuracy_minus_curve']):+.3f} ({np.mean(v['final_accuracy']):.3f}, "
                 f"{np.mean(v['mean_observations']):.2f})" for v in row["conditions"].values()]
        print(f"| {name} | " + " | ".join(cells) + f" | {result['mean_accuracy_minus_curve'][name]:+.3f} |")
    print(f"chosen: {result['chosen']} ({result['chosen_weights']}); {Path(args.out) / RESULT_NAME}")
    return 0
