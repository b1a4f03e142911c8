"""``bake``: a textured stack baked into OpenEXR maps and a material reading them.

Layout of the output folder ``OUT/``::

    OUT/material.mtlx              the material, its varying inputs read through ``image`` nodes
    OUT/material.usda              the same in UsdShade, with the UsdPreviewSurface fallback
                                   reading its inputs through ``UsdUVTexture``
    OUT/maps/<node>.<input>.exr    one tiled OpenEXR map per varying node input (float32, or
                                   half), channels Y (float), R G (vector2) or R G B (color3)
    OUT/.bake/                     the resumable state: manifest.json (the bake's key, the
                                   grid's and every finished tile's SHA-256), grid.npz, tiles/

Every file is written atomically (``usd_export.io.write_atomic``). A re-run with the same
inputs and options into the same folder reuses the grid and every tile whose file still has
the hash the manifest recorded, and recomputes the rest; other inputs or options start the
state afresh. Texel (row, column) of every map is texel (row, column) of the parameter maps.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import tm_core
from usd_export.bake import solve as grid_solve
from usd_export.bake.engine import Engine, InProcess, open_engine
from usd_export.bake.images import exr_bytes
from usd_export.bake.solve import (
    DEFAULT_MAX_FITS,
    DEFAULT_TOLERANCE,
    Grid,
    Parameter,
    interpolate,
)
from usd_export.fit import DEFAULT_MAX_LOBES
from usd_export.io import write_atomic
from usd_export.material import PREVIEW_NODE, MaterialSpec, PreviewParams, TextureRef, node_inputs
from usd_export.network import Network
from usd_export.versions import DEFAULT_MATERIALX, check_materialx

__all__ = ["DEFAULT_TILE", "BakeResult", "MapInfo", "ParameterMap", "bake", "grid_bytes",
           "grid_from_bytes"]

#: Default tile edge in texels: the unit of work of a task and the EXR tile size.
DEFAULT_TILE = 256
STATE = ".bake"
#: Version of the state folder's layout (a change starts the state afresh).
STATE_VERSION = 2  # 2: colours interpolated as colour x weight (tiles of 1 differ)

Progress = Callable[[float], None]


@dataclass(frozen=True)
class ParameterMap:
    """A varying parameter and its value at every texel, (H, W) float64, row 0 at the top."""

    parameter: Parameter
    values: np.ndarray


@dataclass(frozen=True)
class MapInfo:
    """One written map: the node input it feeds, its MaterialX type, file (relative to OUT/),
    channels, and the range of its values."""

    node: str
    input: str
    type: str
    path: str
    channels: tuple[str, ...]
    lo: float
    hi: float


@dataclass(frozen=True)
class BakeResult:
    """What a bake wrote and what it cost.

    maps : the varying inputs' maps; constant inputs are written as values in the documents
    grid_shape : nodes per axis; interpolation_error : the measured bound (albedo, 0-85 deg)
    error_at : the parameter point of that bound; checks : cell centres checked
    fits : fits made; tiles_computed, tiles_reused : tiles of this run
    engine : where the tasks ran; timings : CPU seconds: "solving" (the model) and "fitting"
    (fit + measure) of every fit wherever it ran, and this process's "checking" (the error
    checks, the grid's bookkeeping), "interpolating" (the tiles, when run here) and "writing"
    (maps and documents)
    """

    out_dir: Path
    maps: tuple[MapInfo, ...]
    parameters: tuple[str, ...]
    grid_shape: tuple[int, ...]
    interpolation_error: float
    error_at: tuple[float, ...]
    checks: int
    fits: int
    tiles_computed: int
    tiles_reused: int
    engine: str
    size: tuple[int, int]
    timings: dict[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------- written inputs


def _width(value: Any) -> int:
    if isinstance(value, (bool, str)):
        return 0
    return len(value) if isinstance(value, tuple) else 1


_CHANNELS = {1: ("Y",), 2: ("R", "G"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}


@dataclass(frozen=True)
class _Varying:
    """The varying inputs: entries (node, input, type, width) and their columns in the vector."""

    entries: tuple[tuple[str, str, str, int], ...]
    columns: tuple[np.ndarray, ...]
    pairs: grid_solve.Pairs = ()  # (colour, weight) positions, interpolated as products

    @property
    def all_columns(self) -> np.ndarray:
        return np.concatenate(self.columns) if self.columns else np.zeros(0, dtype=np.intp)


def _varying(grid: Grid) -> tuple[tuple[np.ndarray, ...], np.ndarray, _Varying]:
    """The written inputs' interpolant (fine axes, values (m..., D)) and which inputs vary.

    The inputs of the networks at the grid nodes are upsampled like the leaf vectors (each
    written component is a copy of one leaf field, so this is the interpolated network's
    inputs: tests/usd_export/test_bake.py checks it).
    """
    flat = grid.leaves.reshape(-1, grid.leaves.shape[-1])
    entries = [node_inputs(grid_solve.with_leaf_vector(grid.template, v)) for v in flat]
    values = np.stack([grid_solve.input_vector(e) for e in entries])
    lo, hi = values.min(axis=0), values.max(axis=0)
    moving = (hi - lo) > 1e-12 * np.maximum(1.0, np.abs(hi))
    out, cols, start = [], [], 0
    for node, name, typ, value in entries[0]:
        w = _width(value)
        span = np.arange(start, start + w)
        if w and moving[span].any():
            if typ == "vector2":  # a roughness (alpha, alpha): one map, read as (R, R)
                if np.ptp(values[:, span], axis=1).max() > 0:
                    raise ValueError(f"internal error: {node}.{name} is anisotropic; a bake "
                                     "maps (alpha, alpha) roughness only")
                span = span[:1]
            out.append((node, name, typ, span.size))
            cols.append(span)
        start += w
    previews = grid.previews.reshape(-1, grid.previews.shape[-1])
    values = np.concatenate([values, previews], axis=1)
    for name, typ, w in grid_solve.PREVIEW_INPUTS:
        span = np.arange(start, start + w)
        if (np.ptp(values[:, span], axis=0) > 1e-12).any():
            out.append((PREVIEW_NODE, name, typ, w))
            cols.append(span)
        start += w
    varying = _Varying(tuple(out), tuple(cols))
    coarse = values[:, varying.all_columns].reshape(grid.leaves.shape[:-1] + (-1,))
    pairs = _written_pairs(grid, flat[0], varying.all_columns)
    fine_axes, fine = grid_solve.upsample(grid.axes, coarse, pairs)
    return fine_axes, fine, dataclasses.replace(varying, pairs=pairs)


def _written_pairs(grid: Grid, leaves: np.ndarray, columns: np.ndarray) -> grid_solve.Pairs:
    """The grid's (colour, weight) leaf pairs as positions among the varying inputs ``columns``
    of the written input vector, found by moving each leaf field alone: each written component
    is a copy of one leaf field. A colour whose weight does not vary is left out (its product
    interpolates as the colour itself)."""
    ref = grid_solve.input_vector(node_inputs(grid_solve.with_leaf_vector(grid.template, leaves)))

    @functools.cache
    def copies(i: int) -> list[int]:  # a weight serves all its leaf's colours: moved once
        moved = leaves.copy()
        moved[i] = leaves[i] + 0.0625
        got = grid_solve.input_vector(node_inputs(grid_solve.with_leaf_vector(grid.template,
                                                                              moved)))
        where = np.flatnonzero(got != ref)
        if not np.all(got[where] == moved[i]):
            raise ValueError(f"internal error: leaf field {i} is written other than as a copy")
        return [int(x) for x in where]

    position = {int(col): j for j, col in enumerate(columns)}
    out: list[tuple[int, int]] = []
    for colour, weight in grid.pairs:
        weights = [position[x] for x in copies(weight) if x in position]
        if weights:
            out += [(position[x], weights[0]) for x in copies(colour) if x in position]
    return tuple(out)


# ---------------------------------------------------------------------------- tiles


@dataclass(frozen=True)
class TileJob:
    """One tile's task: interpolate the varying inputs at the tile's parameter values."""

    index: tuple[int, int]
    axes: tuple[np.ndarray, ...]
    values: np.ndarray          # (n..., Dv) the varying inputs at the grid nodes
    points: np.ndarray          # (K, th, tw) parameter values of the tile's texels
    pairs: grid_solve.Pairs = ()  # colours held as colour x weight in ``values``


def tile_values(job: TileJob) -> np.ndarray:
    """The tile's varying input values, (Dv, th, tw) float32 (a Dask task)."""
    return interpolate(job.axes, job.values, job.points, job.pairs).astype(np.float32)


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class _State:
    """OUT/.bake: the manifest (key, grid hash, tile hashes) and the files it vouches for."""

    def __init__(self, out: Path, key: str) -> None:
        self.dir = out / STATE
        self.key = key
        self.manifest: dict[str, Any] = {"version": STATE_VERSION, "key": key, "grid": None,
                                         "tiles": {}}
        path = self.dir / "manifest.json"
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = None
        if isinstance(old, dict) and old.get("key") == key and old.get(
                "version") == STATE_VERSION:
            self.manifest = old
        elif self.dir.exists():
            shutil.rmtree(self.dir)
        (self.dir / "tiles").mkdir(parents=True, exist_ok=True)

    def _save(self) -> None:
        write_atomic(self.dir / "manifest.json",
                     json.dumps(self.manifest, sort_keys=True, indent=1).encode())

    def read(self, name: str, digest: str | None) -> bytes | None:
        """The file's bytes if the manifest vouches for them (same SHA-256), else None."""
        if digest is None:
            return None
        try:
            data = (self.dir / name).read_bytes()
        except OSError:
            return None
        return data if _sha(data) == digest else None

    def grid(self) -> bytes | None:
        return self.read("grid.npz", self.manifest.get("grid"))

    def put_grid(self, data: bytes) -> None:
        write_atomic(self.dir / "grid.npz", data)
        self.manifest["grid"] = _sha(data)
        self._save()

    def tile(self, index: tuple[int, int]) -> bytes | None:
        name = f"{index[0]}_{index[1]}"
        return self.read(f"tiles/{name}.npy", self.manifest["tiles"].get(name))

    def put_tile(self, index: tuple[int, int], data: bytes) -> None:
        name = f"{index[0]}_{index[1]}"
        write_atomic(self.dir / "tiles" / f"{name}.npy", data)
        self.manifest["tiles"][name] = _sha(data)
        self._save()


