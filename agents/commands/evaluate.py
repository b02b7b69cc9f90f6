"""``active-fls evaluate``: every agent on the same test episodes, clean and perturbed; report."""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.commands.common import (COUNT, SEED, add_cnn_dir, add_data_dir, add_executor, add_source, comma_list,
                                    make_executor, number, source_table)
from agents.evaluation.config import EvaluateConfig
from models.cnn import DEPLOY_MODES
from models.protocol import CONDITIONS

STOP_CONFIDENCE = number(float, 0.0, 1.0, low_open=True)


def _policy(value: str) -> tuple[str, Path]:
    name, sep, folder = value.partition("=")
    if not sep or not name or not folder:
        raise argparse.ArgumentTypeError(f"expected NAME=DIR, got {value!r}")
    return name, Path(folder)


def register(subparsers: argparse._SubParsersAction) -> None:
    d = EvaluateConfig()
    parser = subparsers.add_parser("evaluate", help="compare viewpoint agents on the test sectors",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default=",".join(d.agents), help="comma-separated agent names")
    parser.add_argument("--episodes", type=COUNT, default=d.episodes, help="test episodes per condition")
    parser.add_argument("--out", type=Path, required=True, help="report folder (report.json, report.md, plots)")
    add_cnn_dir(parser)
    add_data_dir(parser)
    add_source(parser)
    parser.add_argument("--policy", type=_policy, action="append", default=[], metavar="NAME=DIR",
                        help="trained policy folder of an agent (default runs/demo/ppo/NAME for proposed and "
                             "model_free); a new NAME adds an ablation row, e.g. proposed_no_info=DIR")
    parser.add_argument("--seed", type=SEED, default=d.seed, help="draws the episodes and seeds the agents")
    parser.add_argument("--deploy", choices=DEPLOY_MODES, default=d.deploy,
                        help="CNN for test looks: fitted on all training frames, the adjacent cross-fit CNN, or "
                             "the mean logits of every cross-fit CNN (models.cnn.DEPLOY_MODES)")
    parser.add_argument("--partition", choices=("test", "train"), default=d.partition,
                        help="test sectors (the report) or training sectors with out-of-fold posteriors "
                             "(the validation partition every choice is made on)")
    parser.add_argument("--conditions", default=",".join(d.conditions), help=f"subset of {','.join(CONDITIONS)}")
    parser.add_argument("--stop-confidence", type=STOP_CONFIDENCE, default=d.stop_confidence,
                        help="confidence stop of random, sweep and greedy_eig")
    parser.add_argument("--stop-confidences", type=comma_list(STOP_CONFIDENCE), default=(),
                        help="comma-separated extra confidence stops (e.g. 0.9,0.99,0.999): one row NAME@C each "
                             "for greedy_eig, random and sweep, and accuracy_vs_looks_pareto.png")
    parser.add_argument("--pomcp-budgets", type=comma_list(str), default=(),
                        help="comma-separated POMCP budgets per decision, N simulations or Tms (e.g. 50,200,800): "
                             "one agent row pomcp@BUDGET each, and pomcp_budget.png")
    parser.add_argument("--live-timing-episodes", type=number(int, 0), default=d.live_timing_episodes,
                        help="episodes per agent timed live with the CNN (0: table timing)")
    parser.add_argument("--rerun-dir", type=Path, default=None, metavar="DIR",
                        help="write rerun recordings here: CONDITION_AGENT_epNNNN_CLASS_correct|wrong.rrd")
    parser.add_argument("--rerun-episodes", type=number(int, 0), default=d.rerun_episodes, metavar="K",
                        help="episodes recorded per agent and condition with --rerun-dir")
    add_executor(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from agents.evaluation.evaluate import evaluate

    config = EvaluateConfig(
        agents=tuple(a for a in args.agents.split(",") if a), out_dir=args.out, episodes=args.episodes,
        seed=args.seed, cnn_dir=args.cnn, data_dir=args.data_dir, policy_dirs=tuple(args.policy),
        conditions=tuple(c for c in args.conditions.split(",") if c), stop_confidence=args.stop_confidence,
        pomcp_budgets=args.pomcp_budgets, stop_confidences=args.stop_confidences,
        live_timing_episodes=args.live_timing_episodes, rerun_dir=args.rerun_dir,
        rerun_episodes=args.rerun_episodes, source=args.source, partition=args.partition,
        deploy=args.deploy)
    table = source_table(args)
    with make_executor(args) as executor:
        evaluate(config, table=table, executor=executor)
    print((Path(args.out) / "report.md").read_text())
    print(f"report: {Path(args.out) / 'report.json'}, {Path(args.out) / 'report.md'} and plots in {args.out}")
    return 0
