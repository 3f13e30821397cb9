"""The ``prosim`` command.

Thin: each subcommand lives in its own module under :mod:`prosim.cli.commands` and defines

.. code-block:: python

    def register(subparsers: argparse._SubParsersAction) -> None:
        parser = subparsers.add_parser("name", help="...", description="...")
        parser.add_argument(...)
        parser.set_defaults(func=run)

    def run(args: argparse.Namespace) -> int: ...   # exit code

Modules are discovered automatically, so adding a command touches no shared file. A
:class:`prosim.errors.ProsimError` becomes one line on stderr and exit code 2 (``--debug`` shows the
traceback).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from prosim import __version__
from prosim.errors import ProsimError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="prosim", description="Promptable closed-loop traffic simulation (ProSim)."
    )
    parser.add_argument("--version", action="version", version=f"prosim {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    from prosim.cli import commands

    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"prosim.cli.commands.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    logging.basicConfig(
        level=logging.DEBUG if debug else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        try:
            return int(args.func(args) or 0)
        finally:
            from prosim.utils.logonce import log_counted_summary

            log_counted_summary()  # per-scene warnings: one line each with its count
    except ProsimError as err:
        if debug:
            raise
        print(f"prosim {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the environment, not the input: a full disk, a read-only folder, ...
        if debug:
            raise
        where = f"{err.filename}: " if err.filename else ""
        print(f"prosim {args.command}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"prosim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
