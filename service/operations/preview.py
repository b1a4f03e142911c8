"""The preview picture of a stack: ``layertm preview`` and ``/v1/preview``.

A sphere rendered with the model's BRDF and, beside it, with the lobe network the exporter
writes for the same model (:func:`service.pictures.preview_png`).
"""

from __future__ import annotations

import tm_core
from service import pictures
from service.operations.defaults import (
    DEFAULT_MAX_LOBES,
    DEFAULT_MODEL,
    DEFAULT_SEED,
    PREVIEW_ENV,
    PREVIEW_LIGHT,
    PREVIEW_SIZE,
    PREVIEW_SPP,
)

__all__ = ["ENVIRONMENTS", "preview"]

#: The environments a preview can be lit by (``uniform``: a white furnace; ``sky``).
ENVIRONMENTS: tuple[str, ...] = pictures.ENVIRONMENTS


def preview(
    stack: tm_core.Stack,
    *,
    size: int = PREVIEW_SIZE,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int = PREVIEW_SPP,
    seed: int = DEFAULT_SEED,
    model: str = DEFAULT_MODEL,
    network: bool = True,
    max_lobes: int = DEFAULT_MAX_LOBES,
) -> tuple[bytes, pictures.SphereImage]:
    """The PNG bytes and the linear images of the preview.

    ``light`` is (theta, phi) in degrees or None (environment light only); with ``network``
    the exported network of ``max_lobes`` lobes of ``model`` is rendered beside the model.
    """
    net = pictures.exported_network(stack, max_lobes=max_lobes, model=model) if network else None
    return pictures.preview_png(
        stack, size=size, light=light, env=env, spp=spp, seed=seed, model=model, network=net
    )
