"""The public model API: one function per question, dispatched on ``model``.

Analytic models map ``(stack, cos_theta_i) -> Lobes``; everything else (albedo, f, pdf, sample)
is computed from the lobe mixture by :mod:`tm_core.bsdf`, so all analytic models share one
consistent evaluate / pdf / sample triple. The Monte Carlo reference (``tm_core.mc``) returns
estimates with standard errors and has its own entry points.

``DEFAULT_MODEL`` (``"tmx"``) is the model every entry point uses when ``model`` is not given,
here and in the layers above (``usd_export``, the ``layertm`` CLI, the HTTP service); pass
``model="tm6"`` for the faithful six-flux model of the paper, ``"belcour"`` for the baseline.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np

from tm_core.lobes import Lobes
from tm_core.stack import Stack

__all__ = ["DEFAULT_MODEL", "MODELS", "albedo", "brdf", "lobes", "pdf", "sample"]

#: Analytic models: name -> "module:function" mapping (stack, cos_theta_i) to Lobes.
MODELS: dict[str, str] = {
    "tm6": "tm_core.models.tm6:stack_to_lobes",
    "belcour": "tm_core.models.belcour:stack_to_lobes",
    "tmx": "tm_core.models.tmx:stack_to_lobes",
}
#: The model used when none is named: ``tmx``, the analytic model closest to the Monte Carlo
#: reference (``scripts/accuracy_study.py``). The one place the default is set: usd_export, the
#: CLI and the HTTP service take theirs from here.
DEFAULT_MODEL = "tmx"


def _model(model: str) -> Callable[[Stack, np.ndarray], Lobes]:
    try:
        target = MODELS[model]
    except KeyError:
        raise ValueError(f"model: must be one of {sorted(MODELS)}, got {model!r}") from None
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)  # type: ignore[no-any-return]


def lobes(stack: Stack, cos_theta_i: np.ndarray | float, model: str = DEFAULT_MODEL) -> Lobes:
    """The GGX lobe mixture of ``stack`` for incident cosines ``cos_theta_i`` (...), in (0, 1]."""
    mu = np.asarray(cos_theta_i, dtype=float)
    if not np.all(np.isfinite(mu)) or np.any((mu <= 0) | (mu > 1)):
        raise ValueError("cos_theta_i: must be finite and in (0, 1]")
    return _model(model)(stack, mu)


def albedo(
    stack: Stack, cos_theta_i: np.ndarray | float, model: str = DEFAULT_MODEL
) -> np.ndarray:
    """Directional albedo (...,C): the integral of f cos(theta_o) over the upper hemisphere."""
    from tm_core import bsdf

    return bsdf.albedo(lobes(stack, cos_theta_i, model))


def _cos(wi: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(wi, dtype=float)[..., 2], 1e-7, 1.0)


def brdf(stack: Stack, wi: np.ndarray, wo: np.ndarray, model: str = DEFAULT_MODEL) -> np.ndarray:
    """f(wi, wo) without cosines, (..., C); 0 where either direction is below the horizon."""
    from tm_core import bsdf

    wi = np.asarray(wi, dtype=float)
    return bsdf.evaluate(lobes(stack, _cos(wi), model), wi, np.asarray(wo, dtype=float))


def pdf(stack: Stack, wi: np.ndarray, wo: np.ndarray, model: str = DEFAULT_MODEL) -> np.ndarray:
    """Solid-angle density (...) of ``sample`` for outgoing ``wo``."""
    from tm_core import bsdf

    wi = np.asarray(wi, dtype=float)
    return bsdf.pdf(lobes(stack, _cos(wi), model), wi, np.asarray(wo, dtype=float))


def sample(
    stack: Stack, wi: np.ndarray, u: np.ndarray, model: str = DEFAULT_MODEL
) -> "bsdf.LobeSample":  # noqa: F821
    """Importance-sample outgoing directions; ``u`` (..., 3) uniforms, u[..., 0] picks the lobe."""
    from tm_core import bsdf

    wi = np.asarray(wi, dtype=float)
    return bsdf.sample(lobes(stack, _cos(wi), model), wi, np.asarray(u, dtype=float))
