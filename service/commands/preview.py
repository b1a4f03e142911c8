"""``layertm preview STACK.json -o PREVIEW.png [--size 512] [--light THETA,PHI] [--env uniform|sky]
[--model tmx|tm6|belcour]``.

Renders a sphere with the model's BRDF (left) and with the exported lobe network (right), under a
directional light plus an environment importance-sampled through the model's ``sample``/``pdf``.
"""

from __future__ import annotations

import argparse
import sys

from service import pictures
from service.commands._common import (
    ANALYTIC_MODELS,
    DEFAULT_MODEL,
    CLIError,
    add_stack_argument,
    cli_command,
    direction_pair,
    load_stack,
    positive_int,
)

__all__ = ["register"]

MAX_SIZE = 4096


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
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
    p.add_argument("--size", type=positive_int, default=512, help="sphere size in pixels (512)")
    p.add_argument(
        "--light",
        type=direction_pair,
        default=(45.0, 135.0),
        metavar="THETA,PHI",
        help="directional light: THETA from the view axis, PHI counter-clockwise from the "
        "right in the image plane, degrees (default 45,135: upper left)",
    )
    p.add_argument("--no-light", action="store_true", help="environment light only")
    p.add_argument("--env", choices=pictures.ENVIRONMENTS, default="sky",
                   help="environment: uniform (white furnace) or sky (default)")
    p.add_argument("--spp", type=positive_int, default=64,
                   help="environment samples per pixel (default 64)")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    p.add_argument("--model", choices=list(ANALYTIC_MODELS), default=DEFAULT_MODEL,
                   help=f"model rendered on the left, and fitted for the network on the right "
                   f"(default {DEFAULT_MODEL})")
    p.add_argument("--max-lobes", type=positive_int, default=8,
                   help="lobes of the exported network (default 8)")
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
    network = None if args.model_only else pictures.exported_network(
        stack, max_lobes=args.max_lobes, model=args.model)
    png, img = pictures.preview_png(
        stack,
        size=args.size,
        light=None if args.no_light else args.light,
        env=args.env,
        spp=args.spp,
        seed=args.seed,
        model=args.model,
        network=network,
    )
    write_atomic(args.output, png)
    st = img.stats
    print(
        f"wrote {args.output}: {st.pixels} pixels x {st.samples_per_pixel} samples in "
        f"{st.total_s:.2f} s ({100 * st.brdf_share:.0f}% in the BRDF)",
        file=sys.stderr,
    )
    return 0
