"""``active-fls realism``: real training-sector crops against a synthetic set's, object by object.

Crop statistics side by side, a domain classifier's held-out AUC with a linear probe per cue family
beside it, each object's mean view, and optionally how a recogniser trained on real frames labels
the synthetic crops, in realism.json, realism.png and realism_views.png
(agents/evaluation/realism.py).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.commands.common import COUNT, SEED, add_data_dir
from agents.evaluation.realism_config import RealismConfig

GAPS_SHOWN = 4
"""Statistics the printed summary names (the largest mean standardised distances)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults = RealismConfig()
    parser = subparsers.add_parser("realism", help="real vs synthetic crop statistics and a domain classifier's AUC",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic", type=Path, required=True,
                        help="synthetic set made by `active-fls make-synthetic` (its folder, with manifest.json)")
    parser.add_argument("--out", type=Path, required=True, help="folder for realism.json, realism.png and realism_views.png")
    add_data_dir(parser)
    parser.add_argument("--epochs", type=COUNT, default=defaults.epochs,
                        help="training epochs of each fold's classifier")
    parser.add_argument("--seed", type=SEED, default=defaults.seed, help="seeds the balancing draws and the training")
    parser.add_argument("--threads", type=COUNT, default=defaults.threads, help="torch threads")
    parser.add_argument("--recogniser", type=Path, default=None, metavar="CNN",
                        help="also score the synthetic crops with this recogniser, trained on real frames "
                             "(`active-fls train-cnn`'s cnn.pt or its folder, e.g. runs/demo/cnn): "
                             "realism.json's real_recogniser")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from agents.evaluation.realism import realism_report, write_realism
    from models.io import ensure_writable_dir
    from models.paths import resolve_data_dir

    config = RealismConfig(epochs=args.epochs, seed=args.seed, threads=args.threads)
    data_dir = resolve_data_dir(args.data_dir)
    ensure_writable_dir(args.out, "the realism report")  # before the long part
    report = realism_report(args.synthetic, data_dir, config, args.recogniser)
    json_path, figure_path, views_path = write_realism(report, args.out)
    classifier = report["domain_classifier"]
    print(f"domain classifier held-out AUC {classifier['auc']:.3f} (0.5: indistinguishable; "
          f"target <= {classifier['target_auc']:.2f})")
    for name, auc in sorted(classifier["per_object"].items(), key=lambda item: -item[1]):
        print(f"  {name:<22}{auc:.3f}")
    print("by what: held-out AUC of a linear probe on each cue family alone")
    for family, auc in sorted(classifier["cues"]["auc"].items(), key=lambda item: -item[1]):
        print(f"  {family:<22}{auc:.3f}")
    print("largest statistic gaps (mean standardised distance over objects; worst object):")
    for gap in report["largest_gaps"][:GAPS_SHOWN]:
        print(f"  {gap['statistic']:<28}{gap['mean_distance']:6.2f}   "
              f"{gap['worst_object']} {gap['worst_distance']:.2f}")
    if "real_recogniser" in report:
        transfer = report["real_recogniser"]
        taken = max(transfer["prediction_shares"].items(), key=lambda item: item[1])
        print(f"real recogniser on the synthetic crops: accuracy {transfer['accuracy']:.3f} (mean over objects; "
              f"chance {transfer['chance']:.3f}); most predicted {taken[0]} ({taken[1]:.0%} of crops)")
        for name, entry in sorted(transfer["per_object"].items(), key=lambda item: -item[1]["accuracy"]):
            print(f"  {name:<22}{entry['accuracy']:.3f}   taken for {entry['taken_for'][0]} "
                  f"({entry['taken_for'][1]:.0%})")
    print(f"report: {json_path}, figures {figure_path}, {views_path}")
    return 0
