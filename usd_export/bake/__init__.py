"""usd_export.bake: a stack whose parameters vary over a surface, baked to texture maps.

Entry points
------------
bake(stack, maps, out_dir, *, size=None, tile=256, half=False, max_lobes=8, model="tmx",
     materialx=None, tolerance=0.0025, scheduler=None, workers=None) -> BakeResult
    One topology for the whole surface, fits on a grid over the varying parameters with the
    interpolation error measured (:mod:`.solve`), the node inputs interpolated per texel in
    tiles run locally or on Dask (:mod:`.engine`), one OpenEXR map per varying node input and a
    ``material.mtlx`` / ``material.usda`` reading them (:mod:`.run`; docs/bake.md).
Parameter, ParameterMap
    What varies: a field of one layer (``Parameter.from_path("layers[1].thickness")``) and its
    (H, W) values.
read_channels(path), exr_bytes(channels, tile=..., half=...)
    The image I/O (:mod:`.images`).

Example
-------
(A bake writes files and takes seconds: see docs/bake.md, section 7, and the tests.)

    stack = tm_core.Stack((tm_core.Dielectric(1.5, 0.1),
                           tm_core.Medium(1.0, 0.755, (0.0, 0.1, 0.3), 0.9),
                           tm_core.Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.05)))
    dust = ParameterMap(Parameter.from_path("layers[1].thickness"),
                        np.linspace(0.2, 2.0, 64 * 64).reshape(64, 64))
    result = bake(stack, [dust], "out/", workers=1)
    result.maps[0].path, result.interpolation_error      # ('maps/lobe1.color0.exr', ...)
"""

from __future__ import annotations

from usd_export.bake.images import ImageError, exr_bytes, read_channels
from usd_export.bake.run import DEFAULT_TILE, BakeResult, MapInfo, ParameterMap, bake
from usd_export.bake.solve import DEFAULT_MAX_FITS, DEFAULT_TOLERANCE, Grid, Parameter

__all__ = [
    "DEFAULT_MAX_FITS",
    "DEFAULT_TILE",
    "DEFAULT_TOLERANCE",
    "BakeResult",
    "Grid",
    "ImageError",
    "MapInfo",
    "Parameter",
    "ParameterMap",
    "bake",
    "exr_bytes",
    "read_channels",
]