# ---------------------------------------------------------------------------- the bake


def resample(values: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear resampling of an (H, W) map to ``size`` = (W', H'), texel centres aligned."""
    h, w = values.shape
    width, height = size
    if (width, height) == (w, h):
        return values
    from scipy import ndimage

    ys = (np.arange(height) + 0.5) * (h / height) - 0.5
    xs = (np.arange(width) + 0.5) * (w / width) - 0.5
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    return np.asarray(ndimage.map_coordinates(values, [yy, xx], order=1, mode="nearest"),
                      dtype=float)


def _key(stack: tm_core.Stack, maps: Sequence[ParameterMap], options: Mapping[str, Any]
         ) -> str:
    from usd_export import layertm_version, stack_to_json

    h = hashlib.sha256()
    h.update(json.dumps({"stack": stack_to_json(stack), "options": dict(options),
                         "version": layertm_version(), "state": STATE_VERSION},
                        sort_keys=True).encode())
    for m in maps:
        h.update(m.parameter.path.encode())
        h.update(np.ascontiguousarray(m.values, dtype=np.float64).tobytes())
    return h.hexdigest()


def grid_bytes(grid: Grid) -> bytes:
    """The solved grid as ``.npz`` bytes (OUT/.bake/grid.npz): axes, leaf and preview vectors,
    the error and its point, the counts (the template network is re-fitted on reading)."""
    buf = io.BytesIO()
    arrays = {f"axis{k}": ax for k, ax in enumerate(grid.axes)}
    arrays.update(leaves=grid.leaves, previews=grid.previews, error=np.array([grid.error]),
                  error_at=np.array(grid.error_at, dtype=float),
                  counts=np.array([grid.checks, grid.fits]))
    np.savez(buf, allow_pickle=False, **arrays)
    return buf.getvalue()


def grid_from_bytes(data: bytes, template: Network, n_axes: int) -> Grid:
    """The :class:`Grid` of :func:`grid_bytes`, with ``template`` (the centre's free fit)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        axes = tuple(np.array(z[f"axis{k}"]) for k in range(n_axes))
        leaves = np.array(z["leaves"])
        pairs = grid_solve.weighted_colours(template)
        fine_axes, fine = grid_solve.upsample(axes, leaves, pairs)
        return Grid(axes, leaves, np.array(z["previews"]), fine_axes, fine, template,
                    float(z["error"][0]),
                    tuple(float(x) for x in z["error_at"]), int(z["counts"][0]),
                    int(z["counts"][1]), {}, pairs)


def _checked_maps(maps: Sequence[ParameterMap], size: tuple[int, int] | None
                  ) -> tuple[list[ParameterMap], tuple[int, int]]:
    if not maps:
        raise ValueError("maps: a bake needs at least one parameter map")
    shapes = {np.shape(m.values) for m in maps}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"maps: need (H, W) maps of one size, got {sorted(shapes)}")
    h, w = next(iter(shapes))
    out_size = (w, h) if size is None else (int(size[0]), int(size[1]))
    if min(out_size) < 1:
        raise ValueError(f"size: must be at least 1 x 1 texel, got {out_size}")
    out = []
    for m in maps:
        v = np.asarray(m.values, dtype=float)
        if not np.isfinite(v).all():
            r, c = (int(x) for x in np.argwhere(~np.isfinite(v))[0])
            raise ValueError(f"{m.parameter.path}: texel (row {r}, column {c}) is not finite")
        out.append(ParameterMap(m.parameter, resample(v, out_size)))
    return out, out_size


def _tiles(size: tuple[int, int], tile: int) -> list[tuple[int, int]]:
    width, height = size
    return [(ty, tx) for ty in range(-(-height // tile)) for tx in range(-(-width // tile))]


def bake(stack: tm_core.Stack, maps: Sequence[ParameterMap], out_dir: str | Path, *,
         size: tuple[int, int] | None = None, tile: int = DEFAULT_TILE, half: bool = False,
         max_lobes: int = DEFAULT_MAX_LOBES, model: str = tm_core.api.DEFAULT_MODEL,
         materialx: str = DEFAULT_MATERIALX, tolerance: float = DEFAULT_TOLERANCE,
         max_fits: int = DEFAULT_MAX_FITS, name: str | None = None,
         scheduler: str | None = None, workers: int | None = None,
         engine: Engine | None = None,
         progress: Callable[[str, int, int], None] | None = None) -> BakeResult:
    """Bake ``stack`` with its parameters varying per texel into ``out_dir`` (module doc).

    Parameters
    ----------
    stack : tm_core.Stack     the base stack (the parameters' own values in it are ignored)
    maps : ParameterMap(s)    each varying parameter's values, all (H, W)
    out_dir : folder          created if missing (its parent must exist)
    size : (W, H), optional   output texels (default: the maps' size; else bilinear resampling)
    tile : int                texels per tile edge (task size and EXR tile), >= 16
    half : bool               16-bit float maps (about 3 significant digits) instead of 32-bit
    max_lobes, model, materialx : as ``usd_export.fit_stack`` / ``convert``
    tolerance : float         bound on the interpolation error (albedo, 0-85 deg), > 0
    max_fits : int            bound on the grid's fits (the refinement stops there; the
                              error measured says what that left), >= 1
    name : str, optional      material name (default: the stack's, else "Material")
    scheduler, workers        where the tasks run (:func:`usd_export.bake.engine.open_engine`)
    engine : Engine, optional an engine already open (e.g. ``OnDask(client, ...)``) instead
    progress : callable(phase, done, total), optional

    Returns
    -------
    BakeResult

    Raises
    ------
    ValueError   bad maps (sizes, non-finite texels), size, tile, tolerance or a stack the
                 model rejects; nothing is written (``out_dir`` is removed again if this call
                 created it and the bake fails, except on KeyboardInterrupt, which keeps the
                 resumable state).
    """
    if isinstance(tile, bool) or int(tile) != tile or not 16 <= tile <= 4096:
        raise ValueError(f"tile: must be an integer in [16, 4096], got {tile!r}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance: must be > 0, got {tolerance!r}")
    if isinstance(max_fits, bool) or int(max_fits) != max_fits or max_fits < 1:
        raise ValueError(f"max_fits: must be an integer >= 1, got {max_fits!r}")
    limits = (float(tolerance), int(max_fits))
    check_materialx(materialx)
    checked, out_size = _checked_maps(maps, size)
    out = Path(out_dir)
    created = not out.exists()
    try:
        if engine is not None:
            return _bake(stack, checked, out, out_size, int(tile), half, max_lobes, model,
                         materialx, limits, name, engine, progress)
        with open_engine(scheduler, workers) as eng:
            return _bake(stack, checked, out, out_size, int(tile), half, max_lobes, model,
                         materialx, limits, name, eng, progress)
    except Exception:
        if created and out.exists():
            shutil.rmtree(out, ignore_errors=True)
        raise


def _bake(stack: tm_core.Stack, maps: list[ParameterMap], out: Path, size: tuple[int, int],
          tile: int, half: bool, max_lobes: int, model: str, materialx: str,
          limits: tuple[float, int], name: str | None, engine: Engine,
          progress: Callable[[str, int, int], None] | None) -> BakeResult:
    clock = time.process_time
    t0 = clock()
    report = progress or (lambda phase, done, total: None)
    params = [m.parameter for m in maps]
    lo = [float(m.values.min()) for m in maps]
    hi = [float(m.values.max()) for m in maps]
    moving = [i for i in range(len(maps)) if hi[i] - lo[i] > 1e-12 * max(1.0, abs(hi[i]))]
    fixed = [i for i in range(len(maps)) if i not in moving]
    base = grid_solve.stack_at(stack, [params[i] for i in fixed], [lo[i] for i in fixed])
    if not moving:
        raise ValueError("maps: every parameter map is constant, so nothing varies over the "
                         "surface (layertm convert exports the constant stack)")
    vmaps = [maps[i] for i in moving]
    vparams = tuple(m.parameter for m in vmaps)
    vlo, vhi = [lo[i] for i in moving], [hi[i] for i in moving]
    options = {"size": list(size), "tile": tile, "half": half, "max_lobes": max_lobes,
               "model": model, "materialx": materialx, "tolerance": limits[0],
               "max_fits": limits[1]}
    out.mkdir(exist_ok=True)
    state = _State(out, _key(base, vmaps, options))
    timings: dict[str, float] = {}
    submitted = [0, 0]

    def run_all(fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        submitted[0] += len(items)

        def done(_i: int, _r: Any) -> None:
            submitted[1] += 1
            report("fits", submitted[1], submitted[0])

        return engine.map(fn, items, on_result=done)

    cached = state.grid()
    if cached is not None:
        centre = tuple(float(np.linspace(a, b, 3)[1]) for a, b in zip(vlo, vhi, strict=True))
        [ref] = run_all(grid_solve.fit_point, [grid_solve.FitJob(
            base, vparams, centre, None, max_lobes, model, materialx)])
        grid = grid_from_bytes(cached, ref.network, len(vparams))
        grid_solve.add_timings(timings, ref.timings)
    else:
        grid = grid_solve.solve(base, vparams, vlo, vhi, run_all=run_all, tolerance=limits[0],
                                max_fits=limits[1], max_lobes=max_lobes, model=model,
                                materialx=materialx)
        state.put_grid(grid_bytes(grid))
        grid_solve.add_timings(timings, grid.timings)
    t1 = clock()
    fine_axes, sub, varying = _varying(grid)
    points = np.stack([m.values for m in vmaps])                     # (K, H, W)
    indices = _tiles(size, tile)
    width, height = size
    full = np.zeros((sub.shape[-1], height, width), dtype=np.float32)
    done: set[tuple[int, int]] = set()
    todo = []
    for ty, tx in indices:
        data = state.tile((ty, tx))
        window = (slice(None), slice(ty * tile, (ty + 1) * tile),
                  slice(tx * tile, (tx + 1) * tile))
        if data is not None:
            full[window] = np.load(io.BytesIO(data), allow_pickle=False)
            done.add((ty, tx))
        else:
            todo.append(TileJob((ty, tx), fine_axes, sub,
                                np.ascontiguousarray(points[window]), varying.pairs))
    reused = len(done)
    report("tiles", reused, len(indices))

    def save(i: int, result: np.ndarray) -> None:
        ty, tx = todo[i].index
        state.put_tile((ty, tx), _npy(result))
        full[:, ty * tile:ty * tile + result.shape[1],
             tx * tile:tx * tile + result.shape[2]] = result
        done.add((ty, tx))
        report("tiles", len(done), len(indices))

    engine.map(tile_values, todo, on_result=save)
    t2 = clock()
    infos = _write_maps(out, full, varying, tile, half, report)
    _write_documents(out, grid, varying, infos, name or stack.name, vparams, stack, model,
                     materialx)
    t3 = clock()
    solving = timings.get("model", 0.0)
    fitting = timings.get("fit", 0.0) + timings.get("measure", 0.0)
    # In this process the fits' CPU is part of t1 - t0; on Dask it is the workers'.
    here = (t1 - t0) - (solving + fitting if isinstance(engine, InProcess) else 0.0)
    timings.update({"solving": solving, "fitting": fitting, "checking": max(here, 0.0),
                    "interpolating": t2 - t1, "writing": t3 - t2})
    return BakeResult(out, tuple(infos), tuple(p.path for p in vparams),
                      tuple(ax.size for ax in grid.axes), grid.error, grid.error_at,
                      grid.checks, grid.fits, len(todo), reused, engine.describe(), size,
                      timings)


def _write_maps(out: Path, full: np.ndarray, varying: _Varying, tile: int, half: bool,
                report: Callable[[str, int, int], None]) -> list[MapInfo]:
    """One EXR per varying input from the assembled values (Dv, H, W); returns what was
    written."""
    (out / "maps").mkdir(exist_ok=True)
    infos, start = [], 0
    for n, (node, name, typ, w) in enumerate(varying.entries):
        chans = _CHANNELS[w]
        planes = {c: full[start + j] for j, c in enumerate(chans)}
        start += w
        rel = f"maps/{node}.{name}.exr"
        data = exr_bytes(planes, tile=min(tile, max(full.shape[1:])), half=half,
                         attributes={"layertm:input": f"{node}.{name}",
                                     "layertm:type": typ})
        write_atomic(out / rel, data)
        block = full[start - w:start]
        lo, hi = float(block.min()), float(block.max())
        if half:
            lo, hi = float(np.float16(lo)), float(np.float16(hi))
        infos.append(MapInfo(node, name, typ, rel, chans, lo, hi))
        report("maps", n + 1, len(varying.entries))
    return infos


def _write_documents(out: Path, grid: Grid, varying: _Varying, infos: Sequence[MapInfo],
                     name: str, params: Sequence[Parameter], stack: tm_core.Stack,
                     model: str, materialx: str) -> None:
    """OUT/material.mtlx and OUT/material.usda: the centre node's network, its varying inputs
    read from the maps (``TextureRef`` paths relative to OUT/), the preview's likewise."""
    from usd_export import layertm_version, material_name, stack_to_json
    from usd_export.materialx import check_features, to_mtlx_bytes
    from usd_export.usd import to_usd_bytes
    from usd_export.versions import at_least, document_version

    # the node at the centre of each range (a node from the start; the axes are uneven)
    centre = tuple(int(np.argmin(np.abs(ax - np.linspace(ax[0], ax[-1], 3)[1])))
                   for ax in grid.axes)
    net = grid_solve.with_leaf_vector(grid.template, grid.leaves[centre])
    pv = grid.previews[centre]
    preview = PreviewParams((float(pv[0]), float(pv[1]), float(pv[2])),
                            (float(pv[3]), float(pv[4]), float(pv[5])), float(pv[6]))
    textures = {(m.node, m.input): TextureRef(m.path, "RGB" if len(m.channels) == 3 else "R")
                for m in infos}
    need = check_features(net, materialx)
    doc = document_version(materialx)
    provenance = {
        "sourceStack": stack_to_json(stack),
        "layertmVersion": layertm_version(),
        "model": model,
        "lobeCount": len(net.leaves),
        "materialx": materialx,
        "minMaterialXVersion": need if at_least(need, doc) else doc,
        "preview": "UsdPreviewSurface single-lobe approximation (lossy), textured",
        # Strings and numbers only (USD customData holds no lists of values).
        "bake": {
            "parameters": " ".join(p.path for p in params),
            "ranges": " ".join(f"{ax[0]:.9g}:{ax[-1]:.9g}" for ax in grid.axes),
            "gridNodes": "x".join(str(ax.size) for ax in grid.axes),
            "interpolationAlbedoMaxError": float(f"{grid.error:.4g}"),
            "checkedCellCentres": int(grid.checks),
            "checkThetaDeg": "0:85:5",
            "maps": " ".join(m.path for m in infos),
        },
    }
    spec = MaterialSpec(material_name(name), net, provenance, preview, textures)
    write_atomic(out / "material.mtlx", to_mtlx_bytes([spec], materialx=materialx))
    write_atomic(out / "material.usda", to_usd_bytes([spec], "usda", True, materialx=materialx))
