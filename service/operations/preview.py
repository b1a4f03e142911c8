"""The preview picture of a stack: ``layertm preview`` and ``/v1/preview``; of a baked
material: ``layertm preview OUT/``.

A stack: a sphere rendered with the model's BRDF and, beside it, with the lobe network the
exporter writes for the same model (:func:`service.pictures.preview_png`): filtered
(``spp=None``, the default) or the Monte Carlo reference (``spp=N``).

A baked material (a bake's folder or a ``.mtlx`` file, :func:`preview_baked`): a UV sphere
whose every pixel is shaded with the network at its (u, v), as read back from the files
(:mod:`usd_export.bake.read`, :func:`service.pictures.baked_preview_png`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import tm_core
from service import pictures
from service.operations.defaults import (
    DEFAULT_MAX_LOBES,
    DEFAULT_MODEL,
    DEFAULT_SEED,
    PREVIEW_ENV,
    PREVIEW_LIGHT,
    PREVIEW_SIZE,
)

__all__ = ["ENVIRONMENTS", "EXPOSURE", "is_baked_path", "preview", "preview_baked"]

#: The environments a preview can be lit by (``studio``: softboxes; ``sky``; ``uniform``: a
#: white furnace).
ENVIRONMENTS: tuple[str, ...] = pictures.ENVIRONMENTS
#: Default exposure (stops) before the view transform.
EXPOSURE: float = pictures.EXPOSURE


def preview(
    stack: tm_core.Stack,
    *,
    size: int = PREVIEW_SIZE,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int | None = None,
    seed: int = DEFAULT_SEED,
    model: str = DEFAULT_MODEL,
    network: bool = True,
    max_lobes: int = DEFAULT_MAX_LOBES,
    exposure: float = EXPOSURE,
    progress: Callable[[float], None] | None = None,
) -> tuple[bytes, pictures.SphereImage]:
    """The PNG bytes and the linear images of the preview.

    ``light`` is (theta, phi) in degrees of the studio's key softbox or of the directional light
    of ``sky``/``uniform``, or None (environment only); ``spp`` None renders filtered, N the
    Monte Carlo reference with N samples per pixel; with ``network`` the exported network of
    ``max_lobes`` lobes of ``model`` is rendered beside the model. ``progress`` receives the
    fraction done (the network's fit counts as a fifth of the work).
    """
    def report(fraction: float) -> None:
        if progress is not None:
            progress(0.2 + 0.8 * fraction if network else fraction)

    net = None
    if network:
        net = pictures.exported_network(stack, max_lobes=max_lobes, model=model)
        report(0.0)
    return pictures.preview_png(
        stack, size=size, light=light, env=env, spp=spp, seed=seed, model=model, network=net,
        exposure=exposure, progress=report,
    )


def is_baked_path(path: str | Path) -> bool:
    """True for what :func:`preview_baked` reads: a folder (a bake's) or a ``.mtlx`` file."""
    p = Path(path)
    return p.is_dir() or p.suffix.lower() == ".mtlx"


def preview_baked(
    path: str | Path,
    *,
    size: int = PREVIEW_SIZE,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int | None = None,
    seed: int = DEFAULT_SEED,
    exposure: float = EXPOSURE,
    progress: Callable[[float], None] | None = None,
) -> tuple[bytes, pictures.SphereImage]:
    """The PNG bytes and the linear image of a baked material's preview.

    ``path`` is a bake's folder (its ``material.mtlx``) or a ``.mtlx`` document; ``light``,
    ``env``, ``spp`` and ``seed`` as for :func:`preview` (sampled: from each pixel's own
    leaves, :func:`service.pictures.render_baked`). Raises ``usd_export.bake.read.BakedError``
    (a ValueError naming the file) for what cannot be read, ValueError for a layout the
    per-pixel evaluation does not take, the size, the environment or ``spp``.
    """
    from usd_export.bake.read import read_baked

    material = read_baked(path)
    return pictures.baked_preview_png(material, size=size, light=light, env=env, spp=spp,
                                      seed=seed, exposure=exposure, progress=progress)
