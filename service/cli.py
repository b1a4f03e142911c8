"""The ``layertm`` command line: one sub-command per module in ``service.commands``.

Each module in ``service/commands/`` defines ``register(subparsers) -> None``, which adds its
sub-parser and sets ``handler=<function(args) -> int>`` as its default. The handlers stand on
:mod:`service.operations`, the layer the HTTP service uses too. User errors go to stderr with
exit code 2 (an interrupt: 130); results go to stdout.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from service import commands

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The ``layertm`` parser, one sub-parser per module of ``service.commands``."""
    parser = argparse.ArgumentParser(
        prog="layertm",
        description=(
            "Turn a physical layer stack (rough dielectric coats, Henyey-Greenstein media, a "
            "conductor base) into an energy-correct GGX lobe mixture, and export it to USD and "
            "MaterialX."
        ),
        epilog="Run 'layertm COMMAND --help' for the options of one command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        importlib.import_module(f"service.commands.{info.name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``layertm`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2); main() always returns
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    try:
        return int(args.handler(args))
    except KeyboardInterrupt:
        print("layertm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
