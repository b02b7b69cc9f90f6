"""``active-fls train-cnn`` and ``active-fls classify``."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

from models.paths import CNN_REPORT_NAME, DEFAULT_CNN_DIR, cnn_checkpoint
from agents.commands.common import add_data_dir
from models.paths import resolve_data_dir
from models.perception import Perception
from models.splits import SPLITS
from models.train_cnn import CNNTrainConfig, train_cnn
from models.turntable import DatasetError, GROUPINGS, read_gray

REPORT_KEYS = ("test_accuracy", "test_accuracy_perturbed", "test_accuracy_recropped", "shortcut_size_only_accuracy",
               "test_nll", "ece_before", "ece_after", "temperature", "train_seconds")


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser("train-cnn", help="train, calibrate and evaluate the CNN observation model")
    train.add_argument("--split", choices=SPLITS, default="sector")
    train.add_argument("--grouping", choices=GROUPINGS, default="objects17")
    train.add_argument("--crop", choices=("object", "platform"), default="object")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--max-epochs", type=int, default=CNNTrainConfig.max_epochs)
    train.add_argument("--width", type=int, default=CNNTrainConfig.width)
    train.add_argument("--threads", type=int, default=CNNTrainConfig.threads)
    train.add_argument("--perturb-probability", type=float, default=CNNTrainConfig.perturb_probability,
                       help="share of training images given the occlusion + jitter perturbation")
    train.add_argument("--recrop-probability", type=float, default=CNNTrainConfig.recrop_probability,
                       help="share of training images randomly re-cropped (removes the crop-size cue)")
    train.add_argument("--no-hflip", dest="hflip", action="store_false", help="no mirror augmentation")
    train.add_argument("--out", type=Path, default=DEFAULT_CNN_DIR)
    add_data_dir(train)
    train.set_defaults(func=run_train)

    classify = subparsers.add_parser("classify", help="print one JSON line of class posteriors per image")
    classify.add_argument("images", nargs="+", type=Path, metavar="IMAGE")
    classify.add_argument("--checkpoint", type=Path, default=cnn_checkpoint(DEFAULT_CNN_DIR))
    classify.set_defaults(func=run_classify)


def run_train(args: argparse.Namespace) -> int:
    names = {f.name for f in fields(CNNTrainConfig)}
    config = CNNTrainConfig(**{k: v for k, v in vars(args).items() if k in names})
    report = train_cnn(config, resolve_data_dir(args.data_dir), args.out)
    for key in REPORT_KEYS:
        print(f"{key:<30}{report[key]:.4f}" if isinstance(report[key], float) else f"{key:<30}{report[key]}")
    print(f"wrote {cnn_checkpoint(args.out)} and {args.out / CNN_REPORT_NAME}")
    return 0


def run_classify(args: argparse.Namespace) -> int:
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
