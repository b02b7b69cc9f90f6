"""``active-fls make-synthetic``: a rendered dataset in the real turntable layout (resumable)."""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.commands.common import (COUNT, SEED, add_calibration, add_executor, calibrated_appearance,
                                    make_executor, number)
from agents.simdata.config import SyntheticConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults = SyntheticConfig()
    parser = subparsers.add_parser("make-synthetic", help="render a domain-randomised synthetic turntable dataset",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--per-object", type=COUNT, default=defaults.per_object, help="scene draws (sequences) per object")
    parser.add_argument("--frames", type=number(int, 2), default=defaults.frames, help="looks per sequence over 360 degrees")
    parser.add_argument("--seed", type=SEED, default=defaults.seed, help="seeds every scene draw and frame")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder (an interrupted run resumes here)")
    add_calibration(parser)
    add_executor(parser)
    parser.set_defaults(func=run)


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    parser = bench_subparsers.add_parser("scale", help="make-synthetic frames/s: one process, 2 worker processes, Ray on 1 and 2 workers")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the figures here")
    parser.add_argument("--per-object", type=COUNT, default=1, help="scene draws (tasks) per object")
    parser.add_argument("--frames", type=number(int, 2), default=48, help="looks per sequence (frames per task)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="Ray cluster to use (None: start a local Ray of 2 CPUs)")
    parser.set_defaults(func=run_bench)


def run_bench(args: argparse.Namespace) -> int:
    import json

    from agents.simdata.scale_bench import bench_scale
    from models.io import write_atomic

    figures = bench_scale(SyntheticConfig(per_object=args.per_object, frames=args.frames), args.ray_address)
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json is not None:
        write_atomic(args.json, (text + "\n").encode())
    return 0


def run(args: argparse.Namespace) -> int:
    from agents.simdata.synthetic import generate

    config = SyntheticConfig(per_object=args.per_object, frames=args.frames, seed=args.seed,
                             appearance=calibrated_appearance(args))
    with make_executor(args) as executor:
        out_dir = generate(config, args.out, executor=executor)
    print(f"synthetic dataset {config.config_hash}: {out_dir} "
          f"({len(config.objects) * config.per_object} sequences x {config.frames} frames; manifest.json)")
    return 0
