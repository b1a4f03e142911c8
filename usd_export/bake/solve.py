"""The solve of a bake: one topology, fits on a grid over the varying parameters, interpolation.
(~730 lines: the grid's refinement, its interpolant and the error check are one algorithm, each
step reading the others' state.)

A textured stack is a base ``tm_core.Stack`` and K varying parameters (:class:`Parameter`: a
field of one layer, a channel of it or all its channels), each with a per-texel map. A fit
costs ~0.1 s CPU, so fitting every texel of a 1024 x 1024 map would take a day; instead

1. the stack at the centre of the parameter ranges is fitted freely; its network's topology
   T (``MaterialFit.topology``) is the topology of the whole surface (no per-texel lobe counts:
   no seams where a merge decision would flip), and its groups G (``MaterialFit.groups``: the
   model lobes behind each leaf) are every fit's, ``fit_stack(..., topology=T, groups=G)``:
   the same fit as ``convert``'s, continuous in the parameters; a texel whose own ``convert``
   merges the same lobes gets the network ``convert`` would write for it, up to the
   interpolation;
2. each parameter axis starts at (lo, centre, hi); an interval is split at its middle while the
   fit there (the other parameters at their centres) differs from the interpolant of the
   axis's nodes by more than ``tolerance / K``, unless it is at the finest spacing or two
   splits in a row did not reduce its error (a jump in the fits: more nodes would not help),
   the worst first, within half of ``max_fits`` (:func:`refine_axes`): uneven nodes, dense
   where the fits bend;
3. the stacks on the product grid of those nodes are fitted in T; a texel's node inputs are
   the multilinear interpolation of the grid's upsampled nodes (:func:`upsample`,
   :func:`interpolate`), each leaf's colours as colour x weight (:func:`weighted_colours`);
4. the interpolation error is measured, not assumed: the fits in T at cell centres (the points
   farthest from the nodes; every cell for small grids, else the corner cells and a fixed-seed
   sample) are compared with the interpolated networks, by their directional albedo at
   ``CHECK_THETA_DEG`` (0-85 deg) (:func:`measure_error`). While the bound exceeds
   ``tolerance``, the interval of the worst cell along the axis most to blame there
   (:func:`_blame`) is split, with the same rules, within ``max_fits``
   (:func:`_next_split`); a sampled check is joined by an independent sample, and the bound is
   the worst of both.

The fits are independent given T, so they run as one batch of tasks through ``run_all`` (local,
or a Dask cluster: :mod:`usd_export.bake.engine`). What is interpolated is a flat vector: the
numeric fields of the network's leaves (:func:`leaf_vector`, to rebuild networks for the error
check) and the numeric values of the inputs the writers write (:func:`input_vector`, for the
maps); the writers' inputs are affine in the leaf fields, so both interpolate alike.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import tm_core
from usd_export import network
from usd_export.fit import DEFAULT_MAX_LOBES
from usd_export.network import Network
from usd_export.versions import DEFAULT_MATERIALX
from usd_export.view import ViewScale

__all__ = [
    "CHECK_THETA_DEG",
    "DEFAULT_TOLERANCE",
    "FitJob",
    "FitResult",
    "Grid",
    "Parameter",
    "fit_point",
    "input_vector",
    "interpolate",
    "leaf_vector",
    "preview_vector",
    "stack_at",
    "with_leaf_vector",
]

#: Incident angles (degrees) of the interpolation error: the directional albedo compared there.
CHECK_THETA_DEG = np.arange(0.0, 86.0, 5.0)
#: Default bound on the interpolation error (albedo, any angle 0-85 deg and channel): half of
#: the 0.005 a baked texel may differ from its own export, the rest left to the fit itself.
DEFAULT_TOLERANCE = 0.0025
#: Finest node spacing: an axis's range / 2**MAX_LEVEL. Measured on the test bake
#: (tests/usd_export/test_bake.py: dusty gold, thickness 0.3-1.5 and blue absorption 0.1-0.5,
#: ``max_fits`` 45), where one lobe's exponent and colour reach their bounds within 0.02 of
#: thickness: 5 (range / 32) stopped at bound 0.0040 (76 fits), 6 reaches 0.0023, within the
#: tolerance (86 fits); the three-field benchmark makes the same 508 fits with either.
MAX_LEVEL = 6
#: Cell centres checked at most (all of them below this; else corners and a sample).
MAX_CHECKS = 24
#: An interval split twice in a row without its error falling under this share of its parent's
#: is not split again: a jump in the fits, not a curve or a kink (halving the spacing divides a
#: smooth interpolant's error by 4-8 and a kink's by about 2; a jump's stays). Once is not
#: enough: a feature narrower than the interval keeps its error until a node is close to it.
JUMP_RATIO = 0.8
#: The worst checked cells tried for the next split, each costing 2 K fits once (:func:`_blame`:
#: the middles of two opposite cell edges per axis).
SPLIT_TRIES = 4
#: Default bound on the grid's fits (a 3-parameter bake: up to 9 x 9 x 5 nodes; ~0.1 s each).
DEFAULT_MAX_FITS = 405


#: For each interval split from another, (axis, start, end): the error that split its parent
#: and how many splits in a row have not reduced it (:func:`_stalled`).
History = dict[tuple[int, float, float], tuple[float, int]]


def _stalled(history: History, key: tuple[int, float, float], error: float) -> int | None:
    """Splits in a row that have not reduced the error of interval ``key`` (with ``error`` now),
    or None if that makes it a jump (two in a row)."""
    before = history.get(key)
    if before is None or error < JUMP_RATIO * before[0]:
        return 0
    return None if before[1] >= 1 else before[1] + 1


def _split(history: History, k: int, a: float, b: float, error: float, stalled: int) -> float:
    m = 0.5 * (a + b)
    history[(k, a, m)] = history[(k, m, b)] = (error, stalled)
    return m


def _room(sizes: Sequence[int], k: int, max_fits: int) -> bool:
    """Whether the product grid of axes with ``sizes`` nodes stays within ``max_fits`` with one
    more node on axis ``k``."""
    return int(np.prod(sizes)) // sizes[k] * (sizes[k] + 1) <= max_fits

_PATH = re.compile(r"^layers\[(\d+)\]\.([a-z_]+)(?:\[(\d)\])?$")


@dataclass(frozen=True, slots=True)
class Parameter:
    """A varying parameter: ``field`` of layer ``layer`` (a ``tm_core`` layer attribute), one
    ``channel`` of a spectral field or, with ``channel`` None, the field (all its channels).
    ``path`` is the stack document's path, e.g. ``layers[1].sigma_a[2]``."""

    path: str
    layer: int
    field: str
    channel: int | None = None

    @classmethod
    def from_path(cls, path: str) -> Parameter:
        """``layers[1].thickness`` -> Parameter(path, 1, "thickness", None)."""
        m = _PATH.match(path)
        if not m:
            raise ValueError(f"parameter: not a layer field path: {path!r}")
        ch = None if m.group(3) is None else int(m.group(3))
        return cls(path, int(m.group(1)), m.group(2), ch)


