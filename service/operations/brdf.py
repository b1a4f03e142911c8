"""BRDF values of a stack: ``layertm brdf --json`` and ``/v1/brdf``.

wi = (sin ti, 0, cos ti) and wo = (sin to cos po, sin to sin po, cos to): phi = 180 is the
mirror side of wi, phi = 0 the retro-reflection side; f is the BRDF without cosines (for
``model="angular"``, like ``mc``, without a smooth top's mirror reflection, a delta).

``{"model": "tmx", "theta_i_deg": 30, "wo_deg": [[40, 180], [60, 0]], "f": [[r, g, b], ...]}``;
for the Monte Carlo reference (``model="mc"``) also ``"stderr"``, ``"samples"`` and ``"seed"``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

import tm_core
from service.operations.defaults import DEFAULT_MODEL, DEFAULT_SAMPLES, DEFAULT_SEED, MC_MODEL
from service.operations.encoding import number

__all__ = ["brdf_json", "directions"]


def directions(
    theta_i_deg: float, wo_deg: Sequence[tuple[float, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """wi (3,) = (sin ti, 0, cos ti) and wo (N, 3) = (sin to cos po, sin to sin po, cos to).

    phi = 180 is the mirror side of wi, phi = 0 the retro-reflection side.
    """
    ti = math.radians(theta_i_deg)
    wi = np.array([math.sin(ti), 0.0, math.cos(ti)])
    to = np.radians([t for t, _ in wo_deg])
    po = np.radians([p for _, p in wo_deg])
    wo = np.stack([np.sin(to) * np.cos(po), np.sin(to) * np.sin(po), np.cos(to)], axis=-1)
    return wi, wo


def brdf_json(
    stack: tm_core.Stack,
    theta_i_deg: float,
    wo_deg: Sequence[tuple[float, float]],
    model: str = DEFAULT_MODEL,
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """The BRDF document for one incident angle and outgoing ``(theta, phi)`` pairs (degrees).

    ``samples`` and ``seed`` serve the Monte Carlo reference only; ``progress`` the Monte Carlo
    walks and a reference model's set-up (see :func:`service.operations.albedo.albedo_json`).
    """
    wi, wo = directions(theta_i_deg, wo_deg)
    wi_b = np.broadcast_to(wi, wo.shape).copy()
    out: dict[str, Any] = {
        "model": model,
        "theta_i_deg": number(theta_i_deg),
        "wo_deg": [[number(t), number(p)] for t, p in wo_deg],
    }
    if model == MC_MODEL:
        from tm_core import mc

        est = mc.brdf(stack, wi_b, wo, n_samples=samples, seed=seed, progress=progress)
        out["f"] = np.asarray(est.value).tolist()
        out["stderr"] = np.asarray(est.stderr).tolist()
        out["samples"] = samples
        out["seed"] = seed
    else:
        values = tm_core.brdf(stack, wi_b, wo, model=model, progress=progress)
        out["f"] = np.asarray(values).tolist()
    return out
