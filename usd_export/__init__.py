"""usd_export: layered stacks as USD / MaterialX materials.

Entry points
------------
convert(stacks, fmt, *, max_lobes=DEFAULT_MAX_LOBES, sphere=True, names=None, model=...,
        materialx=DEFAULT_MATERIALX, view_scale=True, view_roughness=True,
        energy_curves=True) -> ConvertResult
    Fit each stack to a network of MaterialX BSDF nodes (``usd_export.network``) and serialise
    them as one ``.usda`` / ``.usdc`` material library or one ``.mtlx`` document (bytes,
    deterministic), readable by MaterialX ``materialx`` and newer (``usd_export.versions``; the
    default, "1.38", loads in 1.38.10 and every 1.39.x). The conventions: docs/export.md.
node_inputs(network) -> [(node_name, input_name, type, value)]
    Every value input the writers write, in order, with the node names both files use.
TextureRef(path, channel), MaterialSpec; materialx.to_mtlx_bytes, usd.to_usd_bytes
    The writers, for a caller with its own network (the bake): ``MaterialSpec.textures`` maps
    ``(node_name, input_name)`` to an image that replaces the input's constant.
fit_stack(stack, max_lobes=DEFAULT_MAX_LOBES, model=DEFAULT_MODEL, *, materialx=...,
          topology=None, groups=None, view_scale=True, view_roughness=True,
          energy_curves=True) -> MaterialFit
    Only the fit, with its errors (``usd_export.pipeline``).
network.evaluate / network.albedo
    NumPy evaluator of the exported network as MaterialX GLSL renders it (the measuring stick).
write_atomic(path, data)
    Atomic file output (temp file in the same directory + os.replace).

``DEFAULT_MAX_LOBES`` (8) is the one default number of exported lobes, here and in the service;
the default ``model`` is ``tm_core.api.DEFAULT_MODEL`` (tmx).

Importing this package loads NumPy and tm_core only; pxr and MaterialX are imported on first
use and cached (``warm_up()`` pays that cost up front).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import tm_core
from tm_core.api import DEFAULT_MODEL
from usd_export import versions
from usd_export.fit import DEFAULT_MAX_LOBES
from usd_export.io import write_atomic
from usd_export.material import (
    PREVIEW_NODE,
    MaterialSpec,
    PreviewParams,
    TextureRef,
    node_inputs,
    preview_params,
    written_nodes,
)
from usd_export.names import material_name, sanitize, unique_names
from usd_export.network import GSLobe, Layer, Leaf, Network, Node, Scale
from usd_export.pipeline import BALANCE, FitErrors, MaterialFit, fit_stack
from usd_export.versions import DEFAULT_MATERIALX, MATERIALX_VERSIONS

__all__ = [
    "BALANCE",
    "DEFAULT_MATERIALX",
    "DEFAULT_MAX_LOBES",
    "FORMATS",
    "MATERIALX_VERSIONS",
    "MEDIA_TYPES",
    "PREVIEW_NODE",
    "ConvertResult",
    "FitErrors",
    "GSLobe",
    "MaterialFit",
    "MaterialReport",
    "MaterialSpec",
    "Network",
    "PreviewParams",
    "TextureRef",
    "convert",
    "fit_stack",
    "format_from_path",
    "layertm_version",
    "library_names",
    "material_name",
    "min_materialx_version",
    "node_inputs",
    "normal_albedo",
    "preview_params",
    "provenance",
    "sanitize",
    "stack_to_json",
    "unique_names",
    "versions",
    "warm_up",
    "write_atomic",
]

FORMATS = ("usda", "usdc", "mtlx")
#: Media type of each format, checked against the IANA registry: ``model/vnd.usda`` is
#: registered (Pixar, 2022) for USD's text encoding; the binary crate encoding has no registration
#: (``model/vnd.usdz+zip`` is the zip package, another format), hence RFC 2046's generic binary
#: type; MaterialX documents are XML and no MaterialX type is registered (RFC 7303, not an
#: unregistered ``x-`` type: RFC 6648). The HTTP service sends these.
MEDIA_TYPES = {
    "usda": "model/vnd.usda",
    "usdc": "application/octet-stream",
    "mtlx": "application/xml",
}


def layertm_version() -> str:
    """The installed package's version, recorded in the provenance ("0+unknown" if none)."""
    try:
        return metadata.version("layertm")
    except metadata.PackageNotFoundError:  # pragma: no cover - source checkout without install
        return "0+unknown"


def format_from_path(path: str | Path) -> str:
    """``"usda"``, ``"usdc"`` or ``"mtlx"`` from a file name's extension (case-insensitive)."""
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in FORMATS:
        raise ValueError(f"output: unknown format {Path(path).suffix or '(none)'!r} for {path}; "
                         "use .usda, .usdc or .mtlx")
    return ext


