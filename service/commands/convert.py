"""``layertm convert STACK.json [MORE.json ...] -o OUT.usda|OUT.usdc|OUT.mtlx
[--target lobes|openpbr] [--materialx VERSION] [--max-lobes N] [--no-sphere]
[--model tmx|tm6|belcour] [--balance LAM] [--no-view-scale] [--no-view-roughness]
[--no-energy-curves] [--json]``.

Fits each stack to MaterialX nodes (``service.operations.convert``: a network of BSDF lobes, or
with ``--target openpbr`` one ``open_pbr_surface``) and writes one material library; the format
comes from the extension. The file is written atomically (temporary file + rename): an error or
an interrupt never leaves a partial file. Same input, same bytes. Prints the fit errors of every
material (a table, or JSON with ``--json``) to stdout.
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
from service.operations.convert import (
    DEFAULT_TARGET,
    MATERIALX_VERSIONS,
    TARGETS,
    check_options,
    convert_stacks,
)
from service.operations.defaults import ANALYTIC_MODELS, DEFAULT_MAX_LOBES, DEFAULT_MODEL

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "convert",
        help="export stacks as a USD / MaterialX material library",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Fit each stack to MaterialX nodes and write them as a UsdShade material\n"
        "library (.usda, .usdc) or a MaterialX document (.mtlx). Several stacks make a\n"
        "library; material names come from the stack's name (or the file name). Prints the\n"
        "fit errors.\n\ntargets:\n"
        "  lobes    (default) a network of pbrlib BSDF nodes that follows the stack (the coat\n"
        "           layered over the lobes under it): the closest to the model, for renderers\n"
        "           that read MaterialX node graphs (and, with --materialx 1.38, the oldest)\n"
        "  openpbr  one open_pbr_surface (metal base, coat, fuzz) fitted to the model, for\n"
        "           renderers and DCCs that read only uber-shaders; needs MaterialX 1.39+, and\n"
        "           is less exact (see the errors it prints)",
    )
    p.add_argument("stacks", metavar="STACK.json", nargs="+", help="stack file(s) (JSON)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output file: .usda, .usdc or .mtlx")
    p.add_argument("--target", choices=list(TARGETS), default=DEFAULT_TARGET,
                   help=f"what to write (default {DEFAULT_TARGET}; see targets above)")
    p.add_argument("--materialx", choices=list(MATERIALX_VERSIONS), default=None,
                   metavar="VERSION",
                   help=f"oldest MaterialX that must read the file: {', '.join(MATERIALX_VERSIONS)}"
                   f" (default: {check_options(DEFAULT_TARGET, None)} for lobes, the portable "
                   "choice that loads in 1.38.10 and every 1.39.x; "
                   f"{check_options('openpbr', None)} for openpbr). Newer values allow inputs "
                   "older releases lack (1.39.5: retroreflective lobes)")
    p.add_argument("--max-lobes", type=positive_int, default=None, metavar="N",
                   help=f"lobes target: at most N exported lobes per material (default "
                   f"{DEFAULT_MAX_LOBES}; a bare conductor is written as 2 lobes of its "
                   "roughness, which follow its Fresnel curve, and 1 keeps one)")
    p.add_argument("--no-sphere", action="store_true",
                   help="do not add a preview sphere bound to each material (USD formats)")
    p.add_argument("--model", choices=list(ANALYTIC_MODELS), default=DEFAULT_MODEL,
                   help=f"model whose lobes are exported (default: {DEFAULT_MODEL}; the "
                   "provenance of each material records it)")
    p.add_argument("--balance", type=_balance, default=None, metavar="LAM",
                   help="lobes target: joint colour balance: weight of each lobe's own energy "
                   f"curve against the material's total albedo (default {usd_export.BALANCE:g}; "
                   "smaller follows the total albedo closer and moves energy between lobes; 0 "
                   "fits each lobe alone)")
    p.add_argument("--no-view-scale", action="store_true",
                   help="lobes target: write the tree of lobes alone, without the colour curves "
                   "of N.V that bring its albedo to the model's (they need MaterialX's "
                   "viewdirection node; without them the albedo misses the model by up to "
                   "~0.1 near grazing)")
    p.add_argument("--no-view-roughness", action="store_true",
                   help="lobes target: one roughness per lobe, without the roughness curves of "
                   "N.V given to lobes whose model roughness changes with the viewing angle "
                   "(light through a rough coat widens towards grazing; without them its "
                   "highlight keeps one width: fewer nodes, a less faithful BRDF)")
    p.add_argument("--no-energy-curves", action="store_true",
                   help="lobes target: without the grey curves of N.V that bring each lobe's "
                   "albedo to its model lobes' (the total albedo stays the model's; what moves "
                   "between the highlight and the scattered light does not: about 50 fewer "
                   "nodes, a less faithful BRDF)")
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


def _openpbr_table(reports: Any) -> str:
    rows = []
    for m in reports:
        e = m.errors
        rows.append([m.name, e.albedo_rms, e.albedo_max, f"{e.albedo_max_theta_deg:g}",
                     e.brdf_rel_l2, e.brdf_rel_l1, m.min_materialx])
    return format_table(["material", "albedo rms", "albedo max", "at deg", "brdf L2",
                         "brdf L1", "MaterialX"], rows, floatfmt=".4f")


def _table(reports: Any) -> str:
    rows = []
    for m in reports:
        e = m.errors
        rows.append([m.name, f"{len(m.lobes)}/{m.n_model_lobes}", e.albedo_rms, e.albedo_max,
                     f"{e.albedo_max_theta_deg:g}", e.brdf_rel_l2, e.brdf_rel_l1, e.lobe_max,
                     e.environment_gap, m.min_materialx])
    return format_table(["material", "lobes", "albedo rms", "albedo max", "at deg",
                         "brdf L2", "brdf L1", "lobe max", "env gap", "MaterialX"], rows,
                        floatfmt=".4f")


@cli_command
def run(args: argparse.Namespace) -> int:
    try:
        fmt = usd_export.format_from_path(args.output)
    except ValueError as e:
        raise CLIError(str(e)) from None
    try:
        materialx = check_options(args.target, args.materialx)
    except ValueError as e:
        raise CLIError(f"--target {args.target} --materialx {args.materialx}: "
                       f"{str(e).split(': ', 1)[1]}") from None
    if args.target != DEFAULT_TARGET:
        for flag, value in (("--max-lobes", args.max_lobes), ("--balance", args.balance),
                            ("--no-view-scale", args.no_view_scale or None),
                            ("--no-view-roughness", args.no_view_roughness or None),
                            ("--no-energy-curves", args.no_energy_curves or None)):
            if value is not None:
                raise CLIError(f"{flag}: applies to --target lobes only, not {args.target}")
    check_output_path(args.output)
    stacks = [load_stack(path, model=args.model) for path in args.stacks]
    names = [usd_export.material_name(s.name, path) for s, path in zip(stacks, args.stacks,
                                                                      strict=True)]
    max_lobes = DEFAULT_MAX_LOBES if args.max_lobes is None else args.max_lobes
    result = convert_stacks(stacks, fmt, max_lobes=max_lobes, sphere=not args.no_sphere,
                            names=names, model=args.model, balance=args.balance,
                            target=args.target, materialx=materialx,
                            view_scale=not args.no_view_scale,
                            view_roughness=not args.no_view_roughness,
                            energy_curves=not args.no_energy_curves)
    try:
        usd_export.write_atomic(args.output, result.data)
    except OSError as e:
        raise CLIError(f"{args.output}: cannot write: {e.strerror or e}") from None
    if args.json:
        write_json({"output": str(args.output), "format": fmt, "bytes": len(result.data),
                    "target": args.target, "materialx": materialx,
                    "materials": [m.to_dict() for m in result.materials]})
    else:
        table = _table if args.target == DEFAULT_TARGET else _openpbr_table
        print(table(result.materials))
        print(f"wrote {args.output} ({fmt}, {len(result.data)} bytes, "
              f"{len(result.materials)} material{'s' if len(result.materials) != 1 else ''}, "
              f"target {args.target}, MaterialX {materialx}, model {args.model})")
    sys.stdout.flush()
    return 0
