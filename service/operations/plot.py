"""The lobe plots of a stack: ``layertm plot``.

In-plane BRDF slices and albedo of the model, of the lobe network the exporter writes for it, and
of the models to compare with (:func:`service.pictures.plot_png`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import tm_core
from service import pictures
from service.operations.defaults import DEFAULT_MAX_LOBES, DEFAULT_MODEL, DEFAULT_SEED, PLOT_SAMPLES

__all__ = ["COMPARE_MODELS", "plot"]

#: The models a plot can overlay: every analytic model and the Monte Carlo reference.
COMPARE_MODELS: tuple[str, ...] = pictures.COMPARE_MODELS


def plot(
    stack: tm_core.Stack,
    *,
    model: str = DEFAULT_MODEL,
    compare: Sequence[str] = (),
    max_lobes: int = DEFAULT_MAX_LOBES,
    samples: int = PLOT_SAMPLES,
    seed: int = DEFAULT_SEED,
    progress: Callable[[float], None] | None = None,
) -> bytes:
    """The PNG bytes of the plots; ``compare`` may name ``model`` itself (drawn once).

    ``samples`` and ``seed`` are those of the Monte Carlo curves (``"mc"`` in ``compare``).
    """
    network = pictures.exported_network(stack, max_lobes=max_lobes, model=model)
    others = tuple(m for m in compare if m != model)
    return pictures.plot_png(stack, model=model, network=network, compare=others,
                             mc_samples=samples, seed=seed, progress=progress)
