"""``report.md``: the validation report as Markdown, one function per section.

:func:`report_markdown` joins the sections in order: header, summary over the suite, per stack
class, lobe shapes, per stack, the Fig. 1 experiment, the stacks (tables and plots), notes.
Every number comes from the summaries and results it is given; nothing is computed here but
formatting.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

import tm_core
from service.validation.evaluate import LOBE_THETAS_DEG, SLICE_MC_DEG, THETAS_DEG, StackResult
from service.validation.stacks import ABSORBING_SSA, MIRROR_F0, SMOOTH_ALPHA, stack_class
from service.validation.summary import CHANNELS

__all__ = ["report_markdown"]


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.{digits}f}"


def _spectral(v: Any) -> str:
    vals = tuple(np.atleast_1d(v).tolist())
    if len(set(vals)) == 1:
        return f"{vals[0]:g}"
    return "(" + ", ".join(f"{x:g}" for x in vals) + ")"


def _describe(stack: tm_core.Stack) -> str:
    parts = []
    for layer in stack.layers:
        if isinstance(layer, tm_core.Dielectric):
            parts.append(f"dielectric n {layer.ior:g}, alpha {layer.alpha:g}")
        elif isinstance(layer, tm_core.Medium):
            parts.append(
                f"medium d {layer.thickness:g}, sigma_s {_spectral(layer.sigma_s)}, "
                f"sigma_a {_spectral(layer.sigma_a)}, g {layer.g:g}"
            )
        elif isinstance(layer, tm_core.Conductor):
            parts.append(
                f"conductor n {_spectral(layer.ior)}, k {_spectral(layer.k)}, alpha {layer.alpha:g}"
            )
        else:
            parts.append(f"diffuse albedo {_spectral(layer.albedo)}")
    return " / ".join(parts)


def _stack_table(res: StackResult) -> str:
    """Albedo per angle and channel: each model, mc +- s.e., each model's absolute error."""
    models = res.models
    lines = [
        "| theta | ch | " + " | ".join(models) + " | mc +- s.e. | "
        + " | ".join(f"abs err {m}" for m in models) + " |",
        "|---:|:-:|" + "---:|" * (2 * len(models) + 1),
    ]
    mc_a, mc_se = res.albedo["mc"], res.mc_stderr
    assert mc_se is not None
    n_c = mc_a.shape[-1]
    errs = {m: res.abs_error(m) for m in models}
    for i, t in enumerate(res.thetas_deg):
        for c in range(n_c):
            ch = CHANNELS[c] if n_c == 3 else str(c)
            vals = [_fmt(res.albedo[m][i, c] if m in res.albedo else None) for m in models]
            mc = f"{mc_a[i, c]:.4f} +- {mc_se[i, c]:.4f}"
            es = []
            for m in models:
                e = errs[m]
                es.append(_fmt(None if e is None else e[i, c]))
            lines.append(f"| {t:g} | {ch} | " + " | ".join(vals) + f" | {mc} | "
                         + " | ".join(es) + " |")
    return "\n".join(lines)


def _header(models: Sequence[str], meta: dict[str, Any]) -> list[str]:
    return [
        "# layertm validation report",
        "",
        f"Generated {meta['date']} by `{meta['command']}` in {meta['seconds']:.1f} s wall-clock "
        f"({meta['cpu_seconds']:.1f} s CPU of this process; Monte Carlo: {meta['samples']} walks "
        f"per albedo angle, {meta['brdf_samples']} per BRDF direction, seed {meta['seed']}).",
        "",
        "Directional albedo of " + ", ".join(models) + " against "
        "the Monte Carlo random-walk reference (mc, mean +- one standard error). tm6 is the "
        "six-flux transfer-matrix model, belcour Belcour 2018, tmx the improved transfer-matrix "
        "model (docs/tmx.md). Errors are absolute, per channel. No tolerance is applied: this "
        "report states what it measures.",
        "",
    ]


