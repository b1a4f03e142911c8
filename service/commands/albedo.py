"""``layertm albedo STACK.json --theta 0 30 60 75 [--model tmx|tm6|belcour|mc] [--json]``.

JSON: ``{"model": "tmx", "theta_deg": [...], "albedo": [[r, g, b], ...]}``; for ``--model mc``
also ``"stderr"`` (same shape: one standard error per value), ``"samples"`` and ``"seed"``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import sys
from typing import Any

import numpy as np

import tm_core
from service.commands._common import (
    DEFAULT_MODEL,
    add_model_arguments,
    add_stack_argument,
    angle,
    cli_command,
    format_table,
    load_stack,
    mc_progress,
    number,
    stack_title,
    write_json,
)

__all__ = ["albedo_json", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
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


def albedo_json(
    stack: tm_core.Stack,
    theta_deg: list[float],
    model: str = DEFAULT_MODEL,
    samples: int = 100_000,
    seed: int = 0,
    quiet: bool = False,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """The albedo document for ``theta_deg``; ``stderr``/``samples``/``seed`` only for mc.

    ``progress`` replaces the stderr progress bar of an mc run (the HTTP service passes a
    deadline through it).
    """
    mu = np.cos(np.radians(theta_deg))
    out: dict[str, Any] = {"model": model, "theta_deg": [number(t) for t in theta_deg]}
    if model == "mc":
        from tm_core import mc

        if progress is not None:
            est = mc.albedo(stack, mu, n_samples=samples, seed=seed, progress=progress)
        else:
            with mc_progress("mc albedo", quiet) as bar:
                est = mc.albedo(stack, mu, n_samples=samples, seed=seed, progress=bar)
        out["albedo"] = np.asarray(est.value).tolist()
        out["stderr"] = np.asarray(est.stderr).tolist()
        out["samples"] = samples
        out["seed"] = seed
    else:
        out["albedo"] = np.asarray(tm_core.albedo(stack, mu, model=model)).tolist()
    return out


@cli_command
def run(args: argparse.Namespace) -> int:
    stack = load_stack(args.stack, model=args.model)
    data = albedo_json(stack, list(args.theta), args.model, args.samples, args.seed, args.quiet)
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
