"""The bake operation: a textured stack's maps read and checked, then ``usd_export.bake``.

:func:`textured_stack` resolves every texture reference of a validated :class:`StackSpec`
(paths relative to the stack file's folder) into a per-texel map of the field's values,
``offset + scale * texel``, and checks what the schema cannot check without the files, with
the same field-path problems (:class:`service.schema.StackError`):

* ``layers[1].thickness.texture: dust.exr: no such file`` (or unreadable, unsupported);
* ``layers[1].thickness.channel: dust.exr has no channel 'G' (it has R, A)``;
* ``layers[1].g.texture: g.png is 512 x 256 texels, but dust.exr (layers[1].thickness) is
  1024 x 1024``;
* ``layers[1].thickness: texel (row 3, column 7) of dust.exr maps to -0.2: must be in
  [0, 1e+06]`` -- the mapped extremes are checked by the one schema itself (the stack with that
  value in place of the reference), so the ranges and their messages are the schema's.

:func:`bake_spec` then runs ``usd_export.bake.bake`` on them.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

import tm_core
from service.operations.defaults import DEFAULT_MODEL
from service.operations.stacks import check_model_support
from service.schema import (
    Problem,
    StackError,
    StackSpec,
    TextureRef,
    problems_from_validation_error,
)
from usd_export.bake import BakeResult, ImageError, Parameter, ParameterMap, read_channels
from usd_export.bake import bake as bake_maps

__all__ = ["TexturedStack", "bake_spec", "textured_stack"]


@dataclass(frozen=True)
class TexturedStack:
    """A textured stack resolved: the stack (each parameter at its smallest texel value) and
    one map per texture reference."""

    stack: tm_core.Stack
    maps: tuple[ParameterMap, ...]
    size: tuple[int, int]


def _channel(path: str, ref: TextureRef, channels: dict[str, np.ndarray]) -> np.ndarray:
    names = list(channels)
    want = ref.channel
    if want is None:
        if len(names) != 1:
            raise StackError([Problem(f"{path}.channel", f"{ref.texture} has {len(names)} "
                                      f"channels ({', '.join(names)}): name one")])
        want = names[0]
    if want not in channels:
        raise StackError([Problem(f"{path}.channel", f"{ref.texture} has no channel "
                                  f"{want!r} (it has {', '.join(names)})")])
    return channels[want]


def _set(doc: dict[str, Any], path: str, value: float) -> None:
    """Put ``value`` at a textures() path (``layers[1].sigma_a`` or ``layers[1].sigma_a[2]``)."""
    p = Parameter.from_path(path)
    layer = doc["layers"][p.layer]
    if p.channel is None:
        layer[p.field] = value
    else:
        layer[p.field] = list(layer[p.field])
        layer[p.field][p.channel] = value


def _check_ranges(spec: StackSpec, refs: list[tuple[str, TextureRef]],
                  values: list[np.ndarray]) -> None:
    """The smallest and the largest mapped value of each map, validated by the schema."""
    dumped = spec.model_dump(exclude_none=True)
    problems: list[Problem] = []
    for pick in (np.argmin, np.argmax):
        doc = copy.deepcopy(dumped)
        where = {}
        for (path, _), v in zip(refs, values, strict=True):
            i = int(pick(v))
            where[path] = divmod(i, v.shape[1])
            _set(doc, path, float(v.flat[i]))
        try:
            StackSpec.model_validate(doc)
            continue
        except ValidationError as e:
            found = problems_from_validation_error(e)
        for prob in found:
            for (path, ref), v in zip(refs, values, strict=True):
                if prob.loc == path or prob.loc.startswith(f"{path}["):
                    r, c = where[path]
                    problems.append(Problem(path, f"texel (row {r}, column {c}) of "
                                            f"{ref.texture} maps to {v[r, c]:g}: {prob.msg}"))
                    break
    if problems:
        raise StackError(list(dict.fromkeys(problems)))


def textured_stack(spec: StackSpec, base_dir: str | Path, model: str = DEFAULT_MODEL
                   ) -> TexturedStack:
    """Read and check every texture reference of ``spec`` (module docstring).

    Raises
    ------
    StackError   one problem per bad reference, named by its field path; a stack without
                 texture references, or one ``model`` cannot evaluate.
    """
    refs = spec.textures()
    if not refs:
        raise StackError([Problem("", "no texture references: nothing varies over the "
                                  "surface (layertm convert exports a constant stack)")])
    folder = Path(base_dir)
    images: dict[str, dict[str, np.ndarray] | ImageError] = {}
    problems: list[Problem] = []
    values: list[np.ndarray] = []
    first: tuple[str, TextureRef, tuple[int, ...]] | None = None
    for path, ref in refs:
        if ref.texture not in images:
            try:
                images[ref.texture] = read_channels(folder / ref.texture)
            except ImageError as e:
                images[ref.texture] = e
        image = images[ref.texture]
        if isinstance(image, ImageError):
            problems.append(Problem(f"{path}.texture", f"{ref.texture}: {image}"))
            continue
        try:
            texel = _channel(path, ref, image)
        except StackError as e:
            problems.extend(e.problems)
            continue
        if first is None:
            first = (path, ref, texel.shape)
        elif texel.shape != first[2]:
            h, w = texel.shape
            h0, w0 = first[2]
            problems.append(Problem(f"{path}.texture", f"{ref.texture} is {w} x {h} texels, "
                                    f"but {first[1].texture} ({first[0]}) is {w0} x {h0}"))
            continue
        mapped = ref.offset + ref.scale * texel
        bad = ~np.isfinite(mapped)
        if bad.any():
            r, c = (int(x) for x in np.argwhere(bad)[0])
            problems.append(Problem(path, f"texel (row {r}, column {c}) of {ref.texture} is "
                                    "not finite"))
            continue
        values.append(mapped)
    if problems:
        raise StackError(problems)
    _check_ranges(spec, refs, values)
    stack = spec.to_core({path: float(v.min()) for (path, _), v in zip(refs, values,
                                                                        strict=True)})
    check_model_support(stack, model)
    maps = tuple(ParameterMap(Parameter.from_path(path), v)
                 for (path, _), v in zip(refs, values, strict=True))
    h, w = values[0].shape
    return TexturedStack(stack, maps, (w, h))


def bake_spec(spec: StackSpec, base_dir: str | Path, out_dir: str | Path, *,
              model: str = DEFAULT_MODEL,
              progress: Callable[[str, int, int], None] | None = None,
              **options: Any) -> BakeResult:
    """Bake a validated textured stack (texture paths relative to ``base_dir``) into
    ``out_dir``; ``options`` go to ``usd_export.bake.bake`` (size, tile, half, max_lobes,
    materialx, tolerance, max_fits, scheduler, workers). Raises :class:`StackError` for the
    stack's problems (see :func:`textured_stack`) before anything is written."""
    textured = textured_stack(spec, base_dir, model)
    return bake_maps(textured.stack, textured.maps, out_dir, model=model, progress=progress,
                     name=spec.name or None, **options)