def _suite_summary(
    results: Sequence[StackResult], summary: dict[str, Any], models: Sequence[str]
) -> list[str]:
    out = [
        "## Summary over the suite",
        "",
        f"{len(results)} stacks x {len(THETAS_DEG)} angles "
        f"({', '.join(f'{t:g}' for t in THETAS_DEG)} deg) x 3 channels.",
        "",
        "| model | max abs error | mean abs error | within 3 s.e. of mc | worst case |",
        "|---|---:|---:|---:|---|",
    ]
    for model in models:
        s = summary[model]
        if not s.get("n_values"):
            out.append(f"| {model} | n/a | n/a | n/a | model failed on every stack |")
            continue
        w = s["worst"]
        out.append(
            f"| {model} | {s['max_abs_error']:.4f} | {s['mean_abs_error']:.4f} | "
            f"{s['within_3_stderr']}/{s['n_values']} | {w['stack']}, {w['theta_deg']:g} deg, "
            f"{w['channel']} |"
        )
    if results and all(summary[m].get("mean_abs_error_by_theta") for m in models):
        thetas = results[0].thetas_deg
        out += [
            "",
            "Mean absolute error by incidence angle (over stacks and channels):",
            "",
            "| model | " + " | ".join(f"{t:g} deg" for t in thetas) + " |",
            "|---|" + "---:|" * len(thetas),
        ]
        for model in models:
            vals = summary[model]["mean_abs_error_by_theta"]
            out.append(f"| {model} | " + " | ".join(f"{v:.4f}" for v in vals) + " |")
    out += ["", f"Largest mc standard error in the suite: {_fmt(summary['mc_max_stderr'])}.", ""]
    return out


def _class_summary(classes: dict[str, Any], models: Sequence[str]) -> list[str]:
    out = [
        "## Per stack class",
        "",
        "Classes come from the layers (`service.report.stack_class`, first rule that applies): "
        "no coat and no medium = bare conductor; no absorbing medium (single-scattering albedo "
        f">= {ABSORBING_SSA:g} in every channel) over a base reflecting >= {MIRROR_F0:g} = "
        "lossless furnace; two or more dielectric coats; an absorbing medium over a rough base; "
        "media without a coat over a smooth or rough base; otherwise one smooth or rough coat "
        f"(without media, or over media). Rough means GGX alpha >= {SMOOTH_ALPHA:g} (mc's delta "
        "threshold). Cells: mean / max absolute albedo error, and the share of values within "
        "3 mc standard errors.",
        "",
        "| class | stacks | " + " | ".join(f"{m} mean / max | {m} within 3 s.e." for m in models)
        + " |",
        "|---|---|" + "---:|---:|" * len(models),
    ]
    for cls, entry in classes.items():
        cells = []
        for m in models:
            e = entry[m]
            if not e["n_values"]:
                cells += ["n/a", "n/a"]
                continue
            cells += [f"{e['mean_abs_error']:.4f} / {e['max_abs_error']:.4f}",
                      f"{e['within_3_stderr']}/{e['n_values']} "
                      f"({100.0 * e['within_3_stderr'] / e['n_values']:.0f} %)"]
        label = f"**{cls}**" if cls == "all" else cls
        names = f"{len(entry['stacks'])}" if cls == "all" else ", ".join(entry["stacks"])
        out.append(f"| {label} | {names} | " + " | ".join(cells) + " |")
    return out


