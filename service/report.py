"""The validation report: tm6, Belcour 2018 and tmx against the Monte Carlo reference.

:func:`run_validation` evaluates every stack (directional albedo at ``THETAS_DEG`` for the
analytic models chosen, default ``DEFAULT_MODELS`` = tm6, belcour, tmx, and mc, and in-plane BRDF
slices f cos(theta_o) at theta_i = 30 deg, plus theta_i = 60 deg on the rough stacks, see
:func:`is_rough`), the Fig. 1 experiment of
Randrianandrasana et al. 2021 (air over a unit-depth non-absorbing medium, sigma_s = 0.755,
g = 0.9 and 0, over smooth gold, plus a sigma_s sweep at normal incidence), and writes into the
output directory:

* ``report.md``: per-stack albedo tables (each model, mc +- standard error, absolute errors),
  the summary of max and mean absolute albedo errors against mc, the same per stack class
  (:func:`stack_class`), the lobe-shape metric (:func:`lobe_l1`) and links to the plots;
* ``<stack>.png``: albedo vs angle (all models, mc error bars) and the BRDF slice(s);
* ``fig1.png``, ``fig1_sigma_s.png``: the Fig. 1 experiment;
* ``results.json``: every number of the report, machine-readable.

Each file is written to a temporary name and renamed into place; ``report.md`` is written last,
so its presence means the report is complete. matplotlib runs with the Agg backend.

In-plane slices use a signed outgoing angle t: wo = (-sin t, 0, cos t) with
wi = (sin 30deg, 0, cos 30deg), so t > 0 is the mirror side (phi = 180) and t < 0 the
retro-reflection side (phi = 0). Smooth (delta) reflections appear in the analytic models as
very narrow lobes; the Monte Carlo BRDF estimate (next-event estimation) contains only the
non-delta part.

The machinery lives in :mod:`service.validation`; this module is the report's operation and
re-exports the names the report and its tests refer to.
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import tm_core
from service.operations.defaults import DEFAULT_SEED
from service.validation.evaluate import (
    DEFAULT_MODELS,
    FIG1_SIGMA_S,
    LOBE_THETAS_DEG,
    SLICE_THETA_I_DEG,
    THETAS_DEG,
    Progress,
    StackResult,
    Work,
    evaluate_stack,
    fig1_sweep,
    work_units,
)
from service.validation.markdown import report_markdown
from service.validation.metrics import lobe_l1
from service.validation.plots import plot_fig1, plot_stack
from service.validation.stacks import fig1_stack, is_rough, stack_class
from service.validation.summary import summarize, summarize_classes, summarize_lobes

__all__ = [
    "DEFAULT_MODELS",
    "LOBE_THETAS_DEG",
    "THETAS_DEG",
    "StackResult",
    "evaluate_stack",
    "fig1_stack",
    "is_rough",
    "lobe_l1",
    "run_validation",
    "stack_class",
    "summarize",
    "summarize_classes",
    "summarize_lobes",
]


def _slice_json(
    theta_i: float, res: StackResult, fcos: dict[str, np.ndarray], mc: np.ndarray | None,
    mc_se: np.ndarray | None,
) -> dict[str, Any]:
    return {
        "theta_i_deg": theta_i,
        "theta_o_deg": res.slice_deg.tolist(),
        "fcos": {m: v.tolist() for m, v in fcos.items()},
        "mc_theta_o_deg": res.slice_mc_deg.tolist(),
        "mc_fcos": None if mc is None else mc.tolist(),
        "mc_fcos_stderr": None if mc_se is None else mc_se.tolist(),
    }


def _result_json(res: StackResult) -> dict[str, Any]:
    return {
        "name": res.name,
        "theta_deg": res.thetas_deg.tolist(),
        "albedo": {m: v.tolist() for m, v in res.albedo.items()},
        "mc_stderr": None if res.mc_stderr is None else res.mc_stderr.tolist(),
        "slice": _slice_json(SLICE_THETA_I_DEG, res, res.slice_fcos, res.slice_mc,
                             res.slice_mc_stderr),
        "extra_slices": {
            f"theta_i={t:g}": _slice_json(t, res, d["fcos"], d.get("mc"), d.get("mc_stderr"))
            for t, d in res.extra_slices.items()
        },
        "class": stack_class(res.stack),
        "rough": is_rough(res.stack),
        "lobe_l1": {f"theta_i={t:g}": v for t, v in res.lobe.items()},
        "errors": res.errors,
        "seconds": res.seconds,
    }


def _total_work(stacks: Sequence[tuple[str, tm_core.Stack]], samples: int,
                brdf_samples: int) -> float:
    """Walks of the whole run: the stacks, the two Fig. 1 stacks and the sigma_s sweep."""
    units = sum(work_units(samples, brdf_samples, True, is_rough(st)) for _, st in stacks)
    units += 2 * work_units(samples, brdf_samples, True, False)
    return units + samples * len(FIG1_SIGMA_S) * 2


def run_validation(
    stacks: Sequence[tuple[str, tm_core.Stack]],
    out_dir: str | Path,
    *,
    samples: int,
    brdf_samples: int,
    seed: int = DEFAULT_SEED,
    progress: Progress | None = None,
    command: str = "layertm validate",
    models: Sequence[str] = DEFAULT_MODELS,
) -> dict[str, Any]:
    """Evaluate ``stacks`` and the Fig. 1 experiment and write the report into ``out_dir``.

    ``models`` are the analytic models compared with mc (names of ``tm_core.api.MODELS``).
    Returns the summary (as in ``results.json["summary"]``) with ``"seconds"``,
    ``"cpu_seconds"`` and ``"report"`` (the path of ``report.md``).
    """
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    models = tuple(models)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Work(_total_work(stacks, samples, brdf_samples), progress)
    run = functools.partial(evaluate_stack, samples=samples, brdf_samples=brdf_samples,
                            seed=seed, work=work, models=models)
    results = [run(name, stack) for name, stack in stacks]
    fig1 = {g: run(f"fig1_g{g:g}", fig1_stack(g)) for g in (0.9, 0.0)}
    sweep = fig1_sweep(models, samples=samples, seed=seed, work=work)

    summary = summarize(results, models)
    summary["classes"] = summarize_classes(results, models)
    summary["lobes"] = summarize_lobes(results, models)
    for r in results:
        plot_stack(r, out / f"{r.name}.png")
    plot_fig1(fig1, sweep, out, models)
    seconds = time.perf_counter() - t0
    meta = {
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "command": command,
        "seconds": seconds,
        "cpu_seconds": time.process_time() - cpu0,
        "samples": samples,
        "brdf_samples": brdf_samples,
        "seed": seed,
        "models": list(models),
    }
    doc = {
        "meta": meta,
        "summary": summary,
        "stacks": [_result_json(r) for r in results],
        "fig1": {f"g={g:g}": _result_json(r) for g, r in fig1.items()},
        "fig1_sigma_s_sweep": {
            k: (v if k == "sigma_s" else {m: np.asarray(a).tolist() for m, a in v.items()})
            for k, v in sweep.items()
        },
    }
    from usd_export import write_atomic

    write_atomic(out / "results.json", (json.dumps(doc, indent=1) + "\n").encode())
    write_atomic(out / "report.md", report_markdown(results, fig1, sweep, summary, meta).encode())
    if progress is not None:
        progress(1.0)
    return {**summary, "seconds": seconds, "cpu_seconds": meta["cpu_seconds"],
            "report": str(out / "report.md")}
