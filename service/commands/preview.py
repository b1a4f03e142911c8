"""``layertm preview STACK.json -o PREVIEW.png [--size 512] [--light THETA,PHI] [--env uniform|sky]
[--model tmx|tm6|belcour]``.

Renders a sphere with the model's BRDF (left) and with the exported lobe network (right), under a
directional light plus an environment importance-sampled through the model's ``sample``/``pdf``.
"""

from __future__ import annotations

import argparse
import sys

from service.commands._common import (
    CLIError,
    add_stack_argument,
    cli_command,
    direction_pair,
    load_stack,
    positive_int,
)
from service.operations.defaults import (
    ANALYTIC_MODELS,
    DEFAULT_MAX_LOBES,
    DEFAULT_MODEL,
    DEFAULT_SEED,
    PREVIEW_ENV,
    PREVIEW_LIGHT,
    PREVIEW_SIZE,
    PREVIEW_SPP,
)
from service.operations.preview import ENVIRONMENTS, preview

__all__ = ["register", "run"]

#: Largest ``--size`` (pixels): a bound on the memory of one picture, not a quality limit.
MAX_SIZE = 4096


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "preview",
        help="render a preview sphere of a stack (model and exported network side by side)",
        description="Render a sphere lit by a directional light and an environment, with the "
        "model's BRDF on the left and the exported MaterialX lobe network on the right, so the "
        "cost of the fit is visible. Environment light is importance-sampled through the "
        "model's own sample/pdf with a fixed number of samples per pixel (seeded).",
        epilog="example: layertm preview examples/dusty_gold.json -o dusty_gold.png --size 256",
    )
    add_stack_argument(p)
    p.add_argument("-o", "--output", required=True, metavar="PREVIEW.png", help="PNG to write")
    p.add_argument("--size", type=positive_int, default=PREVIEW_SIZE,
                   help=f"sphere size in pixels ({PREVIEW_SIZE})")
    p.add_argument(
        "--light",
        type=direction_pair,
        default=PREVIEW_LIGHT,
        metavar="THETA,PHI",
        help="directional light: THETA from the view axis, PHI counter-clockwise from the "
        "right in the image plane, degrees (default {:g},{:g}: upper left)".format(*PREVIEW_LIGHT),
    )
    p.add_argument("--no-light", action="store_true", help="environment light only")
    p.add_argument("--env", choices=ENVIRONMENTS, default=PREVIEW_ENV,
                   help="environment: uniform (white furnace) or sky (default)")
    p.add_argument("--spp", type=positive_int, default=PREVIEW_SPP,
                   help=f"environment samples per pixel (default {PREVIEW_SPP})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"seed of the samples (default {DEFAULT_SEED})")
    p.add_argument("--model", choices=list(ANALYTIC_MODELS), default=DEFAULT_MODEL,
                   help=f"model rendered on the left, and fitted for the network on the right "
                   f"(default {DEFAULT_MODEL})")
    p.add_argument("--max-lobes", type=positive_int, default=DEFAULT_MAX_LOBES,
                   help=f"lobes of the exported network (default {DEFAULT_MAX_LOBES})")
    p.add_argument("--model-only", action="store_true",
                   help="render only the model's sphere, not the exported network")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    from usd_export import write_atomic

    if args.size > MAX_SIZE:
        raise CLIError(f"--size: at most {MAX_SIZE}, got {args.size}")
    if not str(args.output).lower().endswith(".png"):
        raise CLIError(f"-o/--output: must name a .png file, got {args.output}")
    stack = load_stack(args.stack, model=args.model)
    png, img = preview(
        stack,
        size=args.size,
        light=None if args.no_light else args.light,
        env=args.env,
        spp=args.spp,
        seed=args.seed,
        model=args.model,
        network=not args.model_only,
        max_lobes=args.max_lobes,
    )
    write_atomic(args.output, png)
    st = img.stats
    print(
        f"wrote {args.output}: {st.pixels} pixels x {st.samples_per_pixel} samples in "
        f"{st.total_s:.2f} s ({100 * st.brdf_share:.0f}% in the BRDF)",
        file=sys.stderr,
    )
    return 0
