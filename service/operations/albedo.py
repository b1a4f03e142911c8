"""Directional albedo of a stack: ``layertm albedo --json`` and ``/v1/albedo``.

``{"model": "tmx", "theta_deg": [...], "albedo": [[r, g, b], ...]}`` (``model`` any of
``service.operations.defaults.MODELS``, ``angular`` included); for the Monte Carlo
reference (``model="mc"``) also ``"stderr"`` (one standard error per value), ``"samples"`` and
``"seed"``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

import tm_core
from service.operations.defaults import DEFAULT_MODEL, DEFAULT_SAMPLES, DEFAULT_SEED, MC_MODEL
from service.operations.encoding import number

__all__ = ["albedo_json"]


def albedo_json(
    stack: tm_core.Stack,
    theta_deg: Sequence[float],
    model: str = DEFAULT_MODEL,
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """The albedo document for incident angles ``theta_deg`` (degrees).

    ``samples`` and ``seed`` serve the Monte Carlo reference only. ``progress`` receives the
    fraction done of the Monte Carlo walks, or of the set-up of a reference model (``angular``:
    seconds per new stack); the CLI draws a progress bar with it, the HTTP service stops a
    Monte Carlo run at its deadline by raising from it.
    """
    mu = np.cos(np.radians(theta_deg))
    out: dict[str, Any] = {"model": model, "theta_deg": [number(t) for t in theta_deg]}
    if model == MC_MODEL:
        from tm_core import mc

        est = mc.albedo(stack, mu, n_samples=samples, seed=seed, progress=progress)
        out["albedo"] = np.asarray(est.value).tolist()
        out["stderr"] = np.asarray(est.stderr).tolist()
        out["samples"] = samples
        out["seed"] = seed
    else:
        values = tm_core.albedo(stack, mu, model=model, progress=progress)
        out["albedo"] = np.asarray(values).tolist()
    return out