def stack_at(base: tm_core.Stack, params: Sequence[Parameter], point: Sequence[float]
             ) -> tm_core.Stack:
    """``base`` with each parameter set to its value in ``point`` (the layers' own checks run)."""
    layers = list(base.layers)
    for p, value in zip(params, point, strict=True):
        layer = layers[p.layer]
        old = getattr(layer, p.field)
        if isinstance(old, tuple):
            vals = list(old)
            if p.channel is None:
                vals = [float(value)] * len(vals)
            else:
                vals[p.channel] = float(value)
            new: Any = tuple(vals)
        else:
            new = float(value)
        layers[p.layer] = dataclasses.replace(layer, **{p.field: new})
    return dataclasses.replace(base, layers=tuple(layers))


# ---------------------------------------------------------------------------- flat vectors


def _not_interpolated(v: Any) -> bool:
    """True for a leaf field the bake keeps as the template's (a boolean, a string, an absent
    roughness curve); a roughness curve of N.V (``GSLobe.alpha_view``) is refused: the bake fits
    without view-dependent curves (``fit_stack(..., view_scale=False)``)."""
    if isinstance(v, ViewScale):
        raise ValueError("the bake does not interpolate a roughness curve of N.V (alpha_view); "
                         "fit with view_scale=False")
    return v is None or isinstance(v, (bool, str))


def _numbers(values: Iterable[Any]) -> list[float]:
    """Numbers and tuples of numbers, flattened; booleans and strings (not interpolated) left
    out."""
    out: list[float] = []
    for v in values:
        if _not_interpolated(v):
            continue
        if isinstance(v, tuple):
            out.extend(float(x) for x in v)
        else:
            out.append(float(v))
    return out


def leaf_vector(net: Network) -> np.ndarray:
    """The numeric fields of ``net``'s leaves, depth first, as one float64 vector."""
    return np.array([x for leaf in net.leaves
                     for x in _numbers(getattr(leaf, f.name) for f in dataclasses.fields(leaf))],
                    dtype=float)


