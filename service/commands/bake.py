"""``layertm bake STACK.json -o OUT/ [--size N|WxH] [--tile N] [--half] [--workers N |
--scheduler ADDRESS] [--materialx V] [--max-lobes N] [--model M] [--tolerance T]
[--max-fits N] [--quiet] [--json]``.

Bakes a textured stack (layer fields given as texture references, see ``layertm schema``)
into OUT/: one OpenEXR map per varying node input under OUT/maps/, and OUT/material.mtlx and
OUT/material.usda reading them by relative paths (docs/bake.md). Bad input is one line naming
the field and exit 2, before OUT/ is created. Re-running into the same OUT/ reuses the grid and
the finished tiles.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, ClassVar

from service.commands._common import (
    CLIError,
    check_output_dir,
    cli_command,
    format_table,
    load_spec,
    positive_int,
    write_json,
)
from service.operations.bake import bake_spec
from service.operations.defaults import ANALYTIC_MODELS, DEFAULT_MAX_LOBES, DEFAULT_MODEL
from service.progress import ProgressBar
from usd_export.bake import DEFAULT_MAX_FITS, DEFAULT_TILE, DEFAULT_TOLERANCE
from usd_export.versions import DEFAULT_MATERIALX, MATERIALX_VERSIONS

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "bake",
        help="bake a textured stack into OpenEXR maps and a material reading them",
        description="Bake a stack whose layer fields vary over the surface (any numeric field "
        'may be {"texture": "x.exr", "channel": "R", "scale": 2.0, "offset": 0.1}, a path '
        "relative to the stack file; value = offset + scale * texel) into OUT/: one topology "
        "for the whole surface, fits on a grid over the varying values with the interpolation "
        "error measured, every varying node input as an OpenEXR map (OUT/maps/), and "
        "OUT/material.mtlx and OUT/material.usda reading them by relative paths (move OUT/ as "
        "a whole). Runs on a local Dask cluster (one worker process per CPU; --workers 1: in "
        "this process) or on an existing one (--scheduler). Re-running into the same OUT/ "
        "reuses the finished tiles.",
        epilog="Example: layertm bake examples/textured/dusty_gold_textured.json -o "
        "dusty_textured/ --workers 1 (docs/bake.md explains the grid, the error bound and the "
        "files).",
    )
    p.add_argument("stack", metavar="STACK.json", help="textured stack file (JSON)")
    p.add_argument("-o", "--output", required=True, metavar="OUT/",
                   help="output folder (created; its parent must exist)")
    p.add_argument("--size", type=_size, default=None, metavar="N|WxH",
                   help="texels of the maps written (default: the textures' size; another "
                   "size resamples them bilinearly)")
    p.add_argument("--tile", type=_tile, default=DEFAULT_TILE, metavar="N",
                   help=f"tile edge in texels: the unit of work and the EXR tile size "
                   f"(default {DEFAULT_TILE})")
    p.add_argument("--half", action="store_true",
                   help="write 16-bit float maps (about 3 significant digits, half the size) "
                   "instead of 32-bit float")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, default=None, metavar="N",
                       help="worker processes of the local Dask cluster (default: one per "
                       "CPU; 1 runs everything in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run on an existing Dask cluster, e.g. tcp://host:8786 (its "
                       "workers need layertm installed)")
    p.add_argument("--materialx", choices=list(MATERIALX_VERSIONS), default=DEFAULT_MATERIALX,
                   help=f"oldest MaterialX that must read the material (default "
                   f"{DEFAULT_MATERIALX})")
    p.add_argument("--max-lobes", type=positive_int, default=DEFAULT_MAX_LOBES, metavar="N",
                   help=f"at most N lobes (default {DEFAULT_MAX_LOBES})")
    p.add_argument("--model", choices=list(ANALYTIC_MODELS), default=DEFAULT_MODEL,
                   help=f"model whose lobes are fitted (default {DEFAULT_MODEL})")
    p.add_argument("--tolerance", type=_tolerance, default=DEFAULT_TOLERANCE, metavar="T",
                   help="bound on the interpolation error, in directional albedo at 0-85 deg "
                   f"(default {DEFAULT_TOLERANCE:g}); the grid is refined until it is met or "
                   "--max-fits is reached")
    p.add_argument("--max-fits", type=positive_int, default=DEFAULT_MAX_FITS, metavar="N",
                   help=f"at most N fits on the grid (default {DEFAULT_MAX_FITS}, ~0.1 s of "
                   "CPU each); the error checks and the refinement's trials add fits off the grid "
                   "(a third more on the example's bake; 69 in all for --max-fits 45 on a small "
                   "one)")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(handler=run)


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        values = [int(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or WxH texels, got {text!r}") from None
    if len(values) not in (1, 2) or min(values) < 1 or max(values) > 65536:
        raise argparse.ArgumentTypeError(f"expected N or WxH texels in [1, 65536], got {text!r}")
    return (values[0], values[-1])


def _tile(text: str) -> int:
    value = positive_int(text)
    if not 16 <= value <= 4096:
        raise argparse.ArgumentTypeError(f"expected a tile edge in [16, 4096], got {value}")
    return value


def _tolerance(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}")
    return value


class _Bars:
    """One progress bar per phase (fits, tiles, maps), silent for quick runs."""

    LABELS: ClassVar[dict[str, str]] = {"fits": "bake: fitting the grid", "tiles": "bake: tiles",
              "maps": "bake: writing maps"}

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bars: dict[str, ProgressBar] = {}

    def __call__(self, phase: str, done: int, total: int) -> None:
        if phase not in self.bars:
            for bar in self.bars.values():
                bar.close()
            self.bars = {phase: ProgressBar(self.LABELS.get(phase, phase),
                                            enabled=not self.quiet)}
        self.bars[phase](done, max(total, 1))

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def _report(result: Any) -> dict[str, Any]:
    return {
        "output": str(result.out_dir),
        "size": list(result.size),
        "parameters": list(result.parameters),
        "gridNodes": list(result.grid_shape),
        "fits": result.fits,
        "interpolationAlbedoMaxError": result.interpolation_error,
        "checkedCellCentres": result.checks,
        "tilesComputed": result.tiles_computed,
        "tilesReused": result.tiles_reused,
        "engine": result.engine,
        "maps": [{"node": m.node, "input": m.input, "type": m.type, "path": m.path,
                  "min": m.lo, "max": m.hi} for m in result.maps],
        "cpuSeconds": {k: round(v, 3) for k, v in result.timings.items()
                       if k in ("solving", "fitting", "checking", "interpolating",
                                "writing")},
    }


@cli_command
def run(args: argparse.Namespace) -> int:
    out = check_output_dir(args.output, "-o/--output")
    if out.exists() and out.is_dir() and any(p.name not in ("maps", "material.mtlx",
                                                             "material.usda", ".bake")
                                             for p in out.iterdir()):
        raise CLIError(f"-o/--output {out}: holds files that are not a bake's; choose an "
                       "empty or new folder")
    spec = load_spec(args.stack)
    bars = _Bars(args.quiet)
    try:
        result = bake_spec(spec, Path(args.stack).parent, out, model=args.model,
                           progress=bars, size=args.size, tile=args.tile, half=args.half,
                           max_lobes=args.max_lobes, materialx=args.materialx,
                           tolerance=args.tolerance, max_fits=args.max_fits,
                           scheduler=args.scheduler, workers=args.workers)
    finally:
        bars.close()
    if args.json:
        write_json(_report(result))
        return 0
    rows = [[m.path, m.type, m.lo, m.hi] for m in result.maps]
    print(format_table(["map", "type", "min", "max"], rows, floatfmt=".4g"))
    w, h = result.size
    print(f"wrote {out}/material.mtlx, material.usda and {len(result.maps)} maps of {w} x {h} "
          f"texels; grid {' x '.join(str(n) for n in result.grid_shape)} over "
          f"{', '.join(result.parameters)} ({result.fits} fits, {result.engine}); "
          f"interpolation error <= {result.interpolation_error:.2g} in albedo at "
          f"{result.checks} checked points")
    if result.interpolation_error > args.tolerance:
        print(f"note: the error bound {result.interpolation_error:.2g} is over --tolerance "
              f"{args.tolerance:g}: the refinement stopped at --max-fits {args.max_fits} or "
              "where splitting did not reduce the error (the fits jump there)",
              file=sys.stderr)
    return 0
