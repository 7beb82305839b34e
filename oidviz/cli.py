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
    """The ``oidviz`` argument parser with every subcommand of :data:`COMMAND_MODULES`.

    Returns
    -------
    argparse.ArgumentParser
        The parser; each subcommand's parser sets ``func`` (its ``run``), and the chosen
        subcommand's name is stored as ``command``.
    """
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
    """Run the ``oidviz`` command line and return its exit code.

    Bad input does not raise: a ``ValueError`` or ``OSError`` from the command (which names
    the option or file) is printed as ``oidviz <command>: error: <message>`` on stderr, and
    the exit code is 2, without a traceback.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name; None reads ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code: the command's own (0 on success, 1 when it finished but reported a
        failure, such as a trial or shard that failed), 2 for bad input or when no command
        is given (the help is printed). Unparseable arguments exit 2, and ``--help`` 0,
        through argparse's ``SystemExit``.
    """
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
