"""``active-fls experiment sim2real``: sim-only (calibrated and uncalibrated), real-only and
sim-pretrained CNNs on the real test sectors, and a PPO policy trained in sim evaluated on real
episodes (resumable)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from models.paths import DEFAULT_CNN_DIR
from agents.commands.common import (add_calibration, add_data_dir, add_executor, calibrated_appearance,
                                    make_executor, number)
from agents.experiments.sim2real_config import QUICK, SHOTS, Sim2RealConfig
from models.paths import resolve_data_dir

EXPERIMENTS = ("sim2real",)


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults = Sim2RealConfig()
    parser = subparsers.add_parser("experiment", help="run a named experiment (sim2real)",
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
    parser.add_argument("--quick", action="store_true", help="tiny smoke-test budget (meaningless numbers)")
    add_calibration(parser)
    add_executor(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from agents.experiments.sim2real import Sim2RealExperiment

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
    config = dataclasses.replace(config, **overrides).with_appearance(calibrated_appearance(args))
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
