"""Flags and defaults shared by several commands."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from models.paths import DEFAULT_CNN_DIR


def add_data_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="real dataset folder (None: $ACTIVE_FLS_DATA, else data/marine-debris-turntable)")


SOURCES = ("real", "sim")
"""View sources of episodes: the real turntable frames or rendered sim targets (agents/simdata/look_tables.py)."""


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
                        help="folder holding the trained CNN (cnn.pt) and its cached look tables")


def add_executor(parser: argparse.ArgumentParser) -> None:
    """``--executor local|ray``, ``--workers`` and ``--ray-address`` (agents/executors.py) of the long
    commands."""
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="run the tasks on this machine (see --workers), or on Ray")
    parser.add_argument("--workers", type=number(int, 1), default=None, metavar="N",
                        help="at most N tasks at once: with --executor local, N > 1 runs them in N worker "
                             "processes of this machine (default: 1, in this process); with ray, at most N in "
                             "flight (default: one per cluster CPU)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="with --executor ray: cluster to join (auto: the one running on this machine; "
                             "HOST:PORT or ray://HOST:PORT); None: start a local Ray with this machine's cores")


def make_executor(args: argparse.Namespace):
    """The executor the flags of :func:`add_executor` ask for (a context manager)."""
    from agents.executors import ExecutorSpec, make_executor as make  # local: --help stays fast

    return make(ExecutorSpec(args.executor, address=args.ray_address, workers=args.workers))


def number(kind: type = float, low: float | None = None, high: float | None = None, *,
           low_open: bool = False, high_open: bool = False):
    """argparse ``type``: a finite ``kind`` (int or float) in the given range; the message states
    the range, so ``--radius-m nan`` or ``--seed -5`` fail at parse time naming the value."""
    left = "" if low is None else ("(" if low_open else "[") + f"{low:g}"
    right = "" if high is None else f"{high:g}" + (")" if high_open else "]")
    valid = f"{'an integer' if kind is int else 'a number'}" + (
        f" in {left or '(-inf'}, {right or 'inf)'}" if (low is not None or high is not None) else "")

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {valid}") from None
        if not math.isfinite(value) or (low is not None and (value <= low if low_open else value < low)) or (
                high is not None and (value >= high if high_open else value > high)):
            raise argparse.ArgumentTypeError(f"{text!r} is not {valid}")
        return value

    parse.__name__ = valid  # argparse names the type in its messages
    return parse


def comma_list(cast):
    """argparse type: ``"a,b"`` -> (cast(a), cast(b)); empty items are skipped."""
    def parse(text: str) -> tuple:
        try:
            return tuple(cast(item) for item in text.split(",") if item)
        except (ValueError, argparse.ArgumentTypeError) as error:
            raise argparse.ArgumentTypeError(f"{text!r}: {error}") from error
    return parse


SEED = number(int, 0)
COUNT = number(int, 1)
"""A positive integer."""
PROBABILITY = number(float, 0.0, 1.0)
POSITIVE = number(float, 0.0, low_open=True)


SHIPPED = "shipped"
"""``--calibration`` value of the calibration file shipped with the package (sim/assets)."""


def add_calibration(parser: argparse.ArgumentParser, default: str = SHIPPED, what: str = "render with") -> None:
    """``--calibration FILE|shipped|none``: the simulator appearance to `what`."""
    parser.add_argument("--calibration", default=default, metavar="FILE",
                        help=f"appearance to {what}: a file `active-fls calibrate-sim` wrote; 'shipped': the one in "
                             "sim/assets/aris_calibration.json; 'none': the physics defaults, uncalibrated")


def calibrated_appearance(args: argparse.Namespace):
    """The `sim.appearance.SimAppearance` that ``--calibration`` names."""
    from sim.appearance import CALIBRATION_FILE, SimAppearance, load_calibration  # local: --help stays fast

    if args.calibration == "none":
        return SimAppearance()
    if args.calibration == SHIPPED and not CALIBRATION_FILE.is_file():
        raise ValueError(f"--calibration shipped (the default): {CALIBRATION_FILE} does not exist yet; make it with "
                         f"`active-fls calibrate-sim --out {CALIBRATION_FILE}`, or pass --calibration FILE, or "
                         "--calibration none for the physics defaults")
    return load_calibration(CALIBRATION_FILE if args.calibration == SHIPPED else Path(args.calibration))
