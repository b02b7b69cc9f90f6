"""The ``active-fls`` command line.

Each command lives in a module under ``agents/commands`` that exposes ``register(subparsers)``
(and ``register_bench(bench_targets)`` for a target of ``active-fls bench``); the parser's
``func`` gets the parsed namespace and returns the exit code. Only the module of the command
being run is imported, so ``--help`` never loads torch, MuJoCo or matplotlib. Errors the
project knows (:class:`models.errors.ActiveFLSError`, bad paths, invalid settings) end here as
one message and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "data": ("agents.commands.data", "inspect the real dataset"),
    "train-cnn": ("agents.commands.cnn", "train, calibrate and evaluate the CNN observation model"),
    "classify": ("agents.commands.cnn", "print one JSON line of class posteriors per image"),
    "train-policy": ("agents.commands.train_policy", "train a PPO viewpoint policy on the train sectors"),
    "choose-reward": ("agents.commands.choose_reward", "choose the PPO reward weights on training-sector episodes"),
    "evaluate": ("agents.commands.evaluate", "compare viewpoint agents on the test sectors"),
    "episode": ("agents.commands.episode", "play (and optionally record) one test episode"),
    "render": ("agents.commands.render", "render simulated sonar frames (one look, or a gallery)"),
    "make-synthetic": ("agents.commands.synthetic", "render a domain-randomised synthetic turntable dataset"),
    "calibrate-sim": ("agents.commands.calibrate_sim", "fit the simulator's appearance to real training-sector crops"),
    "realism": ("agents.commands.realism", "real vs synthetic crop statistics and a domain classifier's AUC"),
    "experiment": ("agents.commands.experiment", "run a named experiment (sim2real)"),
    "demo": ("agents.commands.demo", "train CNN and policies, evaluate all agents, print Tables 1 and 2"),
}
"""Command -> (module that registers it, one-line help)."""
BENCH_TARGETS = {
    "perception": ("agents.commands.perception_bench", "CNN forward pass, orientation, belief update"),
    "env": ("agents.commands.train_policy", "env steps per second (look table, random allowed actions)"),
    "render": ("agents.commands.render", "sonar simulator frames per second (one thread)"),
    "scale": ("agents.commands.synthetic", "make-synthetic frames/s: one process, Ray on 1 and 2 workers"),
}
"""``bench`` target -> (module that registers it, one-line help)."""


def _add(subparsers: argparse._SubParsersAction, table: dict, selected: str | None, hook: str) -> None:
    """Register the selected entry through its module; every other entry only as a name and help."""
    module_name = table[selected][0] if selected in table else None
    if module_name is not None:
        getattr(importlib.import_module(module_name), hook)(subparsers)
    for name, (_, help_text) in table.items():
        if name not in subparsers.choices:
            subparsers.add_parser(name, help=help_text)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser, with the full flags of the command (and bench target) named in ``argv``."""
    positional = [a for a in argv if not a.startswith("-")]
    command = positional[0] if positional else None
    parser = argparse.ArgumentParser(
        prog="active-fls", description="Active multi-view target recognition with forward-looking sonar.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = commands.add_parser("bench", help="measure speed (one thread, after warm-up)")
    targets = bench.add_subparsers(dest="target", required=True, metavar="TARGET")
    _add(targets, BENCH_TARGETS, positional[1] if command == "bench" and len(positional) > 1 else None,
         "register_bench")
    _add(commands, COMMANDS, command, "register")
    for subparser in (*commands.choices.values(), *targets.choices.values()):
        subparser.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    if not hasattr(args, "func"):
        build_parser(argv).parse_args([*argv, "--help"])
    from models.errors import ActiveFLSError

    try:
        return int(args.func(args) or 0)
    except (ActiveFLSError, OSError, ValueError) as error:
        name = " ".join(filter(None, (args.command, getattr(args, "target", None))))
        print(f"active-fls {name}: error: {_describe(error)}", file=sys.stderr)
        return 2


def _describe(error: Exception) -> str:
    """The message of an error, with the OS's terse path errors spelt out."""
    if isinstance(error, FileExistsError) and error.filename:
        return f"{error.filename} is a file where a folder is needed (choose another path)"
    if isinstance(error, NotADirectoryError) and error.filename:
        return f"{error.filename}: part of this path is a file, not a folder (choose another path)"
    if isinstance(error, PermissionError) and error.filename:
        return f"no permission to write {error.filename}"
    return str(error)


if __name__ == "__main__":
    sys.exit(main())