def _rebuild(node: Any, it: Any) -> Any:
    if isinstance(node, network.Scale):
        return network.Scale(_rebuild(node.child, it), node.view)
    if isinstance(node, network.Layer):
        return network.Layer(_rebuild(node.top, it), _rebuild(node.base, it))
    if isinstance(node, network.Add):
        return network.Add(tuple(_rebuild(p, it) for p in node.parts))
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(node):
        v = getattr(node, f.name)
        if _not_interpolated(v):
            continue
        if isinstance(v, tuple):
            changes[f.name] = tuple(float(next(it)) for _ in v)
        else:
            changes[f.name] = float(next(it))
    return dataclasses.replace(node, **changes)


def with_leaf_vector(template: Network, vector: np.ndarray) -> Network:
    """``template`` with its leaves' numeric fields taken from ``vector`` (inverse of
    :func:`leaf_vector`; booleans and strings stay the template's)."""
    it = iter(np.asarray(vector, dtype=float).tolist())
    net = Network(_rebuild(template.root, it))
    if next(it, None) is not None:
        raise ValueError("vector: longer than the network's numeric fields")
    return net


#: (colour index, weight index) pairs of a flat vector: each colour component is interpolated as
#: colour x weight and divided by the interpolated weight (:func:`upsample`, :func:`interpolate`).
Pairs = tuple[tuple[int, int], ...]


def weighted_colours(template: Network) -> Pairs:
    """The (colour, weight) index pairs of ``template``'s leaf vector: every colour component
    (``color0``, ``color90``, ``color``) of a leaf, with that leaf's ``weight``.

    A leaf's energy is linear in weight x colour (``usd_export.network.energy_from_moments``),
    and where two nodes' fits trade one for the other (a lobe at weight 0.6 with colour 1
    beside the same lobe at weight 1 with colour 0.6), interpolating the two separately mixes
    them into a darker lobe than either; their product interpolates the energy.
    """
    out: list[tuple[int, int]] = []
    i = 0
    for leaf in template.leaves:
        weight: int | None = None
        colours: list[int] = []
        for f in dataclasses.fields(leaf):
            v = getattr(leaf, f.name)
            if _not_interpolated(v):
                continue
            n = len(v) if isinstance(v, tuple) else 1
            if f.name == "weight":
                weight = i
            elif f.name in ("color0", "color90", "color"):
                colours += range(i, i + n)
            i += n
        if weight is not None:
            out += [(c, weight) for c in colours]
    return tuple(out)


def _to_products(values: np.ndarray, pairs: Pairs) -> np.ndarray:
    """``values`` (..., D) with each paired colour times its weight."""
    if not pairs:
        return values
    out = np.array(values, dtype=float)
    c, w = (np.array(x, dtype=np.intp) for x in zip(*pairs, strict=True))
    out[..., c] = out[..., c] * out[..., w]
    return out


def _from_products(products: np.ndarray, pairs: Pairs, axis: int = -1) -> np.ndarray:
    """The colours of ``products`` (paired colours times weights along ``axis``) divided by
    their interpolated weights; 0 where the weight is 0 (a lobe that is not there)."""
    if not pairs:
        return products
    out = np.moveaxis(np.array(products, dtype=float), axis, -1)
    c, w = (np.array(x, dtype=np.intp) for x in zip(*pairs, strict=True))
    weight = out[..., w]
    out[..., c] = np.divide(out[..., c], weight, out=np.zeros_like(weight), where=weight > 0)
    return np.moveaxis(out, -1, axis)


def input_vector(entries: Sequence[tuple[str, str, str, Any]]) -> np.ndarray:
    """The numeric values of written inputs ``(node, input, type, value)``, flattened."""
    return np.array(_numbers(value for _, _, _, value in entries), dtype=float)


# ---------------------------------------------------------------------------- one fit


@dataclass(frozen=True)
class FitJob:
    """One fit of the bake (a picklable task): the stack at ``point``, in ``topology`` with the
    model lobes ``groups`` behind its leaves (None: the free fit that chooses both)."""

    base: tm_core.Stack
    params: tuple[Parameter, ...]
    point: tuple[float, ...]
    topology: Any
    max_lobes: int = DEFAULT_MAX_LOBES
    model: str = tm_core.api.DEFAULT_MODEL
    materialx: str = DEFAULT_MATERIALX
    groups: tuple[tuple[int, ...], ...] | None = None


