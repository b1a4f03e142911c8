"""Hand-made baked-material folders for the preview's tests: the bake's own writers
(``usd_export.materialx.to_mtlx_bytes`` with ``TextureRef`` inputs, ``usd_export.bake.exr_bytes``
maps), with maps chosen by the test instead of fitted, so that the reader and the per-pixel
evaluation are checked against known networks."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from usd_export.bake import exr_bytes
from usd_export.material import MaterialSpec, TextureRef, node_inputs
from usd_export.materialx import to_mtlx_bytes
from usd_export.network import Add, DielectricBsdf, GSLobe, Layer, Network

#: A coat over two Schlick lobes, the layout the exporter writes.
COATED = Network(Layer(DielectricBsdf(1.5, 0.08), Add((
    GSLobe((0.9, 0.6, 0.2), (0.3, 0.1, 0.0), 5.0, 0.25, weight=0.8),
    GSLobe((0.2, 0.12, 0.05), (0.0, 0.05, 0.02), 3.0, 0.7, weight=0.9),
))))
#: The same layout with other values in the inputs of ``MAPPED`` (the second half of a step).
COATED_B = Network(Layer(DielectricBsdf(1.5, 0.3), Add((
    GSLobe((0.3, 0.5, 0.8), (0.1, 0.2, 0.3), 5.0, 0.12, weight=0.6),
    GSLobe((0.05, 0.1, 0.3), (0.0, 0.05, 0.02), 3.0, 0.5, weight=0.9),
))))

#: (node, input, leaf index, field) of the inputs the folders map.
MAPPED = (("lobe0", "roughness", 0, "alpha"), ("lobe1", "color0", 1, "color0"),
          ("lobe1", "color90", 1, "color90"), ("lobe1", "roughness", 1, "alpha"),
          ("lobe1", "weight", 1, "weight"), ("lobe2", "color0", 2, "color0"),
          ("lobe2", "roughness", 2, "alpha"))


def value(net: Network, leaf: int, field: str) -> np.ndarray:
    """A leaf field of ``net`` as an array ((3,) colour or scalar)."""
    return np.asarray(getattr(net.leaves[leaf], field), dtype=float)


def write_folder(folder: Path, planes: Mapping[tuple[str, str], np.ndarray],
                 net: Network = COATED, name: str = "handmade") -> Path:
    """Write ``folder``/material.mtlx reading ``planes[(node, input)]`` ((H, W) or (H, W, 3)
    arrays) from maps/<node>.<input>.exr; the other inputs keep ``net``'s values."""
    (folder / "maps").mkdir(parents=True, exist_ok=True)
    textures = {}
    for (node, iname), arr in planes.items():
        rel = f"maps/{node}.{iname}.exr"
        chans = ({"R": arr[..., 0], "G": arr[..., 1], "B": arr[..., 2]} if arr.ndim == 3
                 else {"Y": arr})
        (folder / rel).write_bytes(exr_bytes(chans, tile=8))
        textures[(node, iname)] = TextureRef(rel, "RGB" if arr.ndim == 3 else "R")
    spec = MaterialSpec(name, net, {"model": "tmx"}, None, textures)
    (folder / "material.mtlx").write_bytes(to_mtlx_bytes([spec]))
    return folder


def planes_of(nets: np.ndarray, size: tuple[int, int]) -> dict[tuple[str, str], np.ndarray]:
    """Maps of every ``MAPPED`` input from an (H, W) array of networks (object array)."""
    h, w = size
    out = {}
    for node, iname, leaf, field in MAPPED:
        first = value(nets[0, 0], leaf, field)
        arr = np.empty((h, w) + first.shape)
        for r in range(h):
            for c in range(w):
                arr[r, c] = value(nets[r, c], leaf, field)
        out[(node, iname)] = arr
    return out


def constant(net: Network = COATED, size: tuple[int, int] = (8, 8)) -> dict:
    """Maps holding ``net``'s values at every texel."""
    nets = np.empty(size, dtype=object)
    nets[...] = [[net] * size[1]] * size[0]
    return planes_of(nets, size)


def step(left: Network = COATED, right: Network = COATED_B, size: tuple[int, int] = (8, 8)
         ) -> dict:
    """Maps holding ``left``'s values in the left half of the columns, ``right``'s in the
    right half."""
    nets = np.empty(size, dtype=object)
    for r in range(size[0]):
        for c in range(size[1]):
            nets[r, c] = left if c < size[1] // 2 else right
    return planes_of(nets, size)


def every_input(net: Network, size: tuple[int, int] = (8, 8)) -> dict:
    """Maps holding ``net``'s value of every numeric input of every node (colours, floats and
    the roughness, whose one channel is written as (alpha, alpha)), the same at every texel."""
    out = {}
    for node, iname, mtype, val in node_inputs(net):
        if mtype == "color3":
            out[(node, iname)] = np.broadcast_to(np.asarray(val, dtype=float), size + (3,))
        elif mtype == "float" or (mtype == "vector2" and iname == "roughness"):
            first = val[0] if isinstance(val, tuple) else val
            out[(node, iname)] = np.full(size, float(first))
    return out
