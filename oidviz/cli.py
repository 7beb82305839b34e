"""The ``oidviz`` command line: one sub-command per module in :mod:`oidviz.commands`.

Each command module defines ``register(subparsers)``, which adds its parser and sets
``func`` (a callable taking the parsed namespace and returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Order here is the order in ``oidviz --help``.
COMMAND_MODULES = (
    "oidviz.commands.microquad",
    "oidviz.commands.analyze",
    "oidviz.commands.sweep",
    "oidviz.commands.generate",
    "oidviz.commands.qs_model",
    "oidviz.commands.serve",
    "oidviz.commands.render",
    "oidviz.commands.track",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="oidviz",
        description="Optimal identification: what a feedback controller optimises "
        "(Faruque et al. 2018).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from oidviz.blas import limit_process

    limit_process()  # small matrices: BLAS threads only cost time (oidviz.blas)
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:
        # User-facing errors name the argument or file; no traceback for bad input.
        print(f"oidviz {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
