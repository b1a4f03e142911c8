"""The OpenPBR target: one MaterialX ``open_pbr_surface`` per stack, fitted to the model.

For renderers that read only uber-shaders. Entry point: :func:`convert_openpbr`, the OpenPBR
counterpart of ``usd_export.convert`` (same formats, names, provenance and result type). The
conventions, the fit and its measured fidelity: docs/openpbr.md.

Modules: ``surface`` (the inputs written and a NumPy evaluator of the parts of
``open_pbr_surface`` they use, as MaterialX's GLSL computes them), ``fitting`` (the fit and its
errors), ``files`` (the ``.mtlx`` and USD writers).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import tm_core
from tm_core.api import DEFAULT_MODEL
from usd_export import layertm_version, library_names, stack_to_json, usd, versions
from usd_export.network import GSLobe
from usd_export.openpbr import surface
from usd_export.openpbr.fitting import OpenPBRFit, fit_openpbr
from usd_export.openpbr.surface import OpenPBRSurface
from usd_export.pipeline import FitErrors

__all__ = ["MIN_MATERIALX", "TARGET", "OpenPBRFit", "OpenPBRReport", "OpenPBRSurface",
           "convert_openpbr", "fit_openpbr", "preview", "provenance"]

#: The name of the target (``--target openpbr``), recorded in the provenance.
TARGET = "openpbr"
#: Oldest MaterialX with ``open_pbr_surface`` in its data library.
MIN_MATERIALX = "1.39"


@dataclass(frozen=True)
class OpenPBRReport:
    """What was exported for one stack: its name, surface inputs, fit errors and needs.

    The same fields as the lobe target's ``usd_export.MaterialReport`` where they apply
    (``name``, ``errors``, ``min_materialx``, ``n_model_lobes``, ``model``), and ``surface``
    instead of a lobe network. ``to_dict`` gives the CLI's ``--json`` form.
    """

    name: str
    surface: OpenPBRSurface
    errors: FitErrors
    min_materialx: str
    n_model_lobes: int
    model: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "target": TARGET,
            "model": self.model,
            "modelLobeCount": self.n_model_lobes,
            "openPbrSurface": self.surface.to_dict(),
            "fit": _fit_errors(self.errors),
            "minMaterialXVersion": self.min_materialx,
        }


def _fit_errors(errors: FitErrors) -> dict[str, float]:
    """The lobe target's error keys, without its per-lobe error (there are no lobes here)."""
    return {k: v for k, v in errors.to_dict().items() if k != "lobeAlbedoMaxError"}


def provenance(stack: tm_core.Stack, fit: OpenPBRFit, materialx: str = MIN_MATERIALX
               ) -> dict[str, Any]:
    """The provenance record of one OpenPBR material (the lobe target's keys that apply, and
    ``target``); ``materialx`` is the release asked for (the file needs ``MIN_MATERIALX``)."""
    return {
        "sourceStack": stack_to_json(stack),
        "layertmVersion": layertm_version(),
        "target": TARGET,
        "model": fit.model,
        "modelLobeCount": int(fit.n_model_lobes),
        "materialx": materialx,
        "minMaterialXVersion": MIN_MATERIALX,
        "preview": "UsdPreviewSurface single-lobe approximation (lossy)",
        "fit": {**_fit_errors(fit.errors), "thetaGridDeg": "0:88:2,89"},
    }


def preview(s: OpenPBRSurface) -> usd.PreviewParams:
    """The UsdPreviewSurface values by the lobe target's rule (``usd_export.usd.preview_params``):
    the coat and the metal as GGX lobes of their alphas, the fuzz as a matte part, each with its
    albedo at normal incidence as it reaches the viewer."""
    metal, coat, fuzz = surface.part_albedos(s, np.array([1.0]))[:, 0, :]
    grey = (0.0, 0.0, 0.0)
    parts = [GSLobe(grey, grey, 5.0, surface.main_alpha(s)),
             GSLobe(grey, grey, 5.0, surface.coat_alpha(s)),
             GSLobe(grey, grey, 5.0, 1.0)]
    return usd.preview_params(parts, [tuple(metal), tuple(coat), tuple(fuzz)])


def convert_openpbr(stacks: Sequence[tm_core.Stack], fmt: str, *,
                    names: Sequence[str] | None = None, model: str = DEFAULT_MODEL,
                    sphere: bool = True, materialx: str = MIN_MATERIALX) -> Any:
    """Fit one ``open_pbr_surface`` per stack and serialise them as one material library.

    Parameters
    ----------
    stacks : sequence of tm_core.Stack   at least one, each with a conductor base
    fmt : "usda" | "usdc" | "mtlx"
    names : sequence of str, optional     material names (default: ``stack.name`` or "Material"),
                                          sanitised and made unique
    model : str                           the tm_core model fitted (default tmx), recorded in the
                                          provenance
    sphere : bool                         add a preview sphere per material (USD formats)
    materialx : str                       the oldest MaterialX that must read the files, one of
                                          ``usd_export.versions.MATERIALX_VERSIONS`` with
                                          ``open_pbr_surface`` (1.39 or later; recorded in the
                                          provenance; the document is version 1.39 in any case)

    Returns
    -------
    usd_export.ConvertResult   ``data`` (bytes; same input, same bytes) and one
                               :class:`OpenPBRReport` per stack in ``materials``.

    Raises
    ------
    ValueError   bad ``fmt``, ``materialx`` (1.38 has no ``open_pbr_surface``) or ``names``
                 length, no stacks, a stack without a conductor base or one the model rejects
                 (the message names the parameter).
    """
    from usd_export import ConvertResult

    if not versions.supports(materialx, "open_pbr_surface"):
        raise ValueError(f"materialx: the openpbr target needs MaterialX {MIN_MATERIALX} or later "
                         f"(open_pbr_surface), got {materialx}")
    stacks = list(stacks)
    final = library_names(stacks, fmt, names)   # checks fmt, stacks and names
    fits = [fit_openpbr(s, model) for s in stacks]
    reports = tuple(OpenPBRReport(name, f.surface, f.errors, MIN_MATERIALX, f.n_model_lobes,
                                  f.model) for name, f in zip(final, fits, strict=True))
    from usd_export.openpbr.files import OpenPBRMaterial, to_mtlx_bytes, to_usd_bytes

    mats = [OpenPBRMaterial(name, f.surface, provenance(stack, f, materialx), preview(f.surface))
            for name, stack, f in zip(final, stacks, fits, strict=True)]
    data = to_mtlx_bytes(mats) if fmt == "mtlx" else to_usd_bytes(mats, fmt, sphere)
    # ConvertResult types its reports as the lobe target's MaterialReport; these have the
    # fields the service reads (name, errors, min_materialx, n_model_lobes, model, to_dict).
    return ConvertResult(data, fmt, reports)  # type: ignore[arg-type]
