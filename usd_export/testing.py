"""Test support for the exporter, shipped with the package like ``tm_core.testing``.

Nothing in ``usd_export`` imports this module; the test-suite does, and so may a user who wants
to check an exported file the same way.

* :func:`synthetic_lobes` maps any stack to a fixed, smooth, angle-dependent 4-lobe mixture with
  the same structure as TM6's (an exact top-interface lobe, a primary base lobe whose roughness
  grows towards grazing, a forward lobe and a retroreflective backward lobe), so the exporter
  can be tested without the physics models. Give it a name for a ``with`` block::

      with tm_core.api.MODELS.registered("synthetic", synthetic_lobes) as name:
          usd_export.convert([stack], "usda", model=name)

* :func:`usd_material_to_mtlx` rebuilds a MaterialX document from a UsdShade material, the check
  of a USD network against MaterialX that usd-core cannot do itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import tm_core
from tm_core.lobes import Lobes, TopLobe

__all__ = ["synthetic_lobes", "usd_material_to_mtlx"]


def synthetic_lobes(stack: tm_core.Stack, cos_theta_i: np.ndarray) -> Lobes:
    """Four lobes for incident cosines (...): top (exact, eta 1.5, alpha 0.1), base, forward, retro.

    The base colour comes from the stack's channel count (grey for one channel).
    """
    mu = np.asarray(cos_theta_i, dtype=float)
    c = stack.n_channels
    tint = np.array([0.9, 0.6, 0.3])[:c] if c == 3 else np.full(c, 0.7)
    t = (0.7 + 0.3 * mu)[..., None]                              # a gentle fall to grazing
    e_top = np.full(mu.shape + (c,), 0.04)                       # marker: bsdf computes the FGD
    e_base = tint * (0.85 * t)
    e_fwd = tint * (0.05 * t)
    e_back = tint * (0.03 * (0.5 + 0.5 * mu))[..., None]
    energy = np.stack([e_top, e_base, e_fwd, e_back], axis=-2)
    alpha = np.stack(np.broadcast_arrays(np.full(mu.shape, 0.1), 0.3 + 0.15 * (1.0 - mu),
                                         np.full(mu.shape, 0.8), np.full(mu.shape, 1.0)), axis=-1)
    return Lobes(
        cos_theta_i=mu,
        energy=energy,
        alpha=alpha,
        retro=np.array([False, False, False, True]),
        flux=("primary", "primary", "forward", "backward"),
        component=np.array([0, 1, 1, 1]),
        normalized=True,
        top=TopLobe(eta=np.full(c, 1.5), kappa=np.zeros(c), alpha=0.1),
    )


def usd_material_to_mtlx(material: Any) -> Any:
    """Rebuild a MaterialX document from a UsdShade material's ``outputs:mtlx:surface`` network.

    usd-core cannot read MaterialX, so this is how the tests check a UsdShade network against it
    (docs/export.md, section 5): walk from the terminal to every
    shader, instantiate each ``info:id`` nodedef from the MaterialX data library, copy the
    authored inputs with the nodedef's types and turn USD connections into ``nodename``
    references (a NodeGraph output is followed through to the node that feeds it). Returns the
    document, with the data library set, holding one ``surfacematerial`` named after the prim.

    Raises
    ------
    ValueError   an unknown ``info:id``, an input the nodedef does not declare, or a broken
                 connection (what a MaterialX consumer would reject).
    """
    import MaterialX as mx
    from pxr import UsdShade

    from usd_export.materialx import data_library

    lib = data_library()
    doc = mx.createDocument()
    doc.setDataLibrary(lib)
    mat = UsdShade.Material(material)
    made: dict[str, Any] = {}

    def resolve(output: Any) -> Any:
        """The UsdShade.Shader behind a connectable output (through NodeGraph outputs)."""
        prim = output.GetPrim()
        if prim.IsA(UsdShade.Shader):
            return UsdShade.Shader(prim)
        if prim.IsA(UsdShade.NodeGraph):
            src = output.GetConnectedSources()[0]
            if not src:
                raise ValueError(f"{output.GetAttr().GetPath()}: not connected")
            return resolve(src[0].source.GetOutput(src[0].sourceName))
        raise ValueError(f"{prim.GetPath()}: connection to a non-shader")

    def node(shader: Any) -> Any:
        """The MaterialX node of a UsdShade shader (made once, its inputs and connections)."""
        path = str(shader.GetPath())
        if path in made:
            return made[path]
        sid = shader.GetIdAttr().Get()
        nd = lib.getNodeDef(sid)
        if nd is None:
            raise ValueError(f"{path}: unknown MaterialX nodedef {sid!r}")
        name = path.strip("/").replace("/", "_")
        n = doc.addNodeInstance(nd, name)
        made[path] = n
        for inp in shader.GetInputs():
            iname = inp.GetBaseName()
            decl = nd.getActiveInput(iname)
            if decl is None:
                raise ValueError(f"{path}: input {iname!r} not declared by {sid}")
            sources = inp.GetConnectedSources()[0]
            if sources:
                up = resolve(sources[0].source.GetOutput(sources[0].sourceName))
                n.setConnectedNode(iname, node(up))
                n.getInput(iname).setType(decl.getType())
            else:
                value = inp.Get()
                mtype = decl.getType()
                if mtype == "color3":
                    n.setInputValue(iname, mx.Color3(*[float(v) for v in value]))
                elif mtype == "vector2":
                    n.setInputValue(iname, mx.Vector2(*[float(v) for v in value]))
                elif mtype == "boolean":
                    n.setInputValue(iname, bool(value))
                elif mtype == "float":
                    n.setInputValue(iname, float(value))
                elif mtype == "integer":
                    n.setInputValue(iname, int(value))
                elif mtype == "vector4":
                    n.setInputValue(iname, mx.Vector4(*[float(v) for v in value]))
                elif mtype == "string":
                    n.setInputValue(iname, str(value))
                elif mtype == "filename":
                    n.setInputValue(iname, str(getattr(value, "path", value)), "filename")
                else:
                    raise ValueError(f"{path}: unsupported input type {mtype} for {iname!r}")
        return n

    terminal = mat.GetSurfaceOutput("mtlx")
    src = terminal.GetConnectedSources()[0]
    if not src:
        raise ValueError(f"{material}: outputs:mtlx:surface is not connected")
    surf = node(resolve(src[0].source.GetOutput(src[0].sourceName)))
    doc.addMaterialNode(mat.GetPrim().GetName(), surf)
    return doc
