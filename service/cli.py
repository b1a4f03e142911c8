"""The ``layertm`` command line: one sub-command per module in ``service.commands``.

Each module in ``service/commands/`` defines ``register(subparsers) -> None``, which adds its
sub-parser and sets ``handler=<function(args) -> int>`` as its default. The handlers stand on
:mod:`service.operations`, the layer the HTTP service uses too. User errors go to stderr with
exit code 2 (an interrupt: 130); results go to stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

from service import commands

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line usage error: ``layertm lobes: error: argument --theta: ...
    (see 'layertm lobes --help')`` on stderr, exit 2 (argparse's default prints the whole usage
    first, several lines that bury the one that names the problem)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``layertm`` parser, one sub-parser per module of ``service.commands``."""
    parser = _Parser(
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
    """Run ``layertm`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit code.

    Never a traceback for the user's doing: usage errors are one line and exit 2 (see
    :class:`_Parser` and :func:`service.commands._common.cli_command`); Ctrl-C at any point
    (imports included) is ``layertm: interrupted`` and exit 130; a reader that closed stdout
    (``| head -c1``) or a closed stdout (``>&-``) ends the command quietly.
    """
    _ensure_streams()
    try:
        code = _run(argv)
        sys.stdout.flush()
        return code
    except KeyboardInterrupt:
        print("layertm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _discard_stdout(0)


def _run(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2); main() always returns
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    return int(args.handler(args))


def _ensure_streams() -> None:
    """A closed stdout or stderr (``>&-``) is None in Python: write to the null device instead."""
    if sys.stdout is None:
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (lives as long as the process)
    if sys.stderr is None:
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115 (lives as long as the process)


def _discard_stdout(code: int) -> int:
    """After a broken pipe: point stdout at the null device, so that the interpreter's own flush
    at exit does not print ``Exception ignored ... BrokenPipeError`` (the Python docs' recipe)."""
    # No file descriptor: stdout was replaced (as in tests); nothing to redirect.
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return code


if __name__ == "__main__":
    sys.exit(main())
