"""The lobe mixture of a stack per incident angle: ``layertm lobes --json`` and ``/v1/lobes``.

One object per angle: ``{"theta_deg": 30, "lobes": [{"weight": [r, g, b], "alpha": a,
"retro": false, "flux": "primary", "component": k}, ...], "albedo": [r, g, b]}``. Only the
lobes that carry energy at that angle are listed (a lobe whose weight is zero in every channel,
e.g. an under-coat lobe of a layer that light does not reach, is left out); numbers as
:func:`service.operations.encoding.jsonable` writes them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

import tm_core
from service.operations.defaults import DEFAULT_MODEL
from service.operations.encoding import jsonable, number

__all__ = ["lobes_json"]


def lobes_json(
    stack: tm_core.Stack, theta_deg: Sequence[float], model: str = DEFAULT_MODEL
) -> list[dict[str, Any]]:
    """One ``{"theta_deg", "lobes", "albedo"}`` object per incident angle (degrees), listing
    the lobes of non-zero weight, as plain JSON values."""
    mu = np.cos(np.radians(theta_deg))
    result = tm_core.lobes(stack, mu, model=model)
    albedo = tm_core.albedo(stack, mu, model=model)
    out = []
    for i, theta in enumerate(theta_deg):
        lobes = [
            {
                "weight": result.energy[i, j].tolist(),
                "alpha": float(result.alpha[i, j]),
                "retro": bool(result.retro[j]),
                "flux": str(result.flux[j]),
                "component": int(result.component[j]),
            }
            for j in range(result.n_lobes)
            if np.any(result.energy[i, j] != 0)
        ]
        out.append({"theta_deg": number(theta), "lobes": lobes, "albedo": albedo[i].tolist()})
    return list(jsonable(out))