@dataclass(frozen=True)
class FitResult:
    """What a fit task returns: the network, its topology, its flat leaf vector, its
    UsdPreviewSurface fallback as a vector (:func:`preview_vector`), the CPU seconds spent
    in "model" (solving), "fit" and "measure" (fitting), and its groups."""

    network: Network
    topology: Any
    leaves: np.ndarray
    preview: np.ndarray
    timings: dict[str, float]
    groups: tuple[tuple[int, ...], ...] = ()


def _fit_stack(job: FitJob, timings: dict[str, float]) -> Any:
    """``usd_export.fit_stack`` of the job's stack, in its topology and groups."""
    from usd_export.pipeline import fit_stack

    # pair=False: a bare conductor as one lobe, whose fit is continuous in the stack (the
    # two-lobe fit of the tree without view scales is not, and the bake interpolates fits);
    # view_scale=False: the view scale's coefficients would need a map per term
    kwargs: dict[str, Any] = {"timings": timings, "clock": time.process_time,
                              "materialx": job.materialx, "brdf_errors": False, "pair": False,
                              "view_scale": False}
    if job.topology is not None:
        kwargs["topology"] = job.topology
        kwargs["groups"] = job.groups
    stack = stack_at(job.base, job.params, job.point)
    return fit_stack(stack, max_lobes=job.max_lobes, model=job.model, **kwargs)


def fit_point(job: FitJob) -> FitResult:
    """Run one :class:`FitJob` (a Dask task: pure, deterministic, picklable in and out)."""
    timings: dict[str, float] = {}
    fit = _fit_stack(job, timings)
    net = fit.network
    topology = fit.topology
    if job.topology is not None and topology != job.topology:
        raise RuntimeError(f"internal error: fit_stack(topology=T) returned another topology "
                           f"at {job.point}")
    return FitResult(net, topology, leaf_vector(net), preview_vector(fit), timings, fit.groups)


#: The UsdPreviewSurface inputs a bake maps: (input, type, width), in the preview vector's order.
PREVIEW_INPUTS = (("diffuseColor", "color3", 3), ("specularColor", "color3", 3),
                  ("roughness", "float", 1))


def preview_vector(fit: Any) -> np.ndarray:
    """The fallback ``convert`` writes for this fit (``usd_export.preview_params``) as
    (diffuse RGB, specular RGB, roughness)."""
    from usd_export import normal_albedo, preview_params

    pv = preview_params(fit.lobes, normal_albedo(fit))
    return np.array([*pv.diffuse, *pv.specular, pv.roughness], dtype=float)


# ---------------------------------------------------------------------------- the grid


@dataclass(frozen=True)
class Grid:
    """The solved grid and its interpolant.

    axes : tuple of (n_k,) arrays   node coordinates of each varying parameter (the fits)
    leaves : (n_1, ..., n_K, F)     leaf vectors of the nodes' fits (topology T)
    previews : (n_1, ..., n_K, 7)   their UsdPreviewSurface fallbacks (:func:`preview_vector`)
    fine_axes, fine_leaves          the interpolant: the nodes upsampled by shape-preserving
                                    cubics (:func:`upsample`), read multilinearly
    template : Network              the centre's network (booleans, strings, the tree)
    pairs : Pairs                   the leaf vector's (colour, weight) pairs, interpolated as
                                    products (:func:`weighted_colours`; fine_leaves holds them)
    error : float                   max albedo difference at the checked cell centres
    error_at : tuple of float       the parameter point of that maximum
    checks : int                    cell centres checked
    fits : int                      fits made (grid, refinement and checks)
    timings : dict                  CPU seconds: model, fit, measure (summed over tasks)
    """

    axes: tuple[np.ndarray, ...]
    leaves: np.ndarray
    previews: np.ndarray
    fine_axes: tuple[np.ndarray, ...]
    fine_leaves: np.ndarray
    template: Network
    error: float
    error_at: tuple[float, ...]
    checks: int
    fits: int
    timings: dict[str, float]
    pairs: Pairs = ()

    def network_at(self, point: Sequence[float]) -> Network:
        """The interpolated network at one parameter point."""
        vec = interpolate(self.fine_axes, self.fine_leaves,
                          np.asarray(point, dtype=float)[:, None], self.pairs)
        return with_leaf_vector(self.template, vec[:, 0])


#: Nodes per axis of the interpolant at most (the upsampled grid; memory ~ FINE**K * D).
FINE = 33


