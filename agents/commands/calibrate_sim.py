"""``active-fls calibrate-sim``: fit the simulator's appearance to real training-sector crops (resumable)."""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.commands.common import COUNT, SEED, add_calibration, add_data_dir, calibrated_appearance, number

COUNT_OR_ZERO = number(int, 0)


def register(subparsers: argparse._SubParsersAction) -> None:
    from agents.simdata.calibrate import CalibrationConfig

    defaults = CalibrationConfig()
    parser = subparsers.add_parser("calibrate-sim", help="fit the simulator's appearance to real training-sector crops",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, metavar="FILE.json",
                        help="calibration file to write (trials go to FILE.json.journal; a rerun resumes)")
    add_data_dir(parser)
    parser.add_argument("--global-trials", type=COUNT_OR_ZERO, default=defaults.global_trials,
                        help="optimiser trials of the scene-wide parameters")
    parser.add_argument("--object-trials", type=COUNT_OR_ZERO, default=defaults.object_trials,
                        help="optimiser trials per object of its own parameters")
    parser.add_argument("--rounds", type=COUNT, default=defaults.rounds,
                        help="passes of the scene-wide then per-object stages")
    parser.add_argument("--draws", type=COUNT, default=defaults.draws, help="scene draws per object rendered per trial")
    parser.add_argument("--looks", type=COUNT, default=defaults.looks, help="views per draw")
    parser.add_argument("--objects", default=None, help="comma-separated catalogue objects (default: all)")
    parser.add_argument("--parameters", default=None,
                        help="comma-separated parameters to fit (scene-wide names, or per-object ones such as "
                             "reflectivity); default: all")
    parser.add_argument("--seed", type=SEED, default=defaults.seed, help="seeds the optimiser and the rendered looks")
    add_calibration(parser, default="none", what="start the fit from")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from agents.simdata.calibrate import CalibrationConfig, calibrate
    from models.paths import resolve_data_dir

    overrides = {}
    for flag in ("objects", "parameters"):
        if getattr(args, flag):
            overrides[flag] = tuple(part for part in getattr(args, flag).split(",") if part)
    config = CalibrationConfig(draws=args.draws, looks=args.looks, global_trials=args.global_trials,
                               object_trials=args.object_trials, rounds=args.rounds, seed=args.seed,
                               start=calibrated_appearance(args), **overrides)
    result = calibrate(config, resolve_data_dir(args.data_dir), args.out)
    print(f"calibration {config.config_hash}: {args.out}")
    print(f"mean misfit over {len(config.objects)} objects: {result['mean_misfit']['start']:.3f} at the start, "
          f"{result['mean_misfit']['fitted']:.3f} fitted")
    for name, value in result["misfit"].items():
        print(f"  {name:22s} {value['start']:8.3f} -> {value['fitted']:8.3f}")
    return 0
