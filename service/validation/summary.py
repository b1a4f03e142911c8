"""The report's summaries of many :class:`StackResult`: overall, per stack class, lobe shapes."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from service.validation.evaluate import DEFAULT_MODELS, LOBE_THETAS_DEG, StackResult
from service.validation.stacks import stack_class

__all__ = ["CHANNELS", "summarize", "summarize_classes", "summarize_lobes"]

CHANNELS = ("R", "G", "B")


def _errors(results: Sequence[StackResult], model: str) -> tuple[list[np.ndarray], int]:
    """The model's |albedo - mc| arrays (stacks where both exist) and how many values lie within
    3 mc standard errors."""
    errs, within = [], 0
    for r in results:
        e = r.abs_error(model)
        if e is None:
            continue
        errs.append(e)
        if r.mc_stderr is not None:
            within += int(np.sum(e <= 3 * r.mc_stderr))
    return errs, within


def _worst(results: Sequence[StackResult], model: str) -> dict[str, Any] | None:
    """Stack, angle and channel of the model's largest absolute error (the first if tied)."""
    worst: dict[str, Any] | None = None
    for r in results:
        e = r.abs_error(model)
        if e is None:
            continue
        i, c = np.unravel_index(int(np.argmax(e)), e.shape)
        if worst is None or e[i, c] > worst["abs_error"]:
            worst = {
                "stack": r.name,
                "theta_deg": float(r.thetas_deg[i]),
                "channel": CHANNELS[c] if e.shape[-1] == 3 else int(c),
                "abs_error": float(e[i, c]),
            }
    return worst


def summarize(
    results: Sequence[StackResult], models: Sequence[str] = DEFAULT_MODELS
) -> dict[str, Any]:
    """Max and mean absolute albedo error of each analytic model against mc over the suite.

    Per model: ``max_abs_error``, ``mean_abs_error``, ``n_values``, ``within_3_stderr`` (values
    within 3 mc standard errors), ``worst`` (stack, theta_deg, channel, abs_error) and
    ``mean_abs_error_by_theta`` (None unless every stack has the same angles); a model without
    any value has None errors and ``n_values`` 0. Also ``mc_max_stderr``.
    """
    out: dict[str, Any] = {}
    same_angles = len({tuple(r.thetas_deg) for r in results}) == 1
    for model in models:
        errs, within = _errors(results, model)
        if not errs:
            out[model] = {"max_abs_error": None, "mean_abs_error": None, "n_values": 0}
            continue
        flat = np.concatenate([e.ravel() for e in errs])
        out[model] = {
            "max_abs_error": float(flat.max()),
            "mean_abs_error": float(flat.mean()),
            "n_values": int(flat.size),
            "within_3_stderr": within,
            "worst": _worst(results, model),
            "mean_abs_error_by_theta": (
                np.stack(errs).mean(axis=(0, 2)).tolist() if same_angles else None
            ),
        }
    se = [r.mc_stderr for r in results if r.mc_stderr is not None]
    out["mc_max_stderr"] = float(max(s.max() for s in se)) if se else None
    return out


def _error_stats(results: Sequence[StackResult], model: str) -> dict[str, Any]:
    errs, within = _errors(results, model)
    if not errs:
        return {"mean_abs_error": None, "max_abs_error": None, "n_values": 0, "within_3_stderr": 0}
    flat = np.concatenate([e.ravel() for e in errs])
    return {
        "mean_abs_error": float(flat.mean()),
        "max_abs_error": float(flat.max()),
        "n_values": int(flat.size),
        "within_3_stderr": within,
    }


def summarize_classes(
    results: Sequence[StackResult], models: Sequence[str] = DEFAULT_MODELS
) -> dict[str, Any]:
    """Mean and max absolute albedo error per stack class (:func:`stack_class`) and overall.

    Returns ``{class: {"stacks": [names], model: {"mean_abs_error", "max_abs_error",
    "n_values", "within_3_stderr"}}}`` in order of first appearance, then ``"all"``.
    """
    groups: dict[str, list[StackResult]] = {}
    for r in results:
        groups.setdefault(stack_class(r.stack), []).append(r)
    groups["all"] = list(results)
    return {
        cls: {"stacks": [r.name for r in rs], **{m: _error_stats(rs, m) for m in models}}
        for cls, rs in groups.items()
    }


def summarize_lobes(
    results: Sequence[StackResult], models: Sequence[str] = DEFAULT_MODELS
) -> dict[str, Any]:
    """Mean lobe-shape error (:func:`service.validation.metrics.lobe_l1`) over the rough
    stacks, per model and theta_i.

    Returns ``{"stacks": [names], "theta_i_deg": [...], model: [mean per theta_i],
    "mc_noise": [mean noise floor per theta_i]}`` (None where no stack has the value).
    """
    rough = [r for r in results if r.lobe]
    out: dict[str, Any] = {"stacks": [r.name for r in rough], "theta_i_deg": list(LOBE_THETAS_DEG)}
    for key in (*models, "mc_noise"):
        vals = []
        for t in LOBE_THETAS_DEG:
            v = [r.lobe[t][key] for r in rough if key in r.lobe.get(t, {})]
            vals.append(float(np.mean(v)) if v else None)
        out[key] = vals
    return out