def upsample(axes: Sequence[np.ndarray], values: np.ndarray, pairs: Pairs = ()
             ) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """The node values on a finer grid (at most ``FINE`` nodes per axis, the old nodes among
    them), by piecewise cubic Hermite interpolation (PCHIP) along each axis in turn.

    With ``pairs``, each paired colour is interpolated as colour x weight: the fine grid holds
    those products (read them with :func:`interpolate` and the same ``pairs``), each colour
    kept within its range over the nodes.

    PCHIP is third-order accurate on smooth data and never overshoots: where a node input is
    flat and then starts to move (a lobe weight leaving 0), the interpolant stays within the
    neighbouring nodes' values, so weights and colours stay in their ranges. The multilinear
    read of the fine grid (:func:`interpolate`) adds an error 1/factor**2 of a linear read of
    the nodes themselves.
    """
    from scipy.interpolate import PchipInterpolator

    fine_axes = []
    values = np.asarray(values, dtype=float)
    out = _to_products(values, pairs)
    for k, ax in enumerate(axes):
        if ax.size < 2:
            fine_axes.append(ax)
            continue
        factor = max(1, (FINE - 1) // (ax.size - 1))
        fine = np.concatenate([np.linspace(ax[i], ax[i + 1], factor + 1)[:-1]
                               for i in range(ax.size - 1)] + [ax[-1:]])
        out = PchipInterpolator(ax, out, axis=k)(fine) if ax.size > 2 else _lerp(ax, out, fine, k)
        fine_axes.append(fine)
    if pairs:  # the colours between the nodes' extremes, so a multilinear read stays there too
        flat = values.reshape(-1, values.shape[-1])
        colours = np.clip(_from_products(out, pairs), flat.min(axis=0), flat.max(axis=0))
        out = _to_products(np.where(_paired(values.shape[-1], pairs), colours, out), pairs)
    return tuple(fine_axes), out


def _paired(width: int, pairs: Pairs) -> np.ndarray:
    mask = np.zeros(width, dtype=bool)
    mask[[c for c, _ in pairs]] = True
    return mask


def _lerp(ax: np.ndarray, values: np.ndarray, x: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of ``values`` along ``axis`` (two nodes: PCHIP is linear too)."""
    t = ((x - ax[0]) / (ax[-1] - ax[0])).reshape((-1,) + (1,) * (values.ndim - axis - 1))
    a = np.take(values, [0], axis=axis)
    b = np.take(values, [1], axis=axis)
    return np.asarray(a + (b - a) * t, dtype=float)


def interpolate(axes: Sequence[np.ndarray], values: np.ndarray, points: np.ndarray,
                pairs: Pairs = ()) -> np.ndarray:
    """Multilinear interpolation of node ``values`` (n_1, ..., n_K, D) at ``points`` (K, ...).

    Points outside an axis are clamped to it. Returns (D, ...) float64. The corners are
    summed in a fixed order, so the result does not depend on how the points are split.
    With ``pairs``, ``values`` holds paired colours as colour x weight (:func:`upsample`'s
    fine grid) and the result the colours: a weighted mean of the corners' colours, with the
    corners' weights in the weights.
    """
    pts = np.asarray(points, dtype=float)
    shape = pts.shape[1:]
    flat = pts.reshape(len(axes), -1)
    where_lo, frac = [], []
    for k, ax in enumerate(axes):
        x = np.clip(flat[k], ax[0], ax[-1])
        if ax.size == 1:
            where_lo.append(np.zeros(x.shape, dtype=np.intp))
            frac.append(np.zeros_like(x))
            continue
        i = np.clip(np.searchsorted(ax, x, side="right") - 1, 0, ax.size - 2)
        where_lo.append(i)
        frac.append((x - ax[i]) / (ax[i + 1] - ax[i]))
    out = np.zeros((values.shape[-1], flat.shape[1]))
    for corner in range(2 ** len(axes)):
        w = np.ones(flat.shape[1])
        where = []
        skip = False
        for k, ax in enumerate(axes):
            up = (corner >> k) & 1
            if ax.size == 1:
                skip = skip or bool(up)
                where.append(where_lo[k])
                continue
            w = w * (frac[k] if up else 1.0 - frac[k])
            where.append(where_lo[k] + up)
        if not skip:
            out += values[tuple(where)].T * w
    return _from_products(out, pairs, axis=0).reshape((values.shape[-1],) + shape)


def albedo_check(net: Network) -> np.ndarray:
    """The directional albedo compared by the error check, (len(CHECK_THETA_DEG), C)."""
    return np.asarray(network.albedo(net, np.cos(np.radians(CHECK_THETA_DEG))), dtype=float)


RunAll = Callable[[Callable[[Any], Any], Sequence[Any]], list[Any]]


def _axis_nodes(lo: float, hi: float, level: int) -> np.ndarray:
    return np.linspace(lo, hi, 2**level + 1)


def add_timings(sink: dict[str, float], timings: Mapping[str, float]) -> None:
    """Add ``timings`` into ``sink`` key by key."""
    for k, v in timings.items():
        sink[k] = sink.get(k, 0.0) + v


class _Fits:
    """The fits made so far, by parameter point, run in batches through ``run_all``."""

    def __init__(self, make: Callable[[tuple[float, ...]], FitJob], run_all: RunAll,
                 timings: dict[str, float]) -> None:
        self.make, self.run_all, self.timings = make, run_all, timings
        self.done: dict[tuple[float, ...], FitResult] = {}
        self._albedos: dict[tuple[float, ...], np.ndarray] = {}

    def ensure(self, points: Sequence[tuple[float, ...]]) -> None:
        new = list(dict.fromkeys(p for p in points if p not in self.done))
        for point, result in zip(new, self.run_all(fit_point, [self.make(p) for p in new]),
                                 strict=True):
            self.done[point] = result
            add_timings(self.timings, result.timings)

    def leaves(self, points: Sequence[tuple[float, ...]]) -> np.ndarray:
        return np.stack([self.done[p].leaves for p in points])

    def previews(self, points: Sequence[tuple[float, ...]]) -> np.ndarray:
        return np.stack([self.done[p].preview for p in points])

    def albedo(self, point: tuple[float, ...]) -> np.ndarray:
        """:func:`albedo_check` of the fit at ``point`` (made once: a check may come back)."""
        if point not in self._albedos:
            self._albedos[point] = albedo_check(self.done[point].network)
        return self._albedos[point]


def _line(centre: tuple[float, ...], k: int, x: float) -> tuple[float, ...]:
    return centre[:k] + (float(x),) + centre[k + 1:]


def _error(template: Network, vector: np.ndarray, fitted: np.ndarray) -> float:
    """Albedo difference of the interpolated network and the fit whose :func:`albedo_check` is
    ``fitted`` (only the checked points pay for the albedo: ~0.02 s each)."""
    return float(np.abs(albedo_check(with_leaf_vector(template, vector)) - fitted).max())


def _finest(lo: float, hi: float) -> float:
    return (hi - lo) / 2**MAX_LEVEL * (1.0 + 1e-9)


def _interval(ax: np.ndarray, x: float) -> tuple[float, float]:
    i = int(np.clip(np.searchsorted(ax, x) - 1, 0, ax.size - 2))
    return float(ax[i]), float(ax[i + 1])


def refine_axes(fits: _Fits, template: Network, lo: Sequence[float], hi: Sequence[float],
                tolerance: float, max_fits: int) -> list[np.ndarray]:
    """The nodes of each axis, refined where the fits bend. Each axis starts at (lo, centre,
    hi); in rounds, the fit at the middle of every interval (the other parameters at their
    centres) is compared with the interpolant of the axis's nodes, and an interval is split
    there if they differ by more than ``tolerance``, unless it is as narrow as the range /
    2**MAX_LEVEL or it is a jump (:func:`_stalled`: two splits in a row that each kept at least
    ``JUMP_RATIO`` of the error). The worst intervals are split first while the product grid
    stays within ``max_fits``."""
    k_count = len(lo)
    pairs = weighted_colours(template)
    centre = tuple(float(_axis_nodes(a, b, 1)[1]) for a, b in zip(lo, hi, strict=True))
    axes = [_axis_nodes(a, b, 1) for a, b in zip(lo, hi, strict=True)]
    history: History = {}
    measured: set[tuple[int, float, float]] = set()
    while True:
        todo = [(k, float(a), float(b)) for k in range(k_count)
                for a, b in zip(axes[k][:-1], axes[k][1:], strict=True)
                if (k, float(a), float(b)) not in measured]
        if not todo:
            break
        fits.ensure([_line(centre, k, x) for k in range(k_count) for x in axes[k]]
                    + [_line(centre, k, 0.5 * (a + b)) for k, a, b in todo])
        candidates = []
        for k in sorted({k for k, _, _ in todo}):
            mine = [(a, b) for j, a, b in todo if j == k]
            mids = np.array([0.5 * (a + b) for a, b in mine])
            line_axes, vals = upsample((axes[k],), fits.leaves([_line(centre, k, x)
                                                                 for x in axes[k]]), pairs)
            interp = interpolate(line_axes, vals, mids[None, :], pairs)
            for i, (a, b) in enumerate(mine):
                measured.add((k, a, b))
                e = _error(template, interp[:, i], fits.albedo(_line(centre, k, mids[i])))
                stalled = _stalled(history, (k, a, b), e)
                if e > tolerance and stalled is not None and b - a > _finest(lo[k], hi[k]):
                    candidates.append((e, k, a, b, stalled))
        sizes = [ax.size for ax in axes]
        chosen = []
        for e, k, a, b, stalled in sorted(candidates, reverse=True):
            if _room(sizes, k, max_fits):
                sizes[k] += 1
                chosen.append((e, k, a, b, stalled))
        if not chosen:
            break
        for e, k, a, b, stalled in chosen:
            axes[k] = np.sort(np.append(axes[k], _split(history, k, a, b, e, stalled)))
    return axes


def _cell_centres(axes: Sequence[np.ndarray], seed: int = 0) -> list[tuple[float, ...]]:
    """Cell centres to check: all if at most MAX_CHECKS, else the corner cells and a sample.

    The sample is the cells whose centres hash lowest (SHA-256 of ``seed`` and the centre's
    coordinates): a cell keeps its rank when other cells are split, so a refinement round
    re-checks the same cells (their fits are made) and the new ones that rank among them."""
    mids = [0.5 * (ax[1:] + ax[:-1]) if ax.size > 1 else ax for ax in axes]
    shape = tuple(m.size for m in mids)
    total = int(np.prod(shape))
    if total <= MAX_CHECKS:
        flat = np.arange(total)
    else:
        corners = sorted({int(np.ravel_multi_index(
            tuple((c >> k & 1) * (n - 1) for k, n in enumerate(shape)), shape))
            for c in range(2 ** len(shape))})
        rest = np.setdiff1d(np.arange(total), corners)
        grid = np.stack(np.meshgrid(*mids, indexing="ij"), -1).reshape(total, -1)
        salt = seed.to_bytes(8, "little")
        rank = [hashlib.sha256(salt + grid[i].tobytes()).digest() for i in rest]
        extra = rest[np.argsort(rank, kind="stable")[:max(0, MAX_CHECKS - len(corners))]]
        flat = np.sort(np.concatenate([corners, extra]).astype(int))
    return [tuple(float(mids[k][i]) for k, i in enumerate(np.unravel_index(f, shape)))
            for f in flat]


def measure_error(fits: _Fits, fine_axes: Sequence[np.ndarray], fine: np.ndarray,
                  coarse: Sequence[np.ndarray], template: Network, seed: int = 0
                  ) -> list[tuple[float, tuple[float, ...]]]:
    """Albedo difference, interpolant vs fit, at the checked centres of the coarse cells (the
    sample drawn with ``seed`` when there are more than MAX_CHECKS), with the point: the
    largest first."""
    points = _cell_centres(coarse, seed)
    fits.ensure(points)
    vecs = interpolate(fine_axes, fine, np.array(points).T, weighted_colours(template))
    errors = [_error(template, vecs[:, i], fits.albedo(p)) for i, p in enumerate(points)]
    return sorted(zip(errors, points, strict=True), key=lambda t: -t[0])


def _blame(fits: _Fits, axes: Sequence[np.ndarray], fine_axes: Sequence[np.ndarray],
           fine: np.ndarray, template: Network, where: tuple[float, ...]
           ) -> list[tuple[int, float]]:
    """The axes with their errors, most to blame first, for the error at the cell centre
    ``where``: along axis k the interpolant is checked at the middles of two opposite edges of
    the cell in k (k at the centre, the other parameters all at the cell's lower nodes, or all
    at its upper ones: 2 fits; every edge for two parameters), where only axis k interpolates;
    the axis's error is the larger there."""
    cell = [_interval(ax, x) for ax, x in zip(axes, where, strict=True)]
    edges = [[tuple(where[j] if j == k else cell[j][side] for j in range(len(axes)))
              for side in (0, 1)] for k in range(len(axes))]
    fits.ensure([p for pair in edges for p in pair])
    scores = []
    for points in edges:
        vecs = interpolate(fine_axes, fine, np.array(points).T, weighted_colours(template))
        scores.append(max(_error(template, vecs[:, i], fits.albedo(p))
                          for i, p in enumerate(points)))
    return sorted(enumerate(scores), key=lambda t: -t[1])


def _next_split(fits: _Fits, axes: Sequence[np.ndarray], fine_axes: Sequence[np.ndarray],
                fine: np.ndarray, template: Network,
                checked: Sequence[tuple[float, tuple[float, ...]]],
                history: History, tolerance: float,
                max_fits: int, lo: Sequence[float], hi: Sequence[float]
                ) -> tuple[int, float, float, float, int] | None:
    """The interval to split next (axis, its ends, the error that asks for it): the worst
    checked cell over ``tolerance``, along the axis most to blame there that can still be
    split (its edges' error over ``tolerance``, not a jump, not at the finest spacing, within
    ``max_fits``); None if there is none."""
    sizes = [ax.size for ax in axes]
    if not any(_room(sizes, k, max_fits) for k in range(len(sizes))):
        return None  # no room for one more node on any axis: no blame fits either
    for e, where in checked[:SPLIT_TRIES]:
        if e <= tolerance:
            return None
        for k, blamed in _blame(fits, axes, fine_axes, fine, template, where):
            if blamed <= tolerance:
                break  # the axes left interpolate well along the cell's edges: none to split
            a, b = _interval(axes[k], where[k])
            stalled = _stalled(history, (k, a, b), e)
            if stalled is None or b - a <= _finest(lo[k], hi[k]) or not _room(sizes, k, max_fits):
                continue
            return k, a, b, e, stalled
    return None


def solve(base: tm_core.Stack, params: Sequence[Parameter], lo: Sequence[float],
          hi: Sequence[float], *, run_all: RunAll, tolerance: float = DEFAULT_TOLERANCE,
          max_fits: int = DEFAULT_MAX_FITS, max_lobes: int = DEFAULT_MAX_LOBES,
          model: str = tm_core.api.DEFAULT_MODEL, materialx: str = DEFAULT_MATERIALX) -> Grid:
    """Choose the topology, refine the axes, fit the grid and measure its error (module doc).

    ``lo``/``hi``: each parameter's range over the texels (lo < hi). ``run_all(fn, items)``
    returns ``[fn(x) for x in items]``, however it runs them. ``max_fits`` bounds the product
    grid (the refinement stops there, and the error measured says what that left).
    """
    timings: dict[str, float] = {}
    params = tuple(params)

    def make(topology: Any, groups: Any = None) -> Callable[[tuple[float, ...]], FitJob]:
        return lambda p: FitJob(base, params, p, topology, max_lobes, model, materialx, groups)

    centre = tuple(float(_axis_nodes(a, b, 1)[1]) for a, b in zip(lo, hi, strict=True))
    free = _Fits(make(None), run_all, timings)
    free.ensure([centre])
    ref = free.done[centre]
    fits = _Fits(make(ref.topology, ref.groups), run_all, timings)
    share = tolerance / max(1, len(params))
    pairs = weighted_colours(ref.network)
    axes = tuple(refine_axes(fits, ref.network, lo, hi, share, max_fits // 2))
    history: History = {}
    while True:
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
        points = [tuple(float(x) for x in p) for p in mesh]
        fits.ensure(points)
        shape = tuple(ax.size for ax in axes)
        values = fits.leaves(points).reshape(shape + (-1,))
        fine_axes, fine = upsample(axes, values, pairs)
        checked = measure_error(fits, fine_axes, fine, axes, ref.network)
        split = _next_split(fits, axes, fine_axes, fine, ref.network, checked, history,
                            tolerance, max_fits, lo, hi)
        if split is None:
            break
        k, a, b, e, stalled = split
        m = _split(history, k, a, b, e, stalled)
        axes = tuple(np.sort(np.append(ax, m)) if j == k else ax for j, ax in enumerate(axes))
    if np.prod([ax.size - 1 for ax in axes]) > MAX_CHECKS:
        # the splits went where the checks were: an independent sample too, and the bound is
        # the worst of both (the corner cells are in both)
        seen = {p: e for e, p in checked}
        seen.update((p, e) for e, p in measure_error(fits, fine_axes, fine, axes, ref.network,
                                                     seed=1))
        checked = sorted(((e, p) for p, e in seen.items()), key=lambda t: -t[0])
    error, where = checked[0]
    previews = fits.previews(points).reshape(shape + (-1,))
    return Grid(axes, values, previews, fine_axes, fine, ref.network, error, where,
                len(checked), len(fits.done) + 1, timings, pairs)
