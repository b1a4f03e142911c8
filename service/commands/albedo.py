"""``layertm albedo STACK.json --theta 0 30 60 75 [--model tmx|tm6|belcour|angular|mc]
[--json]``.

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
    channel_table,
    cli_command,
    load_stack,
    mc_progress,
    model_note,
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
        f"per channel, from an analytic model ({DEFAULT_MODEL}, the default, tm6 or belcour), "
        "the noise-free angular solution (angular: a few seconds per new stack) or the Monte "
        "Carlo reference (mc).",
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
    with mc_progress(f"{args.model} albedo", args.quiet) as bar:  # mc's walks, angular's set-up
        data = albedo_json(stack, args.theta, args.model, args.samples, args.seed, progress=bar)
    if args.json:
        write_json(data)
        return 0
    keys = [[theta] for theta in data["theta_deg"]]
    table = channel_table(["theta_deg"], keys, "albedo", data["albedo"], data.get("stderr"))
    title = f"{stack_title(stack, args.stack)}: directional albedo ({model_note(args)})"
    sys.stdout.write(title + "\n" + table + "\n")
    return 0
