"""``layertm albedo STACK.json --theta 0 30 60 75 [--model tmx|tm6|belcour|mc] [--json]``.

JSON: the document of :func:`service.operations.albedo.albedo_json`: ``{"model": "tmx",
"theta_deg": [...], "albedo": [[r, g, b], ...]}``; for ``--model mc`` also ``"stderr"`` (same
shape: one standard error per value), ``"samples"`` and ``"seed"``.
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
    mc_progress,
    stack_title,
    write_json,
)
from service.operations.albedo import albedo_json
from service.operations.defaults import DEFAULT_MODEL

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "albedo",
        help="directional albedo of a stack per channel",
        description="Directional albedo (hemispherical reflectance for light incident at theta) "
        f"per channel, from an analytic model ({DEFAULT_MODEL}, the default, tm6 or belcour) or "
        "the Monte Carlo reference (mc).",
    )
    add_stack_argument(p)
    p.add_argument(
        "--theta",
        type=angle,
        nargs="+",
        default=[0.0, 30.0, 60.0, 75.0],
        metavar="DEG",
        help="incidence angle(s) from the normal, in degrees (default 0 30 60 75)",
    )
    add_model_arguments(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    stack = load_stack(args.stack, model=args.model)
    with mc_progress("mc albedo", args.quiet) as bar:
        data = albedo_json(stack, args.theta, args.model, args.samples, args.seed, progress=bar)
    if args.json:
        write_json(data)
        return 0
    n_c = len(data["albedo"][0])
    channels = "RGB" if n_c == 3 else [str(c) for c in range(n_c)]
    headers = ["theta_deg", *[f"albedo {c}" for c in channels]]
    if "stderr" in data:
        headers += [f"stderr {c}" for c in channels]
    rows = []
    for i, theta in enumerate(data["theta_deg"]):
        row = [theta, *data["albedo"][i]]
        if "stderr" in data:
            row += data["stderr"][i]
        rows.append(row)
    title = f"{stack_title(stack, args.stack)}: directional albedo ({args.model}"
    title += f", {args.samples} samples, seed {args.seed})" if args.model == "mc" else ")"
    sys.stdout.write(title + "\n" + format_table(headers, rows) + "\n")
    return 0