def _spectral(v: tuple[float, ...] | float) -> float | list[float]:
    """One number for one channel, else a list (the stack-file form)."""
    if not isinstance(v, tuple):
        return float(v)
    return float(v[0]) if len(v) == 1 else [float(x) for x in v]


def stack_to_json(stack: tm_core.Stack) -> str:
    """The stack as compact JSON in the ``layertm`` stack-file format (conductors as ior/k)."""
    layers: list[dict[str, Any]] = []
    for layer in stack.layers:
        if isinstance(layer, tm_core.Dielectric):
            layers.append({"type": "dielectric", "ior": layer.ior, "alpha": layer.alpha})
        elif isinstance(layer, tm_core.Medium):
            layers.append({"type": "medium", "thickness": layer.thickness,
                           "sigma_s": _spectral(layer.sigma_s),
                           "sigma_a": _spectral(layer.sigma_a),
                           "g": layer.g})
        elif isinstance(layer, tm_core.Conductor):
            layers.append({"type": "conductor", "ior": _spectral(layer.ior),
                           "k": _spectral(layer.k), "alpha": layer.alpha})
        else:
            layers.append({"type": "diffuse", "albedo": _spectral(layer.albedo)})
    doc: dict[str, Any] = {"name": stack.name, "ambient_ior": stack.ambient_ior, "layers": layers}
    return json.dumps(doc, separators=(",", ":"), sort_keys=False, allow_nan=False)


def _nodes_dict(network: Network) -> list[dict[str, Any]]:
    """The leaf nodes as written: name, category and inputs (the ``--json`` report's form)."""
    nodes, _ = written_nodes(network)
    return [{"node": n.name, "category": n.category,
             "inputs": {name: list(v) if isinstance(v, tuple) else v for name, _, v in n.inputs}}
            for n in nodes if n.inputs and n.type == "BSDF"]


def _scales_dict(node: Node, at: str = "root") -> list[dict[str, Any]]:
    """Every view scale of the tree (where it sits, its curve): the ``--json`` report's form."""
    if isinstance(node, Scale):
        return [{"on": at, **node.view.to_dict()}] + _scales_dict(node.child, at)
    if isinstance(node, Layer):
        return _scales_dict(node.top, "coat") + _scales_dict(node.base, "base")
    return []


@dataclass(frozen=True)
class MaterialReport:
    """What was exported for one stack: its name, network, fit errors and needs.

    ``min_materialx`` is the oldest MaterialX release line that reads the file written
    ("1.38", "1.39" or "1.39.5": the document's version and the inputs its nodes use);
    ``n_model_lobes`` the model's lobe count; ``model`` the model's name. ``lobes`` are the
    network's leaf nodes. ``to_dict`` gives the CLI's ``--json`` form.
    """

    name: str
    network: Network
    errors: FitErrors
    min_materialx: str
    n_model_lobes: int
    model: str

    @property
    def lobes(self) -> tuple[Leaf, ...]:
        """The leaf BSDF nodes, in the order written."""
        return self.network.leaves

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "model": self.model,
            "modelLobeCount": self.n_model_lobes,
            "lobeCount": len(self.lobes),
            "lobes": _nodes_dict(self.network),
            "viewScales": _scales_dict(self.network.root),
            "fit": self.errors.to_dict(),
            "minMaterialXVersion": self.min_materialx,
        }


@dataclass(frozen=True)
class ConvertResult:
    """The serialised file and one report per material, in input order."""

    data: bytes
    fmt: str
    materials: tuple[MaterialReport, ...]

    @property
    def media_type(self) -> str:
        return MEDIA_TYPES[self.fmt]


def min_materialx_version(fit: MaterialFit, materialx: str = DEFAULT_MATERIALX) -> str:
    """The oldest MaterialX that reads ``fit``'s network written for ``materialx``.

    The later of the document's version (``versions.document_version``: a "1.39" document is
    refused by 1.38) and the inputs the nodes write (``versions.FEATURES``). ValueError (naming
    ``materialx``) if the network writes an input ``materialx`` lacks.
    """
    from usd_export.materialx import check_features

    need = check_features(fit.network, materialx)
    doc = versions.document_version(materialx)
    return need if versions.at_least(need, doc) else doc


def provenance(stack: tm_core.Stack, fit: MaterialFit,
               materialx: str = DEFAULT_MATERIALX) -> dict[str, Any]:
    """The provenance record of one exported material (docs/export.md, section 7)."""
    return {
        "sourceStack": stack_to_json(stack),
        "layertmVersion": layertm_version(),
        "model": fit.model,
        "modelLobeCount": int(fit.n_model_lobes),
        "lobeCount": len(fit.lobes),
        "materialx": materialx,
        "minMaterialXVersion": min_materialx_version(fit, materialx),
        "preview": "UsdPreviewSurface single-lobe approximation (lossy)",
        "fit": {**fit.errors.to_dict(), "thetaGridDeg": "0:88:2,89"},
    }


