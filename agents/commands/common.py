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


SOURCES = ("real", "sim")
"""View sources of episodes: the real turntable frames or rendered sim targets (agents/sim_looks.py)."""


def add_source(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", choices=SOURCES, default=SOURCES[0],
                        help="episodes from the real turntable frames or from rendered sim targets")


def source_table(args: argparse.Namespace):
    """The look table of ``--source sim`` (rendered and cached on first use), None for the
    turntable (the command then loads its CNN's cached real table)."""
    if args.source == "real":
        return None
    from agents.simdata.look_tables import sim_look_table  # local: only sim episodes need MuJoCo

    return sim_look_table(args.cnn)


def add_cnn_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cnn", type=Path, default=DEFAULT_CNN_DIR,
                        help=f"folder holding cnn.pt (default: {DEFAULT_CNN_DIR.relative_to(RUNS_DIR.parent)})")
