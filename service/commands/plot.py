"""``layertm plot STACK.json -o LOBES.png [--model tmx|tm6|belcour] [--compare tm6,belcour,mc]``:
lobe slices and albedo."""

from __future__ import annotations

import argparse

from service import pictures
from service.commands._common import (
    ANALYTIC_MODELS,
    DEFAULT_MODEL,
    CLIError,
    add_stack_argument,
    cli_command,
    load_stack,
    mc_progress,
    positive_int,
)

__all__ = ["register"]


def _models(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in pictures.COMPARE_MODELS]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown model {bad[0]!r}; choose from {', '.join(pictures.COMPARE_MODELS)}")
    return names


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "plot",
        help="plot in-plane BRDF slices and albedo of a stack",
        description="In-plane BRDF slices (f cos theta_o) at theta_i = 0, 30 and 60 degrees for "
        f"the model (--model, default {DEFAULT_MODEL}) and its exported lobe network, and albedo "
        "against the incidence angle; --compare overlays other analytic models and/or the "
        "Monte Carlo reference (mc, with error bars).",
        epilog="example: layertm plot examples/dusty_gold.json -o lobes.png --compare tm6,mc",
    )
    add_stack_argument(p)
    p.add_argument("-o", "--output", required=True, metavar="LOBES.png", help="PNG to write")
    p.add_argument("--model", choices=list(ANALYTIC_MODELS), default=DEFAULT_MODEL,
                   help=f"model plotted and fitted for the exported network (default "
                   f"{DEFAULT_MODEL})")
    p.add_argument("--compare", type=_models, default=(), metavar="MODELS",
                   help="comma-separated models to overlay: "
                   f"{', '.join(pictures.COMPARE_MODELS)}")
    p.add_argument("--samples", type=positive_int, default=20_000,
                   help="Monte Carlo walks per point for --compare mc (default 20000)")
    p.add_argument("--seed", type=int, default=0, help="Monte Carlo seed (default 0)")
    p.add_argument("--max-lobes", type=positive_int, default=8,
                   help="lobes of the exported network (default 8)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    from usd_export import write_atomic

    if not str(args.output).lower().endswith(".png"):
        raise CLIError(f"-o/--output: must name a .png file, got {args.output}")
    stack = load_stack(args.stack, model=args.model)
    network = pictures.exported_network(stack, max_lobes=args.max_lobes, model=args.model)
    compare = tuple(m for m in args.compare if m != args.model)  # the model is drawn already
    with mc_progress("plot", quiet=args.quiet) as bar:
        png = pictures.plot_png(stack, model=args.model, network=network, compare=compare,
                                mc_samples=args.samples, seed=args.seed, progress=bar)
    write_atomic(args.output, png)
    return 0