def normal_albedo(fit: MaterialFit) -> tuple[tuple[float, float, float], ...]:
    """Each exported lobe's RGB directional albedo at normal incidence (grey for one channel)."""
    out = []
    for e in fit.lobe_albedo:
        c = [float(v) for v in e[0]]
        r, g, b = c * 3 if len(c) == 1 else c
        out.append((r, g, b))
    return tuple(out)


def warm_up() -> None:
    """Import pxr and MaterialX and load the MaterialX data library now (about 0.3 s)."""
    from usd_export import materialx, usd

    usd.load_pxr()
    materialx.data_library()


def library_names(stacks: Sequence[tm_core.Stack], fmt: str,
                  names: Sequence[str] | None = None) -> list[str]:
    """The checked material names of a library of ``stacks`` in format ``fmt``.

    ``names`` (default: each stack's name, else "Material") sanitised and made unique
    (``unique_names``). ValueError naming ``fmt`` (not one of ``FORMATS``), ``stacks`` (none)
    or ``names`` (not one per stack).
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt: must be one of {list(FORMATS)}, got {fmt!r}")
    if not stacks:
        raise ValueError("stacks: need at least one stack")
    raw = list(names) if names is not None else [material_name(s.name) for s in stacks]
    if len(raw) != len(stacks):
        raise ValueError(f"names: expected {len(stacks)} names, got {len(raw)}")
    return unique_names(raw)


def convert(stacks: Sequence[tm_core.Stack], fmt: str, *, max_lobes: int = DEFAULT_MAX_LOBES,
            sphere: bool = True, names: Sequence[str] | None = None,
            model: str = DEFAULT_MODEL,
            balance: float | None = BALANCE,
            materialx: str = DEFAULT_MATERIALX, view_scale: bool = True,
            view_roughness: bool = True, energy_curves: bool = True) -> ConvertResult:
    """Fit and serialise ``stacks`` as one material library.

    Parameters
    ----------
    stacks : sequence of tm_core.Stack   at least one
    fmt : "usda" | "usdc" | "mtlx"
    max_lobes : int >= 1                  at most this many exported lobes per material
    sphere : bool                         add a preview sphere per material (USD formats)
    names : sequence of str, optional     material names (default: ``stack.name`` or "Material"),
                                          sanitised and made unique
    model : str                           the tm_core model the lobes come from (default
                                          ``tm_core.api.DEFAULT_MODEL``, tmx); recorded as
                                          ``model`` in each material's provenance
    balance : float >= 0 or None          joint colour balance weight (``fit_stack``); None or
                                          0: every lobe fitted on its own
    materialx : str                       the oldest MaterialX that must read the output, one of
                                          ``MATERIALX_VERSIONS`` (default ``DEFAULT_MATERIALX``,
                                          "1.38": loads in 1.38.10 and every 1.39.x; "1.39.5"
                                          allows retroreflective lobes); the document's version
                                          and the provenance say which
    view_scale : bool                     multiply the network by colour curves of N.V so that
                                          its albedo follows the model's (``usd_export.view``,
                                          default True); False writes the tree of lobes alone
    view_roughness : bool                 with the view scales, a lobe whose model roughness
                                          varies with the angle gets a roughness curve of N.V
                                          (default True; ``fit_stack``)
    energy_curves : bool                  with the view scales, each lobe of a sum of two or
                                          more gets a grey curve of N.V of its own that brings
                                          its albedo to its model lobes' (default True;
                                          ``fit_stack``)

    Returns
    -------
    ConvertResult   ``data`` (bytes, same input -> same bytes), ``materials`` reports.

    Raises
    ------
    ValueError          bad ``fmt``, ``materialx``, ``max_lobes``, ``names`` length,
                        ``balance``, no stacks, or a stack the model rejects (the message
                        names the parameter).
    FloatingPointError  the model returned non-finite lobes for a stack (``fit_lobes``).
    """
    stacks = list(stacks)
    final = library_names(stacks, fmt, names)
    versions.check_materialx(materialx)
    fits = [fit_stack(s, max_lobes, model, balance=balance, materialx=materialx,
                      view_scale=view_scale, view_roughness=view_roughness,
                      energy_curves=energy_curves)
            for s in stacks]  # checks max_lobes
    reports = tuple(MaterialReport(name, fit.network, fit.errors,
                                   min_materialx_version(fit, materialx), fit.n_model_lobes,
                                   fit.model)
                    for name, fit in zip(final, fits, strict=True))
    specs = [MaterialSpec(name, fit.network, provenance(stack, fit, materialx),
                          preview_params(fit.lobes, normal_albedo(fit)))
             for name, stack, fit in zip(final, stacks, fits, strict=True)]
    if fmt == "mtlx":
        from usd_export.materialx import to_mtlx_bytes

        data = to_mtlx_bytes(specs, materialx=materialx)
    else:
        from usd_export.usd import to_usd_bytes

        data = to_usd_bytes(specs, fmt, sphere, materialx=materialx)
    return ConvertResult(data, fmt, reports)
