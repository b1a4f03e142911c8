"""``layertm validate [STACK.json ...] --out DIR [--models tm6,belcour,tmx]``: against Monte Carlo.

Without stack files it runs the suite in ``examples/validation/``. Writes ``DIR/report.md``,
one PNG per stack, ``fig1.png``, ``fig1_sigma_s.png`` and ``results.json`` (see
:mod:`service.report`), and prints the summary to stdout: per model, per stack class
(:func:`service.report.stack_class`) and the lobe-shape metric on the rough stacks.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import tm_core
from service.commands._common import (
    CLIError,
    check_output_dir,
    cli_command,
    load_spec,
    positive_int,
)
from service.operations.defaults import DEFAULT_SEED
from service.progress import ProgressBar

__all__ = ["DEFAULT_SAMPLES", "default_suite", "register"]

#: Monte Carlo walks per albedo angle: standard errors below about 0.003 on the suite.
DEFAULT_SAMPLES = 20_000
#: Monte Carlo walks per BRDF slice direction.
DEFAULT_BRDF_SAMPLES = 4_000


def default_suite() -> list[Path]:
    """The stacks of ``examples/validation`` (next to the package, or under the cwd)."""
    from service.validation.stacks import suite_files

    return suite_files()


def model_list(text: str) -> tuple[str, ...]:
    """``--models`` value: comma-separated analytic model names (mc is always the reference)."""
    from tm_core.api import MODELS

    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("at least one model is needed")
    unknown = [n for n in names if n not in MODELS]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown model {unknown[0]!r}; known: {', '.join(sorted(MODELS))} "
            "(mc is always the reference)"
        )
    return tuple(dict.fromkeys(names))


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "validate",
        help="validation report: tm6, belcour and tmx against the Monte Carlo reference",
        description="Compare analytic models (default tm6, Belcour 2018 and tmx) with the Monte "
        "Carlo reference on a suite of "
        "stacks (default: examples/validation/*.json) and the paper's Fig. 1 experiment; write "
        "report.md, PNG plots and results.json into --out.",
    )
    p.add_argument(
        "stacks",
        nargs="*",
        metavar="STACK.json",
        help="stack files (default: the validation suite)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument(
        "--samples",
        type=positive_int,
        default=DEFAULT_SAMPLES,
        metavar="N",
        help=f"Monte Carlo walks per albedo angle (default {DEFAULT_SAMPLES})",
    )
    p.add_argument(
        "--brdf-samples",
        type=positive_int,
        default=None,
        metavar="N",
        help=f"Monte Carlo walks per BRDF slice direction (default {DEFAULT_BRDF_SAMPLES}, or "
        "--samples / 5 if that is smaller)",
    )
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, metavar="S",
                   help=f"Monte Carlo seed (default {DEFAULT_SEED})")
    p.add_argument(
        "--models",
        type=model_list,
        default=None,
        metavar="M1,M2",
        help="analytic models to compare, comma-separated (default tm6,belcour,tmx); mc is "
        "always the reference",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(handler=run)


def _file_name(name: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "stack"
    out, i = base, 2
    while out in taken:
        out, i = f"{base}_{i}", i + 1
    taken.add(out)
    return out


@cli_command
def run(args: argparse.Namespace) -> int:
    from service import report

    out = check_output_dir(args.out)  # before reading anything: a bad --out fails at once
    paths = [Path(p) for p in args.stacks] or default_suite()
    if not paths:
        raise CLIError("no stack files given and no examples/validation/*.json found")
    problems: list[str] = []
    stacks: list[tuple[str, tm_core.Stack]] = []
    taken: set[str] = set()
    for path in paths:
        try:
            spec = load_spec(path)
            stack = spec.to_core()
            if isinstance(stack.layers[-1], tm_core.Diffuse):
                raise CLIError(
                    f"{path}: a diffuse base cannot be validated (tm6 does not support it)"
                )
        except CLIError as e:
            problems.append(str(e))
            continue
        stacks.append((_file_name(spec.name or path.stem, taken), stack))
    if problems:
        raise CLIError("\n".join(problems))
    models = args.models or report.DEFAULT_MODELS
    brdf_samples = args.brdf_samples or min(DEFAULT_BRDF_SAMPLES, max(args.samples // 5, 1))
    command = "layertm validate " + " ".join(
        [*(str(p) for p in args.stacks), "--out", str(out), "--samples", str(args.samples),
         "--brdf-samples", str(brdf_samples), "--seed", str(args.seed),
         "--models", ",".join(models)]
    )
    with ProgressBar("validate", enabled=not args.quiet) as bar:
        summary = report.run_validation(
            stacks, out, samples=args.samples, brdf_samples=brdf_samples, seed=args.seed,
            progress=bar, command=command, models=models,
        )
    sys.stdout.write("\n".join(_summary_lines(summary, models, len(stacks), args.samples)) + "\n")
    return 0


def _summary_lines(
    summary: dict[str, Any], models: Sequence[str], n_stacks: int, samples: int
) -> list[str]:
    """The printed summary: per model, per stack class, lobe shapes, where the report is."""
    noun = "stack" if n_stacks == 1 else "stacks"
    lines = [f"validation of {n_stacks} {noun} against mc ({samples} walks per angle):"]
    for model in models:
        s = summary[model]
        if s.get("n_values"):
            lines.append(
                f"  {model:8s} max abs albedo error {s['max_abs_error']:.4f}, mean "
                f"{s['mean_abs_error']:.4f}, within 3 s.e. {s['within_3_stderr']}/{s['n_values']}"
            )
        else:
            lines.append(f"  {model:8s} failed on every stack (see the report)")
    lines.append(f"  largest mc standard error {summary['mc_max_stderr']:.4f}")
    lines.append("per stack class, mean / max abs albedo error (within 3 s.e.):")
    width = max(len(c) for c in summary["classes"])
    for cls, entry in summary["classes"].items():
        cells = []
        for m in models:
            e = entry[m]
            cells.append(
                f"{m} {e['mean_abs_error']:.4f} / {e['max_abs_error']:.4f} "
                f"({e['within_3_stderr']}/{e['n_values']})" if e["n_values"] else f"{m} n/a"
            )
        lines.append(f"  {cls:{width}s} [{len(entry['stacks'])}]  " + ",  ".join(cells))
    lobes = summary["lobes"]
    if lobes["stacks"]:
        lines.append(
            f"lobe shapes, mean in-plane f cos relative L1 over {len(lobes['stacks'])} rough "
            "stacks:"
        )
        for k, t in enumerate(lobes["theta_i_deg"]):
            cells = [f"{m} {lobes[m][k]:.3f}" for m in models if lobes[m][k] is not None]
            lines.append(f"  theta_i {t:g} deg: " + ", ".join(cells)
                         + f" (mc noise {lobes['mc_noise'][k]:.3f})")
    lines.append(f"report: {summary['report']} ({summary['seconds']:.1f} s, "
                 f"{summary['cpu_seconds']:.1f} s CPU)")
    return lines
