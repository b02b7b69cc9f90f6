"""``active-fls experiment sim2real``: sim-only (calibrated and uncalibrated), real-only and
sim-pretrained CNNs on the real test sectors, and a PPO policy trained in sim evaluated on real
episodes (resumable). ``active-fls experiment sim-ablation``: the sim-only CNN with each simulator
term switched off in turn, on the real test and training sectors (resumable)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from models.paths import DEFAULT_CNN_DIR
from agents.commands.common import (add_calibration, add_data_dir, add_executor, calibrated_appearance,
                                    make_executor, number)
from agents.evaluation.realism_config import RealismConfig
from agents.experiments.sim2real_config import QUICK, SHOTS, Sim2RealConfig
from models.paths import resolve_data_dir

EXPERIMENTS = ("sim2real", "sim-ablation")
SIM2REAL_ONLY = ("shots", "policy_timesteps")
"""Flags only ``sim2real`` reads (``--real-cnn`` too, which has a default)."""
ABLATION_ONLY = ("terms", "realism")
"""Flags only ``sim-ablation`` reads."""


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults = Sim2RealConfig()
    parser = subparsers.add_parser("experiment", help="run a named experiment (sim2real, sim-ablation)",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("name", choices=EXPERIMENTS)
    parser.add_argument("--out", type=Path, required=True, help="experiment folder (reruns resume from it)")
    add_data_dir(parser)
    parser.add_argument("--seeds", type=number(int, 1), default=None, help=f"seeds per arm (default {defaults.seeds})")
    parser.add_argument("--shots", default=None, help=f"comma-separated k values from {','.join(SHOTS)}")
    parser.add_argument("--sim-per-object", type=number(int, 1), default=None,
                        help=f"scene draws per object of the sim training set (default {defaults.synthetic.per_object})")
    parser.add_argument("--policy-timesteps", type=number(int, 0), default=None,
                        help=f"PPO steps of the sim-trained policy (default {defaults.policy_timesteps}; 0 skips it)")
    parser.add_argument("--real-cnn", type=Path, default=DEFAULT_CNN_DIR,
                        help="real CNN folder whose beliefs the sim-trained policy is also evaluated with")
    parser.add_argument("--sim-root", type=Path, default=None,
                        help="where the synthetic sets are rendered (default OUT/synthetic)")
    parser.add_argument("--terms", default=None,
                        help="sim-ablation: comma-separated rows besides full (default: every row: physics_defaults "
                             "and each model term switched off)")
    parser.add_argument("--realism", action="store_true", default=None,
                        help="sim-ablation: also the realism domain classifier's AUC of every row's set")
    parser.add_argument("--quick", action="store_true", help="tiny smoke-test budget (meaningless numbers)")
    add_calibration(parser)
    add_executor(parser)
    parser.set_defaults(func=run)


def _config(args: argparse.Namespace) -> Sim2RealConfig:
    """The preset with the flags' changes and the ``--calibration`` appearance."""
    config = QUICK if args.quick else Sim2RealConfig()
    overrides = {}
    if args.seeds is not None:
        overrides["seeds"] = args.seeds
    if args.shots is not None:
        overrides["shots"] = tuple(k for k in args.shots.split(",") if k)
    if args.sim_per_object is not None:
        overrides["synthetic"] = dataclasses.replace(config.synthetic, per_object=args.sim_per_object)
    if args.policy_timesteps is not None:
        overrides["policy_timesteps"] = args.policy_timesteps
    return dataclasses.replace(config, **overrides).with_appearance(calibrated_appearance(args))


def run(args: argparse.Namespace) -> int:
    stray = [name for name in (ABLATION_ONLY if args.name == "sim2real" else SIM2REAL_ONLY)
             if getattr(args, name) is not None]
    if stray:
        raise ValueError(f"{', '.join('--' + name.replace('_', '-') for name in stray)} do not apply to "
                         f"experiment {args.name}")
    return run_ablation(args) if args.name == "sim-ablation" else run_sim2real(args)


def run_ablation(args: argparse.Namespace) -> int:
    from agents.experiments.sim_ablation import BY_POSE, SimAblation, parse_rows

    rows = parse_rows(args.terms)
    config = _config(args)
    realism = None
    if args.realism:
        realism = RealismConfig(epochs=1, width=4) if args.quick else RealismConfig()
    ablation = SimAblation(config, rows, args.out, resolve_data_dir(args.data_dir),
                           args.sim_root or Path(args.out) / "synthetic", realism=realism)
    with make_executor(args) as executor:
        summary = ablation.run(executor)
    for row, block in summary["rows"].items():
        print(f"{row:20s} test {block['test_accuracy']['mean']:.3f} ({block['test_accuracy']['diff_vs_full']['mean']:+.3f})"
              f"  training sectors {block['training_sector_accuracy']['mean']:.3f} "
              f"({block['training_sector_accuracy']['diff_vs_full']['mean']:+.3f})"
              + "".join(f"  {pose} {value:.3f}" for pose, value in block[BY_POSE].items()))
    print(f"results: {Path(args.out) / 'ablation.json'}, table {Path(args.out) / 'ablation.md'}")
    return 0


def run_sim2real(args: argparse.Namespace) -> int:
    from agents.experiments.sim2real import Sim2RealExperiment

    config = _config(args)
    experiment = Sim2RealExperiment(config, args.out, resolve_data_dir(args.data_dir),
                                    args.sim_root or Path(args.out) / "synthetic", real_cnn_dir=args.real_cnn)
    with make_executor(args) as executor:
        summary = experiment.run(executor)
    print(json.dumps({"arms": summary["arms"], "chance": summary["chance"]}, indent=2))
    if summary["active"] is not None:
        print("sim_trained (sim CNN + sim policy, real clean episodes):", summary["active"]["sim_trained"])
        for name, agents in summary["active"]["results"].items():
            print(name, {agent: round(m["final_accuracy"], 3) for agent, m in agents.items()})
    print(f"results: {Path(args.out) / 'sim2real.json'}, plot {Path(args.out) / 'sim2real.png'}")
    return 0