def _lobe_shapes(
    results: Sequence[StackResult], lobes: dict[str, Any], models: Sequence[str],
    brdf_samples: int,
) -> list[str]:
    out = [
        "",
        "## Lobe shapes",
        "",
        "In-plane f cos(theta_o) relative L1 error against mc, sum |f_model - f_mc| / sum f_mc "
        f"over theta_o = {SLICE_MC_DEG[0]:g} .. {SLICE_MC_DEG[-1]:g} deg in steps of "
        f"{SLICE_MC_DEG[1] - SLICE_MC_DEG[0]:g} deg and the 3 channels, on the rough stacks "
        f"(every interface alpha >= {SMOOTH_ALPHA:g}: no delta component, which the mc BRDF "
        "omits). mc noise = sqrt(2/pi) sum s.e. / sum f_mc, the value an exact model would "
        f"score on average ({brdf_samples} walks per direction): differences below it "
        "are not resolved.",
        "",
    ]
    if not lobes["stacks"]:
        out.append("No rough stack in this run.")
        return out
    head = [f"{m} {t:g} deg" for t in LOBE_THETAS_DEG for m in (*models, "mc noise")]
    out += ["| stack | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
    for r in results:
        if not r.lobe:
            continue
        cells = [_fmt(r.lobe[t].get(m), 3) for t in LOBE_THETAS_DEG
                 for m in (*models, "mc_noise")]
        out.append(f"| {r.name} | " + " | ".join(cells) + " |")
    cells = [_fmt(lobes[m][k], 3) for k, _ in enumerate(LOBE_THETAS_DEG)
             for m in (*models, "mc_noise")]
    out.append("| **mean** | " + " | ".join(cells) + " |")
    return out


def _per_stack(results: Sequence[StackResult], models: Sequence[str]) -> list[str]:
    out = [
        "",
        "## Per stack",
        "",
        "| stack | class | " + " | ".join(f"max / mean {m}" for m in models) + " |",
        "|---|---|" + "---:|" * len(models),
    ]
    for r in results:
        cells = []
        for m in models:
            e = r.abs_error(m)
            cells.append("n/a" if e is None else f"{float(e.max()):.4f} / {float(e.mean()):.4f}")
        out.append(f"| [{r.name}](#{r.name.lower()}) | {stack_class(r.stack)} | "
                   + " | ".join(cells) + " |")
    return out


def _fig1_section(
    fig1: dict[float, StackResult], sweep: dict[str, Any], models: Sequence[str]
) -> list[str]:
    out = [
        "",
        "## Fig. 1 experiment",
        "",
        "Air over a unit-depth non-absorbing medium (sigma_s = 0.755, HG g = 0.9 and g = 0) over "
        "smooth gold (preset), no top interface: albedo and in-plane slices, all models.",
        "",
        "![Fig. 1](fig1.png)",
        "",
        "Albedo at normal incidence (channel mean) as volume scattering grows:",
        "",
        "![sigma_s sweep](fig1_sigma_s.png)",
        "",
        "| sigma_s | g | " + " | ".join(models) + " | mc +- s.e. |",
        "|---:|---:|" + "---:|" * (len(models) + 1),
    ]
    for g in (0.9, 0.0):
        data = sweep[f"g={g:g}"]
        for i, s in enumerate(sweep["sigma_s"]):
            vals = [_fmt(float(np.mean(data[m][i])) if m in data else None) for m in models]
            mc = float(np.mean(data["mc"][i]))
            se = float(np.mean(data["mc_stderr"][i]))
            out.append(f"| {s:g} | {g:g} | " + " | ".join(vals) + f" | {mc:.4f} +- {se:.4f} |")
    for g in sorted(fig1, reverse=True):
        out += ["", f"### Fig. 1 stack, g = {g:g}", "", _stack_table(fig1[g])]
    return out


def _stacks_section(results: Sequence[StackResult]) -> list[str]:
    out = ["", "## Stacks", ""]
    for r in results:
        out += [
            f"### {r.name}",
            "",
            f"{_describe(r.stack)} (class: {stack_class(r.stack)})",
            "",
            f"![{r.name}]({r.name}.png)",
            "",
            _stack_table(r),
            "",
        ]
        for model, msg in r.errors.items():
            out += [f"**{model} failed on this stack:** `{msg}`", ""]
    return out


def _notes(seed: int) -> list[str]:
    return [
        "## Notes",
        "",
        "* In-plane slices: wo = (-sin t, 0, cos t), t > 0 on the mirror side. Smooth (delta) "
        "reflections appear in the analytic models as very narrow lobes (clipped at the top of "
        "the plots); the mc BRDF estimate contains only the non-delta part, so near the mirror "
        "direction of smooth stacks the curves differ by construction. mc slice points use "
        "independent seeds. Rough stacks also get a theta_i = 60 deg slice (third panel).",
        f"* Monte Carlo: seed {seed}; rerunning with the same arguments reproduces every "
        "number.",
        "",
    ]


def report_markdown(
    results: Sequence[StackResult],
    fig1: dict[float, StackResult],
    sweep: dict[str, Any],
    summary: dict[str, Any],
    meta: dict[str, Any],
) -> str:
    """The text of ``report.md``.

    ``summary`` is :func:`service.validation.summary.summarize` with ``"classes"`` and
    ``"lobes"`` added; ``meta`` holds date, command, seconds, cpu_seconds, samples,
    brdf_samples, seed and models, as in ``results.json``.
    """
    models = tuple(meta["models"])
    out = _header(models, meta)
    out += _suite_summary(results, summary, models)
    out += _class_summary(summary["classes"], models)
    out += _lobe_shapes(results, summary["lobes"], models, meta["brdf_samples"])
    out += _per_stack(results, models)
    out += _fig1_section(fig1, sweep, models)
    out += _stacks_section(results)
    out += _notes(meta["seed"])
    return "\n".join(out)
