"""``active-fls train-cnn`` and ``active-fls classify``."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

from agents.commands.common import COUNT, PROBABILITY, SEED, add_data_dir
from models.cnn_train_config import CNNTrainConfig
from models.paths import CNN_REPORT_NAME, DEFAULT_CNN_DIR, cnn_checkpoint, resolve_data_dir
from models.splits import CROSSFIT_FOLD_COUNTS, SPLITS
from models.turntable import CROPS, GROUPINGS

REPORT_KEYS = ("test_accuracy", "test_accuracy_perturbed", "test_accuracy_recropped", "shortcut_size_only_accuracy",
               "test_nll", "ece_before", "ece_after", "temperature", "train_seconds")


def register(subparsers: argparse._SubParsersAction) -> None:
    d = CNNTrainConfig()
    train = subparsers.add_parser("train-cnn", help="train, calibrate and evaluate the CNN observation model")
    train.add_argument("--split", choices=SPLITS, default=d.split,
                       help="sector: leak-free; random_frames_leaky: the legacy split, which leaks")
    train.add_argument("--grouping", choices=GROUPINGS, default=d.grouping, help="label set")
    train.add_argument("--crop", choices=CROPS, default=d.crop, help="dataset crop")
    train.add_argument("--crossfit-folds", type=int, choices=CROSSFIT_FOLD_COUNTS, default=d.crossfit_folds,
                       help="cross-fit folds of the sector split (4: each cross-fit CNN fits about 68%% of the "
                            "training frames instead of 37%%; the CNN stage trains about 2.3 times as many images)")
    train.add_argument("--seed", type=SEED, default=d.seed, help="seeds the fits and augmentation")
    train.add_argument("--max-epochs", type=COUNT, default=d.max_epochs, help="epoch budget per fit")
    train.add_argument("--width", type=COUNT, default=d.width, help="channels of the first conv block")
    train.add_argument("--threads", type=COUNT, default=d.threads, help="torch threads for training")
    train.add_argument("--perturb-probability", type=PROBABILITY, default=d.perturb_probability,
                       help="share of training images given the occlusion + jitter perturbation")
    train.add_argument("--recrop-probability", type=PROBABILITY, default=d.recrop_probability,
                       help="share of training images randomly re-cropped (removes the crop-size cue)")
    train.add_argument("--appearance-probability", type=PROBABILITY, default=d.appearance_probability,
                       help="share of training images given the sonar-appearance augmentation (display power "
                            "law, noise floor, point-spread width; default off)")
    train.add_argument("--no-hflip", dest="hflip", action="store_false", help="no mirror augmentation")
    train.add_argument("--out", type=Path, required=True, help="run folder (cnn.pt, cnn_report.json)")
    add_data_dir(train)
    train.set_defaults(func=run_train)

    classify = subparsers.add_parser("classify", help="print one JSON line of class posteriors per image")
    classify.add_argument("images", nargs="+", type=Path, metavar="IMAGE", help="8-bit sonar crops (PNG)")
    classify.add_argument("--checkpoint", type=Path, default=cnn_checkpoint(DEFAULT_CNN_DIR), help="CNN checkpoint")
    classify.set_defaults(func=run_classify)


def run_train(args: argparse.Namespace) -> int:
    from models.train_cnn import train_cnn

    names = {f.name for f in fields(CNNTrainConfig)}
    config = CNNTrainConfig(**{k: v for k, v in vars(args).items() if k in names})
    report = train_cnn(config, resolve_data_dir(args.data_dir), args.out)
    for key in REPORT_KEYS:
        print(f"{key:<30}{report[key]:.4f}" if isinstance(report[key], float) else f"{key:<30}{report[key]}")
    print(f"wrote {cnn_checkpoint(args.out)} and {args.out / CNN_REPORT_NAME}")
    return 0


def run_classify(args: argparse.Namespace) -> int:
    from models.perception import Perception
    from models.turntable import DatasetError, read_gray

    perception = Perception.load(args.checkpoint)
    failures = 0
    for path in args.images:
        try:
            observation = perception.observe(read_gray(path))
        except (DatasetError, ValueError) as error:
            print(f"active-fls classify: error: {error}", file=sys.stderr)
            failures += 1
            continue
        posterior = {name: round(float(p), 6) for name, p in zip(perception.class_names, observation.posterior)}
        print(json.dumps({"image": str(path), "class": max(posterior, key=posterior.get), "posterior": posterior}))
    return 1 if failures else 0
