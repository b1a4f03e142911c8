"""``layertm preview STACK.json|OUT/|MATERIAL.mtlx -o PREVIEW.png [--size N]
[--light THETA,PHI] [--env studio|sky|uniform] [--spp N] [--exposure STOPS]
[--model tmx|tm6|belcour] [--quiet]``.

A stack: renders a sphere with the model's BRDF (left) and with the exported lobe network
(right): by default every lobe shaded with its albedo and the environment pre-filtered over its
spread (noise-free, well under a second); ``--spp N`` renders the Monte Carlo reference instead,
with N samples per pixel drawn through the model's ``sample``/``pdf``.

A baked material (``layertm bake``'s folder OUT/, or a ``.mtlx`` file): one UV sphere (u around
the equator, v pole to pole, the seam at the back) whose every pixel is shaded with the network
at its (u, v), read back from the files as a MaterialX renderer reads them; filtered, or
``--spp N`` sampled from each pixel's own leaves; a directional light is f cos of each pixel's
network.

Pixels go through OpenColorIO's ACES 1.0 SDR view (:mod:`service.look`). A progress bar
appears on stderr after a second.
"""

from __future__ import annotations

import argparse
import sys

from service.commands._common import (
    CLIError,
    check_output_path,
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
)
from service.operations.preview import (
    ENVIRONMENTS,
    EXPOSURE,
    is_baked_path,
    preview,
    preview_baked,
)
from service.progress import ProgressBar

__all__ = ["register", "run"]

#: Largest ``--size`` (pixels): a bound on the memory of one picture, not a quality limit.
MAX_SIZE = 4096
#: Smallest ``--size`` of a picture (the renderer's own limit).
MIN_SIZE = 8
#: Seconds before the progress bar appears (quick renders print nothing).
PROGRESS_DELAY = 1.0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "preview",
        help="render a preview sphere of a stack (model and exported network side by side) "
        "or of a baked material (layertm bake's folder)",
        description="Render a sphere in a studio (softboxes over a grey cyclorama; or the old "
        "sky / uniform environments with a directional light), with the model's BRDF on the "
        "left and the exported MaterialX lobe network on the right, so the cost of the fit is "
        "visible. By default each lobe is shaded with its exact albedo and the environment "
        "pre-filtered over its spread (no noise); --spp N renders the Monte Carlo reference "
        "instead. Given a bake's folder OUT/ (or a .mtlx file) instead of a stack, renders one "
        "UV-mapped sphere (u around the equator, v pole to pole, the seam at the back) whose "
        "every pixel is shaded with the baked network at its (u, v), the maps looked up as "
        "MaterialX's image node does (--spp N samples each pixel's own leaves; no --model, "
        "--max-lobes). Pixels "
        "go through OpenColorIO's ACES 1.0 SDR view transform.",
        epilog="examples: layertm preview examples/dusty_gold.json -o dusty_gold.png; "
        "layertm bake examples/textured/dusty_gold_textured.json -o out/ && "
        "layertm preview out/ -o out.png",
    )
    p.add_argument("stack", metavar="STACK.json|OUT/",
                   help="stack file (JSON; '-' for stdin), or a baked material: the folder "
                   "layertm bake wrote (or its material.mtlx)")
    p.add_argument("-o", "--output", required=True, metavar="PREVIEW.png", help="PNG to write")
    p.add_argument("--size", type=positive_int, default=PREVIEW_SIZE,
                   help=f"sphere size in pixels ({PREVIEW_SIZE})")
    p.add_argument(
        "--light",
        type=direction_pair,
        default=PREVIEW_LIGHT,
        metavar="THETA,PHI",
        help="the studio's key softbox, or the directional light of sky/uniform: THETA from the "
        "view axis, PHI counter-clockwise from the right in the image plane, degrees "
        "(default {:g},{:g}: upper left)".format(*PREVIEW_LIGHT),
    )
    p.add_argument("--no-light", action="store_true",
                   help="no key softbox / directional light: environment only")
    p.add_argument("--env", choices=ENVIRONMENTS, default=PREVIEW_ENV,
                   help=f"environment: studio (softboxes), sky, or uniform (white furnace) "
                   f"(default {PREVIEW_ENV})")
    p.add_argument("--spp", type=positive_int, default=None,
                   help="render the Monte Carlo reference with SPP environment samples per pixel "
                   "(slow: seconds per 16 samples at 256 px) instead of the filtered render")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"seed of the --spp samples (default {DEFAULT_SEED})")
    p.add_argument("--exposure", type=float, default=EXPOSURE, metavar="STOPS",
                   help=f"exposure before the view transform, in stops (default {EXPOSURE:g})")
    p.add_argument("--model", choices=list(ANALYTIC_MODELS), default=DEFAULT_MODEL,
                   help=f"model rendered on the left, and fitted for the network on the right "
                   f"(default {DEFAULT_MODEL})")
    p.add_argument("--max-lobes", type=positive_int, default=DEFAULT_MAX_LOBES,
                   help=f"lobes of the exported network (default {DEFAULT_MAX_LOBES})")
    p.add_argument("--model-only", action="store_true",
                   help="render only the model's sphere, not the exported network")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run)


