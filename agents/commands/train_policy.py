"""``active-fls train-policy``: train (or resume) a PPO viewpoint policy; ``bench env``: env speed."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from agents.commands.common import (COUNT, SEED, add_cnn_dir, add_data_dir, add_executor, add_source, make_executor,
                                    source_table)
from agents.training.config import PPO_AGENTS, TrainConfig
from models.paths import POLICY_CONFIG_NAME


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults = TrainConfig()
    parser = subparsers.add_parser("train-policy", help="train a PPO viewpoint policy on the train sectors",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--agent", choices=PPO_AGENTS, default=defaults.agent)
    parser.add_argument("--out", type=Path, required=True,
                        help="policy folder; a rerun with the same settings resumes from its latest checkpoint")
    add_cnn_dir(parser)
    add_data_dir(parser)
    add_source(parser)
    parser.add_argument("--timesteps", type=COUNT, default=defaults.timesteps, help="total env steps")
    parser.add_argument("--seed", type=SEED, default=defaults.seed, help="seeds numpy, torch, the envs and PPO")
    parser.add_argument("--seeds", type=_seeds, default=None, metavar="S,S,...",
                        help="train one policy per seed, as one task each, into OUT/seedS (see --executor)")
    parser.add_argument("--perturbed", action="store_true",
                        help="mix perturbed episodes (occlusion + jitter draws) into training, half of them")
    parser.add_argument("--no-orientation", action="store_true", help="ablation: drop the cos/sin aspect features")
    parser.add_argument("--no-info-reward", action="store_true", help="ablation: drop the entropy-reduction reward")
    parser.add_argument("--n-envs", type=COUNT, default=defaults.n_envs, help="parallel envs (one process)")
    parser.add_argument("--checkpoint-every", type=COUNT, default=defaults.checkpoint_every,
                        help="env steps between checkpoints")
    add_executor(parser)
    parser.set_defaults(func=run)


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(item) for item in text.split(",") if item)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"{text!r}: {error}") from error
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct comma-separated seeds")
    return seeds


def run(args: argparse.Namespace) -> int:
    from agents.training.ppo import train_policies, train_policy

    config = TrainConfig(
        agent=args.agent, out_dir=args.out, cnn_dir=args.cnn,
        data_dir=args.data_dir, timesteps=args.timesteps, seed=args.seed,
        perturbed_probability=0.5 if args.perturbed else 0.0, orientation_features=not args.no_orientation,
        info_reward=not args.no_info_reward, n_envs=args.n_envs, checkpoint_every=args.checkpoint_every)
    if args.seeds is None and args.executor == "local":
        out_dirs = [train_policy(config, table=source_table(args))]
    else:
        seeds = args.seeds or (args.seed,)
        configs = [replace(config, seed=seed, out_dir=Path(config.out_dir) / f"seed{seed}") if args.seeds else config
                   for seed in seeds]
        table = source_table(args)
        with make_executor(args) as executor:
            out_dirs = train_policies(configs, table=table, executor=executor)
    for out_dir in out_dirs:
        summary = json.loads((out_dir / POLICY_CONFIG_NAME).read_text())
        ppo_speed = summary["ppo_steps_per_s"]
        print(f"policy: {out_dir / 'policy.zip'} ({summary['timesteps_done']} steps, run {summary['run_name']})")
        print(f"env alone: {summary['env_steps_per_s']:.0f} steps/s; PPO training: "
              f"{'n/a (already trained)' if ppo_speed is None else f'{ppo_speed:.0f} steps/s'}")
        print(f"curve: {out_dir / 'training_curve.png'}")
    return 0


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    parser = bench_subparsers.add_parser("env", help="env steps per second (look table, random allowed actions)")
    add_cnn_dir(parser)
    add_data_dir(parser)
    parser.add_argument("--steps", type=COUNT, default=50_000, help="timed env steps")
    parser.add_argument("--seed", type=SEED, default=0, help="seeds the random actions")
    parser.set_defaults(func=run_bench)


def run_bench(args: argparse.Namespace) -> int:
    from agents.training.ppo import make_env, measure_env_steps_per_s
    from models.look_table_builder import load_or_build_look_table

    table = load_or_build_look_table(args.cnn, data_dir=args.data_dir, progress=True)
    start = time.perf_counter()
    rate = measure_env_steps_per_s(make_env(table, TrainConfig()), args.steps, args.seed)
    print(f"env: {rate:.0f} steps/s over {args.steps} steps ({time.perf_counter() - start:.1f} s wall, "
          f"table {table.key})")
    return 0
