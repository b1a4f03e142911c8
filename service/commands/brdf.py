"""``layertm brdf STACK.json --theta-i 30 --wo 40,180 60,0
[--model tmx|tm6|belcour|angular|mc] [--json]``.

wi = (sin ti, 0, cos ti) and wo = (sin to cos po, sin to sin po, cos to): phi 180 is the mirror
side, phi 0 the retro-reflection side. f is the BRDF without cosines; ``angular`` (the
noise-free angular solution, seconds to set up per stack, with a progress bar) and ``mc`` leave
out a smooth top's mirror reflection (a delta).

JSON: the document of :func:`service.operations.brdf.brdf_json`: ``{"model": "tmx",
"theta_i_deg": 30, "wo_deg": [[40, 180], [60, 0]], "f": [[r, g, b], ...]}``; for ``--model mc``
also ``"stderr"``, ``"samples"`` and ``"seed"``.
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
    direction_pair,
    load_stack,
    mc_progress,
    model_note,
    stack_title,
    write_json,
)
from service.operations.brdf import brdf_json

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "brdf",
        help="BRDF values f(wi, wo) of a stack per channel",
        description="BRDF f(wi, wo) (no cosine factor) per channel. wi lies in the xz plane at "
        "theta_i; each wo is THETA,PHI in degrees (phi 180: mirror side, phi 0: retro side). "
        "--model angular is the noise-free reference solution (a few seconds per new stack); "
        "angular and mc leave out a smooth top's mirror reflection (a delta).",
    )
    add_stack_argument(p)
    p.add_argument(
        "--theta-i", type=angle, required=True, metavar="DEG", help="incidence angle in degrees"
    )
    p.add_argument(
        "--wo",
        type=direction_pair,
        nargs="+",
        required=True,
        metavar="THETA,PHI",
        help="outgoing directions, each THETA,PHI in degrees",
    )
    add_model_arguments(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    stack = load_stack(args.stack, model=args.model)
    with mc_progress(f"{args.model} brdf", args.quiet) as bar:  # mc's walks, angular's set-up
        data = brdf_json(
            stack, args.theta_i, args.wo, args.model, args.samples, args.seed, progress=bar
        )
    if args.json:
        write_json(data)
        return 0
    table = channel_table(["theta_o", "phi_o"], data["wo_deg"], "f", data["f"], data.get("stderr"))
    title = (
        f"{stack_title(stack, args.stack)}: BRDF f(wi, wo) [1/sr] at theta_i = "
        f"{data['theta_i_deg']} deg ({model_note(args)})"
    )
    sys.stdout.write(title + "\n" + table + "\n")
    return 0