@cli_command
def run(args: argparse.Namespace) -> int:
    from usd_export import write_atomic

    if args.size > MAX_SIZE:
        raise CLIError(f"--size: at most {MAX_SIZE}, got {args.size}")
    if not str(args.output).lower().endswith(".png"):
        raise CLIError(f"-o/--output: must name a .png file, got {args.output}")
    check_output_path(args.output)
    if args.stack != "-" and is_baked_path(args.stack):
        return _run_baked(args)
    stack = load_stack(args.stack, model=args.model)
    with ProgressBar("preview", enabled=not args.quiet, delay=PROGRESS_DELAY) as bar:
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
            exposure=args.exposure,
            progress=bar,
        )
    write_atomic(args.output, png)
    st = img.stats
    how = "filtered" if st.method == "filtered" else f"x {st.samples_per_pixel} samples"
    print(
        f"wrote {args.output}: {st.pixels} pixels {how} in {st.total_s:.2f} s "
        f"({100 * st.brdf_share:.0f}% in the model's lobes and BRDF)",
        file=sys.stderr,
    )
    return 0


def _run_baked(args: argparse.Namespace) -> int:
    """``layertm preview OUT/``: the baked material's sphere (options of the stack's preview
    that do not apply are refused by name)."""
    from usd_export import write_atomic
    from usd_export.bake.read import BakedError

    for given, option in ((args.model != DEFAULT_MODEL, "--model"),
                          (args.max_lobes != DEFAULT_MAX_LOBES, "--max-lobes"),
                          (args.model_only, "--model-only")):
        if given:
            raise CLIError(f"{option}: does not apply to a baked material ({args.stack}: its "
                           "network is read from its files)")
    if args.size < MIN_SIZE:
        raise CLIError(f"--size: at least {MIN_SIZE}, got {args.size}")
    light = None if args.no_light else args.light
    try:
        with ProgressBar("preview", enabled=not args.quiet, delay=PROGRESS_DELAY) as bar:
            png, img = preview_baked(args.stack, size=args.size, light=light, env=args.env,
                                     spp=args.spp, seed=args.seed, exposure=args.exposure,
                                     progress=bar)
    except BakedError as e:
        raise CLIError(str(e)) from None
    except ValueError as e:  # a network the per-pixel evaluation does not take, named
        raise CLIError(f"{args.stack}: {e}") from None
    write_atomic(args.output, png)
    st = img.stats
    print(f"wrote {args.output}: {st.pixels} pixels of {args.stack} in {st.total_s:.2f} s "
          f"({100 * st.brdf_share:.0f}% in the per-pixel maps and albedos)", file=sys.stderr)
    return 0
