"""``layertm lobes STACK.json --theta 30 [--model tmx|tm6|belcour] [--json]``: the GGX lobe
mixture of a stack (default model tmx).

JSON: the object of :func:`service.operations.lobes.lobes_json` for one angle; with several
angles, a list of such objects, one per angle.
"""

from __future__ import annotations

import argparse
import sys

from service.commands._common import (
    add_model_arguments,
    add_stack_argument,
    angle,
    cli_command,
    format_table,
    load_stack,
    stack_title,
    write_json,
)
from service.operations.defaults import ANALYTIC_MODELS
from service.operations.lobes import lobes_json

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "lobes",
        help="the GGX lobe mixture of a stack at given incidence angles",
        description="Print the lobes (energy per channel, GGX alpha, mirror or retro-reflective, "
        "source flux and component) and the directional albedo of a stack.",
    )
    add_stack_argument(p)
    p.add_argument(
        "--theta",
        type=angle,
        nargs="+",
        default=[0.0],
        metavar="DEG",
        help="incidence angle(s) from the normal, in degrees (default 0)",
    )
    add_model_arguments(p, ANALYTIC_MODELS, mc=False)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    stack = load_stack(args.stack, model=args.model)
    data = lobes_json(stack, list(args.theta), args.model)
    if args.json:
        write_json(data[0] if len(data) == 1 else data)
        return 0
    kinds = [c.kind for c in stack.components()]
    blocks = []
    for item in data:
        rows = []
        for j, lobe in enumerate(item["lobes"]):
            c = lobe["component"]
            kind = kinds[c] if 0 <= c < len(kinds) else "?"
            rows.append(
                [j, lobe["flux"], f"{c} ({kind})", "retro" if lobe["retro"] else "mirror",
                 lobe["alpha"], *lobe["weight"]]
            )
        rows.append(["", "albedo", "", "", "", *item["albedo"]])
        header = (
            f"{stack_title(stack, args.stack)}: {args.model} lobes at theta_i = "
            f"{item['theta_deg']} deg"
        )
        table = format_table(
            ["lobe", "flux", "component", "centre", "alpha", "weight R", "weight G", "weight B"],
            rows,
        )
        blocks.append(f"{header}\n{table}")
    sys.stdout.write("\n\n".join(blocks) + "\n")
    return 0
