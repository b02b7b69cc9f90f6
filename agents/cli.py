"""The ``active-fls`` command line.

Each command lives in its own module under ``agents/commands`` and exposes
``register(subparsers)``; a module may also expose ``register_bench(bench_subparsers)`` to add a
target to ``active-fls bench``. The parser's ``func`` gets the parsed namespace and returns the
exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = [
    "agents.commands.data",
    "agents.commands.cnn",
    "agents.commands.perception_bench",
    "agents.commands.train_policy",
    "agents.commands.evaluate",
    "agents.commands.episode",
    "agents.commands.render",
    "agents.commands.synthetic",
    "agents.commands.experiment",
    "agents.commands.demo",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="active-fls", description="Active multi-view target recognition with forward-looking sonar.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = commands.add_parser("bench", help="measure speed (one thread, after warm-up)")
    bench_targets = bench.add_subparsers(dest="target", required=True, metavar="TARGET")
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        if hasattr(module, "register"):
            module.register(commands)
        if hasattr(module, "register_bench"):
            module.register_bench(bench_targets)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError) as error:
        print(f"active-fls {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
