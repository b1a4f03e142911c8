"""``layertm convert STACK.json [MORE.json ...] -o OUT.usda|OUT.usdc|OUT.mtlx [--max-lobes N]
[--no-sphere] [--model tmx|tm6|belcour] [--balance LAM] [--json]``.

Fits each stack's lobes to MaterialX ``generalized_schlick_bsdf`` nodes (``usd_export``) and
writes one material library; the format comes from the extension. The file is written
atomically (temporary file + rename): an error or an interrupt never leaves a partial file.
Same input, same bytes. Prints the fit errors of every material (a table, or JSON with
``--json``) to stdout.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import usd_export
from service.commands._common import (
    CLIError,
    check_output_path,
    cli_command,
    format_table,
    load_stack,
    positive_int,
    write_json,
)
from service.operations.convert import convert_stacks
from service.operations.defaults import ANALYTIC_MODELS, DEFAULT_MAX_LOBES, DEFAULT_MODEL

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "convert",
        help="export stacks as a USD / MaterialX material library",
        description="Fit each stack's GGX lobe mixture to MaterialX generalized_schlick_bsdf "
        "lobes (summed with add_bsdf) and write them as a UsdShade material library (.usda, "
        ".usdc) or a MaterialX document (.mtlx). Several stacks make a library; material names "
        "come from the stack's name (or the file name). Prints the fit errors.",
    )
    p.add_argument("stacks", metavar="STACK.json", nargs="+", help="stack file(s) (JSON)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output file: .usda, .usdc or .mtlx")
    p.add_argument("--max-lobes", type=positive_int, default=DEFAULT_MAX_LOBES, metavar="N",
                   help=f"at most N exported lobes per material (default {DEFAULT_MAX_LOBES})")
    p.add_argument("--no-sphere", action="store_true",
                   help="do not add a preview sphere bound to each material (USD formats)")
    p.add_argument("--model", choices=list(ANALYTIC_MODELS), default=DEFAULT_MODEL,
                   help=f"model whose lobes are exported (default: {DEFAULT_MODEL}; the "
                   "provenance of each material records it)")
    p.add_argument("--balance", type=_balance, default=None, metavar="LAM",
                   help="joint colour balance: weight of each lobe's own energy curve against "
                   f"the material's total albedo (default {usd_export.BALANCE:g}; smaller "
                   "follows the total albedo closer and moves energy between lobes; 0 fits each "
                   "lobe alone)")
    p.add_argument("--json", action="store_true", help="print the fit report as JSON")
    p.set_defaults(handler=run)


def _balance(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _table(reports: Any) -> str:
    rows = []
    for m in reports:
        e = m.errors
        rows.append([m.name, f"{len(m.lobes)}/{m.n_model_lobes}", e.albedo_rms, e.albedo_max,
                     f"{e.albedo_max_theta_deg:g}", e.brdf_rel_l2, e.brdf_rel_l1, e.lobe_max,
                     m.min_materialx])
    return format_table(["material", "lobes", "albedo rms", "albedo max", "at deg",
                         "brdf L2", "brdf L1", "lobe max", "MaterialX"], rows, floatfmt=".4f")


@cli_command
def run(args: argparse.Namespace) -> int:
    try:
        fmt = usd_export.format_from_path(args.output)
    except ValueError as e:
        raise CLIError(str(e)) from None
    check_output_path(args.output)
    stacks = [load_stack(path, model=args.model) for path in args.stacks]
    names = [usd_export.material_name(s.name, path) for s, path in zip(stacks, args.stacks,
                                                                      strict=True)]
    result = convert_stacks(stacks, fmt, max_lobes=args.max_lobes, sphere=not args.no_sphere,
                            names=names, model=args.model, balance=args.balance)
    try:
        usd_export.write_atomic(args.output, result.data)
    except OSError as e:
        raise CLIError(f"{args.output}: cannot write: {e.strerror or e}") from None
    if args.json:
        write_json({"output": str(args.output), "format": fmt, "bytes": len(result.data),
                    "materials": [m.to_dict() for m in result.materials]})
    else:
        print(_table(result.materials))
        print(f"wrote {args.output} ({fmt}, {len(result.data)} bytes, "
              f"{len(result.materials)} material{'s' if len(result.materials) != 1 else ''}, "
              f"model {args.model})")
    sys.stdout.flush()
    return 0
