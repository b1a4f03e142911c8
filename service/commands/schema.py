"""``layertm schema``: print the JSON Schema of a stack (generated from the pydantic model)."""

from __future__ import annotations

import argparse
import json
import sys

from service.commands._common import cli_command
from service.operations.stack_schema import stack_schema

__all__ = ["register"]

#: Largest ``--indent``: a readable bound (a huge indent would build a huge string).
MAX_INDENT = 16


def _indent(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value <= MAX_INDENT:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_INDENT}], got {value}")
    return value


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "schema",
        help="print the JSON Schema of a stack file",
        description="Print the JSON Schema of the stack format, generated from service.schema.",
    )
    p.add_argument("--indent", type=_indent, default=2, metavar="N",
                   help=f"indentation, 0 to {MAX_INDENT} (default 2; 0 = compact)")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    schema = stack_schema()
    indent = args.indent if args.indent > 0 else None
    sys.stdout.write(json.dumps(schema, indent=indent) + "\n")
    return 0
