"""Flags and defaults shared by several commands."""

from __future__ import annotations

import argparse
from pathlib import Path

from models.paths import RUNS_DIR

DEMO_DIR = RUNS_DIR / "demo"
DEFAULT_CNN_DIR = DEMO_DIR / "cnn"


def add_data_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="real dataset folder (default: $ACTIVE_FLS_DATA, else data/marine-debris-turntable)")


def add_cnn_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cnn", type=Path, default=DEFAULT_CNN_DIR,
                        help=f"folder holding cnn.pt (default: {DEFAULT_CNN_DIR.relative_to(RUNS_DIR.parent)})")
