"""``layertm lobes STACK.json --theta 30 [--model tmx|tm6|belcour] [--json]``: the GGX lobe
mixture of a stack (default model tmx).

JSON (one angle): ``{"theta_deg": 30, "lobes": [{"weight": [r, g, b], "alpha": a,
"retro": false, "flux": "primary", "component": k}, ...], "albedo": [r, g, b]}``; with several
angles, a list of such objects, one per angle.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

import tm_core
from service.commands._common import (
    ANALYTIC_MODELS,
    DEFAULT_MODEL,
    add_model_arguments,
    add_stack_argument,
    angle,
    cli_command,
    format_table,
    load_stack,
    number,
    stack_title,
    write_json,
)

__all__ = ["lobes_json", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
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


def lobes_json(
    stack: tm_core.Stack, theta_deg: list[float], model: str = DEFAULT_MODEL
) -> list[dict[str, Any]]:
    """One ``{"theta_deg", "lobes", "albedo"}`` object per incidence angle."""
    mu = np.cos(np.radians(theta_deg))
    result = tm_core.lobes(stack, mu, model=model)
    albedo = tm_core.albedo(stack, mu, model=model)
    out = []
    for i, theta in enumerate(theta_deg):
        out.append(
            {
                "theta_deg": number(theta),
                "lobes": [
                    {
                        "weight": result.energy[i, j].tolist(),
                        "alpha": float(result.alpha[i, j]),
                        "retro": bool(result.retro[j]),
                        "flux": str(result.flux[j]),
                        "component": int(result.component[j]),
                    }
                    for j in range(result.n_lobes)
                ],
                "albedo": albedo[i].tolist(),
            }
        )
    return out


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
