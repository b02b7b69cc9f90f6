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


def add_executor(parser: argparse.ArgumentParser) -> None:
    """``--executor local|ray`` and ``--ray-address`` (agents/executors.py) of the long commands."""
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="run the tasks in this process (default) or on Ray")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="with --executor ray: cluster to join (auto: the one running on this machine; "
                             "HOST:PORT or ray://HOST:PORT); default: start a local Ray with this machine's cores")


def make_executor(args: argparse.Namespace):
    """The executor the flags of :func:`add_executor` ask for (a context manager)."""
    from agents.executors import ExecutorSpec, make_executor as make  # local: --help stays fast

    return make(ExecutorSpec(args.executor, address=args.ray_address))
