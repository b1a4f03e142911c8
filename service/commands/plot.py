"""``layertm plot STACK.json -o LOBES.png [--model tmx|tm6|belcour] [--compare tm6,belcour,mc]``:
lobe slices and albedo."""

from __future__ import annotations

import argparse

from service.commands._common import (
    CLIError,
    add_stack_argument,
    check_output_path,
    cli_command,
    load_stack,
    mc_progress,
    positive_int,
)
from service.operations.defaults import (
    ANALYTIC_MODELS,
    DEFAULT_MAX_LOBES,
    DEFAULT_MODEL,
    DEFAULT_SEED,
    PLOT_SAMPLES,
)
from service.operations.plot import COMPARE_MODELS, plot

__all__ = ["register", "run"]


def _models(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in COMPARE_MODELS]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown model {bad[0]!r}; choose from {', '.join(COMPARE_MODELS)}")
    return names


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "plot",
        help="plot in-plane BRDF slices and albedo of a stack",
        description="In-plane BRDF slices (f cos theta_o in 1/sr against theta_o; theta_o > 0 is "
        "the mirror side, as in the validation report) at theta_i = 0, 30 and 60 degrees for "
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
                   f"{', '.join(COMPARE_MODELS)}")
    p.add_argument("--samples", type=positive_int, default=PLOT_SAMPLES,
                   help=f"Monte Carlo walks per point for --compare mc (default {PLOT_SAMPLES})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"Monte Carlo seed (default {DEFAULT_SEED})")
    p.add_argument("--max-lobes", type=positive_int, default=DEFAULT_MAX_LOBES,
                   help=f"lobes of the exported network (default {DEFAULT_MAX_LOBES})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    from usd_export import write_atomic

    if not str(args.output).lower().endswith(".png"):
        raise CLIError(f"-o/--output: must name a .png file, got {args.output}")
    check_output_path(args.output)
    stack = load_stack(args.stack, model=args.model)
    with mc_progress("plot", quiet=args.quiet) as bar:
        png = plot(stack, model=args.model, compare=args.compare, max_lobes=args.max_lobes,
                   samples=args.samples, seed=args.seed, progress=bar)
    write_atomic(args.output, png)
    return 0
