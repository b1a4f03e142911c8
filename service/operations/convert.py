"""USD / MaterialX export of stacks: ``layertm convert`` and ``/v1/convert``.

Two targets (``TARGETS``), one spelling in both front ends:

* ``lobes`` (the default): the stack's lobe mixture as a network of MaterialX BSDF nodes
  (``usd_export.convert``), for any MaterialX of ``usd_export.versions.MATERIALX_VERSIONS``
  (``materialx``, default ``DEFAULT_MATERIALX``, the portable one);
* ``openpbr``: one ``open_pbr_surface`` per stack (``usd_export.openpbr.convert_openpbr``),
  for renderers that read only uber-shaders; it needs MaterialX 1.39 or later.

Same input, same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence

import tm_core
import usd_export
from service.operations.defaults import DEFAULT_MAX_LOBES, DEFAULT_MODEL
from usd_export import openpbr, versions

__all__ = ["DEFAULT_TARGET", "FORMATS", "MATERIALX_VERSIONS", "MEDIA_TYPES", "TARGETS",
           "check_options", "convert_stack", "convert_stacks", "warm_up"]

#: The export formats (file extensions) and the media type of each (the exporter's tables,
#: where the choice of each media type is explained).
FORMATS: tuple[str, ...] = usd_export.FORMATS
MEDIA_TYPES: dict[str, str] = usd_export.MEDIA_TYPES
#: The export targets, the default first.
TARGETS: tuple[str, ...] = ("lobes", openpbr.TARGET)
DEFAULT_TARGET = TARGETS[0]
#: The accepted ``materialx`` values (the exporter's), oldest first.
MATERIALX_VERSIONS: tuple[str, ...] = versions.MATERIALX_VERSIONS


def check_options(target: str, materialx: str | None) -> str:
    """The MaterialX version to write for ``target``: ``materialx`` checked, or the target's
    default when None (``DEFAULT_MATERIALX`` for lobes, the oldest with ``open_pbr_surface``
    for openpbr).

    Raises ValueError naming ``target`` or ``materialx`` (and both when they do not go together).
    """
    if target not in TARGETS:
        raise ValueError(f"target: must be one of {', '.join(TARGETS)}, got {target!r}")
    if materialx is None:
        return versions.DEFAULT_MATERIALX if target == DEFAULT_TARGET else openpbr.MIN_MATERIALX
    versions.check_materialx(materialx)
    if target == openpbr.TARGET and not versions.supports(materialx, "open_pbr_surface"):
        raise ValueError(f"materialx: target openpbr needs MaterialX {openpbr.MIN_MATERIALX} or "
                         f"later (open_pbr_surface), got materialx {materialx}")
    return materialx


def convert_stacks(
    stacks: Sequence[tm_core.Stack],
    fmt: str,
    *,
    max_lobes: int = DEFAULT_MAX_LOBES,
    sphere: bool = True,
    names: Sequence[str] | None = None,
    model: str = DEFAULT_MODEL,
    balance: float | None = None,
    target: str = DEFAULT_TARGET,
    materialx: str | None = None,
    view_scale: bool = True,
    view_roughness: bool = True,
    energy_curves: bool = True,
) -> usd_export.ConvertResult:
    """One material library of ``stacks`` for ``target`` (module docstring).

    ``balance=None``: the exporter's default colour balance; ``materialx=None``: the target's
    default (:func:`check_options`). ``max_lobes``, ``balance``, ``view_scale`` (the view
    scales of ``usd_export.view``), ``view_roughness`` (the lobes' roughness curves) and
    ``energy_curves`` (the lobes' own curves of N.V) apply to the lobes target only. Returns
    the exporter's result: ``data`` (bytes) and ``materials`` (one fit report per stack).
    """
    version = check_options(target, materialx)
    if target == openpbr.TARGET:
        result: usd_export.ConvertResult = openpbr.convert_openpbr(
            stacks, fmt, names=names, model=model, sphere=sphere, materialx=version)
        return result
    if balance is None:
        balance = usd_export.BALANCE
    return usd_export.convert(
        stacks, fmt, max_lobes=max_lobes, sphere=sphere, names=names, model=model,
        balance=balance, materialx=version, view_scale=view_scale, view_roughness=view_roughness,
        energy_curves=energy_curves,
    )  # fmt: skip


def convert_stack(
    stack: tm_core.Stack, fmt: str, max_lobes: int = DEFAULT_MAX_LOBES, model: str = DEFAULT_MODEL,
    target: str = DEFAULT_TARGET, materialx: str | None = None, view_scale: bool = True,
    view_roughness: bool = True, energy_curves: bool = True,
) -> tuple[bytes, str]:
    """The file of one stack in format ``fmt`` and the name the exporter gave its material."""
    result = convert_stacks([stack], fmt, max_lobes=max_lobes, model=model, target=target,
                            materialx=materialx, view_scale=view_scale,
                            view_roughness=view_roughness, energy_curves=energy_curves)
    return result.data, result.materials[0].name


def warm_up() -> None:
    """Convert one small stack to every format (first stage, schema registry, libraries)."""
    stack = tm_core.Stack(
        layers=(tm_core.Dielectric(1.5, 0.1), tm_core.Conductor(0.2, 3.0, 0.1)), name="warm_up"
    )
    for fmt in FORMATS:
        convert_stack(stack, fmt, 4)
