"""``active-fls bench perception``: per-look perception costs, one thread, medians after warm-up."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from agents.commands.common import COUNT
from models.cnn import DEFAULT_DEPLOY, DEPLOY_MODES
from models.paths import DEFAULT_CNN_DIR, cnn_checkpoint

WARMUP = 20
LIVE_DEPLOY_MODES = tuple(mode for mode in DEPLOY_MODES if mode != "crossfit_adjacent")
"""Deploy modes with one network for every look (crossfit_adjacent picks its member by azimuth)."""


def register_bench(bench_targets: argparse._SubParsersAction) -> None:
    bench = bench_targets.add_parser("perception", help="CNN forward pass, orientation (fast and reference), belief update")
    bench.add_argument("--checkpoint", type=Path, default=cnn_checkpoint(DEFAULT_CNN_DIR),
                       help="CNN to time (an untrained CNN of the default size when the file is missing)")
    bench.add_argument("--deploy", choices=LIVE_DEPLOY_MODES, default=DEFAULT_DEPLOY,
                       help="network to time: the full CNN, or every cross-fit CNN averaged (models.cnn.DEPLOY_MODES)")
    bench.add_argument("--repeats", type=COUNT, default=500, help="timed calls per figure")
    bench.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    bench.set_defaults(func=run)


def _median_seconds(function, repeats: int) -> float:
    for _ in range(WARMUP):
        function()
    samples = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        function()
        samples[i] = time.perf_counter() - start
    return float(np.median(samples))


def run(args: argparse.Namespace) -> int:
    import torch

    from models.belief import uniform_belief, update_belief
    from models.cnn import CNNConfig, SonarCNN
    from models.orientation import OrientationEstimator, orientation_reference
    from models.perception import Perception
    from models.preprocess import INPUT_SIZE, preprocess
    from models.threads import set_torch_threads

    set_torch_threads(1)
    rng = np.random.default_rng(0)
    raw = (rng.rayleigh(30.0, (96, 80)) + 40.0 * (np.hypot(*np.mgrid[-48:48, -40:40]) < 15)).clip(0, 255).astype(np.uint8)
    if args.checkpoint.is_file():
        perception = Perception.load(args.checkpoint, deploy=args.deploy)
        source = str(args.checkpoint)
    elif args.deploy != DEFAULT_DEPLOY:
        raise ValueError(f"--deploy {args.deploy} needs a trained cross-fitted checkpoint; {args.checkpoint} is missing")
    else:
        model = SonarCNN(CNNConfig(num_classes=17))
        perception = Perception(model, 1.0, tuple(map(str, range(17))), np.full(17, 1 / 17), np.eye(17), "untrained")
        source = "untrained default-size CNN (no checkpoint found)"
    image = preprocess(raw)
    estimator = OrientationEstimator()
    posterior = perception.posterior_of_preprocessed(image)
    belief = uniform_belief(posterior.size)
    figures = {
        "cnn_ms_median": 1e3 * _median_seconds(lambda: perception.posterior_of_preprocessed(image), args.repeats),
        "orientation_ms_median": 1e3 * _median_seconds(lambda: estimator(image), args.repeats),
        "orientation_reference_ms_median": 1e3 * _median_seconds(lambda: orientation_reference(image), max(20, args.repeats // 10)),
        "belief_update_us_median": 1e6 * _median_seconds(lambda: update_belief(belief, posterior, perception.class_prior), args.repeats),
        "preprocess_ms_median": 1e3 * _median_seconds(lambda: preprocess(raw), args.repeats),
        "observe_ms_median": 1e3 * _median_seconds(lambda: perception.observe(raw), args.repeats),
        "input_size": INPUT_SIZE,
        "threads": torch.get_num_threads(),
        "checkpoint": source,
        "deploy": args.deploy,
    }
    for key, value in figures.items():
        print(f"{key:<34}{value:.4f}" if isinstance(value, float) else f"{key:<34}{value}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2))
    return 0
