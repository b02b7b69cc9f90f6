"""``active-fls data check``: read every image of the dataset and summarise it."""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict

import numpy as np

from agents.commands.common import add_data_dir
from models.paths import resolve_data_dir
from models.turntable import CROPS, SYNTHETIC_MANIFEST, DatasetError, read_gray, scan_sequences


def register(subparsers: argparse._SubParsersAction) -> None:
    data = subparsers.add_parser("data", help="inspect the real dataset")
    actions = data.add_subparsers(dest="action", required=True, metavar="ACTION")
    check = actions.add_parser("check", help="read every image; print a summary table; non-zero exit on problems")
    add_data_dir(check)
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    root = resolve_data_dir(args.data_dir)
    synthetic = (root / SYNTHETIC_MANIFEST).is_file()
    problems: list[str] = []
    rows: dict[str, dict] = defaultdict(lambda: {"poses": set(), "frames": 0, "heights": [], "widths": []})
    for crop in CROPS:
        if synthetic and not any(root.glob(f"*/{crop}-*.png")):
            continue  # synthetic sets render the object crop only
        try:
            sequences = scan_sequences(root, crop)
        except DatasetError as error:
            problems.append(str(error))
            continue
        for frames in sequences.values():
            for frame in frames:
                try:
                    image = read_gray(frame.path)
                except DatasetError as error:
                    problems.append(str(error))
                    continue
                row = rows[frame.object_name]
                row["poses"].add(f"{crop}-{frame.pose}")
                row["frames"] += 1
                row["heights"].append(image.shape[0])
                row["widths"].append(image.shape[1])
    print(f"dataset: {root}{' (synthetic set)' if synthetic else ''}")
    print(f"{'object':<22}{'sequences':>10}{'frames':>8}  {'height px':>12}  {'width px':>12}")
    for name in sorted(rows):
        r = rows[name]
        h, w = np.array(r["heights"]), np.array(r["widths"])
        print(f"{name:<22}{len(r['poses']):>10}{r['frames']:>8}  {h.min():>5}-{h.max():<6}  {w.min():>5}-{w.max():<6}")
    total = sum(r["frames"] for r in rows.values())
    print(f"{len(rows)} objects, {sum(len(r['poses']) for r in rows.values())} sequences, {total} frames")
    for problem in problems:
        print(f"problem: {problem}", file=sys.stderr)
    if problems:
        print(f"data check FAILED: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    print("data check passed")
    return 0
