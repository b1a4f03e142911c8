"""USD / MaterialX export of stacks: ``layertm convert`` and ``/v1/convert``.

The exporter (``usd_export``) fits each stack's lobes to MaterialX ``generalized_schlick_bsdf``
nodes and writes one material library; same input, same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence

import tm_core
import usd_export
from service.operations.defaults import DEFAULT_MAX_LOBES, DEFAULT_MODEL

__all__ = ["FORMATS", "MEDIA_TYPES", "convert_stack", "convert_stacks", "warm_up"]

#: The export formats (file extensions) and the media type of each (the exporter's tables,
#: where the choice of each media type is explained).
FORMATS: tuple[str, ...] = usd_export.FORMATS
MEDIA_TYPES: dict[str, str] = usd_export.MEDIA_TYPES


def convert_stacks(
    stacks: Sequence[tm_core.Stack],
    fmt: str,
    *,
    max_lobes: int = DEFAULT_MAX_LOBES,
    sphere: bool = True,
    names: Sequence[str] | None = None,
    model: str = DEFAULT_MODEL,
    balance: float | None = None,
) -> usd_export.ConvertResult:
    """One material library of ``stacks`` (``usd_export.convert``; ``balance=None``: the
    exporter's default colour balance). Returns the exporter's result: ``data`` (bytes) and
    ``materials`` (one fit report per stack)."""
    if balance is None:
        balance = usd_export.BALANCE
    return usd_export.convert(
        stacks, fmt, max_lobes=max_lobes, sphere=sphere, names=names, model=model,
        balance=balance,
    )  # fmt: skip


def convert_stack(
    stack: tm_core.Stack, fmt: str, max_lobes: int = DEFAULT_MAX_LOBES, model: str = DEFAULT_MODEL
) -> tuple[bytes, str]:
    """The file of one stack in format ``fmt`` and the name the exporter gave its material."""
    result = usd_export.convert([stack], fmt, max_lobes=max_lobes, model=model)
    return result.data, result.materials[0].name


def warm_up() -> None:
    """Convert one small stack to every format (first stage, schema registry, libraries)."""
    stack = tm_core.Stack(
        layers=(tm_core.Dielectric(1.5, 0.1), tm_core.Conductor(0.2, 3.0, 0.1)), name="warm_up"
    )
    for fmt in FORMATS:
        convert_stack(stack, fmt, 4)
