"""Bake benchmark: 1024 x 1024 texels with three varying fields, end to end, CPU seconds.

Bakes examples/textured/dusty_gold_textured.json (the coat's roughness, the dust's thickness
and its blue absorption vary) at --size 1024 and 2048, in this process (``workers=1``, so
``time.process_time`` counts every fit), and prints side by side the CPU seconds of solving
(the model), fitting (fit + measure), checking (the interpolation error), interpolating the
tiles and writing the maps and documents; the targets: 1024^2 in <= 60 s CPU; doubling the
resolution costs mostly interpolation and writing (the grid, hence the fits, does not depend on
the size). Then the interpolation error's distribution: ``--cells N`` (default 60) of the first
bake's grid cell centres (the points farthest from the nodes, fixed seed), each fitted in the
bake's topology and compared with the interpolated network (albedo at 0-85 deg), against the
tolerance (0.0025) the bake's own bound is held to; these fits are not in the timings.
``--texels N`` (default 0: ~0.1 s each) also compares N random texels of the first bake with
``convert``'s own export of each texel's stack (its own topology: issue 15's acceptance
measure, target 0.005).

    .venv/bin/python benchmarks/bench_bake.py [--sizes 1024 2048] [--cells 60] [--texels 400]
                                              [--max-fits N]
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import usd_export
from service.operations.bake import bake_spec, textured_stack
from service.schema import parse_spec
from usd_export import network
from usd_export.bake import solve as grid_solve
from usd_export.bake.run import grid_from_bytes, resample

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "textured" / "dusty_gold_textured.json"
TARGET_S = 60.0
PHASES = ("solving", "fitting", "checking", "interpolating", "writing")


def run(size: int, folder: Path, max_fits: int) -> tuple[float, dict[str, float], object]:
    spec = parse_spec(EXAMPLE.read_bytes())
    t0 = time.process_time()
    result = bake_spec(spec, EXAMPLE.parent, folder / f"out{size}", size=(size, size),
                       workers=1, max_fits=max_fits)
    return time.process_time() - t0, result.timings, result


def _baked_grid(out: Path) -> tuple[Any, Any, grid_solve.Grid, grid_solve.FitResult]:
    """The example's textured stack, its parameters, the grid of the bake in ``out`` (its
    state file) and the centre's free fit (the template, topology and groups, as the bake made
    it)."""
    textured = textured_stack(parse_spec(EXAMPLE.read_bytes()), EXAMPLE.parent, "tmx")
    params = tuple(m.parameter for m in textured.maps)
    data = (out / ".bake" / "grid.npz").read_bytes()
    with np.load(io.BytesIO(data)) as z:
        axes = [np.array(z[f"axis{k}"]) for k in range(len(params))]
    centre = tuple(float(np.linspace(ax[0], ax[-1], 3)[1]) for ax in axes)  # as the bake
    ref = grid_solve.fit_point(grid_solve.FitJob(textured.stack, params, centre, None))
    return textured, params, grid_from_bytes(data, ref.network, len(params)), ref


def cell_errors(out: Path, count: int) -> np.ndarray:
    """Albedo errors (max over 0-85 deg and channels) of the interpolant at ``count`` cell
    centres of the bake in ``out``, against fits of those stacks in the bake's topology and
    groups."""
    textured, params, grid, ref = _baked_grid(out)
    mids = [0.5 * (ax[1:] + ax[:-1]) for ax in grid.axes]
    mesh = np.stack(np.meshgrid(*mids, indexing="ij"), -1).reshape(-1, len(mids))
    rng = np.random.default_rng(1)
    picked = mesh[rng.choice(len(mesh), size=min(count, len(mesh)), replace=False)]
    errors = []
    for point in picked:
        p = tuple(float(x) for x in point)
        fit = grid_solve.fit_point(grid_solve.FitJob(textured.stack, params, p, ref.topology,
                                                     groups=ref.groups))
        errors.append(float(np.abs(grid_solve.albedo_check(grid.network_at(p))
                                   - grid_solve.albedo_check(fit.network)).max()))
    return np.array(errors)


def texel_errors(out: Path, size: int, count: int) -> np.ndarray:
    """Albedo errors of ``count`` random texels of the bake in ``out`` (maps resampled to
    ``size`` as the bake did) against ``convert``'s export of each texel's own stack."""
    textured, params, grid, _ = _baked_grid(out)
    maps = [resample(m.values, (size, size)) for m in textured.maps]
    rng = np.random.default_rng(7)
    mu = np.cos(np.radians(grid_solve.CHECK_THETA_DEG))
    errors = []
    for i in rng.choice(size * size, size=min(count, size * size), replace=False):
        r, c = divmod(int(i), size)
        p = tuple(float(m[r, c]) for m in maps)
        own = usd_export.fit_stack(grid_solve.stack_at(textured.stack, params, p)).network
        errors.append(float(np.abs(network.albedo(grid.network_at(p), mu)
                                   - network.albedo(own, mu)).max()))
    return np.array(errors)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048])
    ap.add_argument("--cells", type=int, default=60, help="cell centres to check (0: none)")
    ap.add_argument("--max-fits", type=int, default=grid_solve.DEFAULT_MAX_FITS,
                    help="the bake's --max-fits (default: the bake's default)")
    ap.add_argument("--texels", type=int, default=0,
                    help="random texels to compare with their own exports (0: none)")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows = []
    errors = np.zeros(0)
    texels = np.zeros(0)
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            total, timings, result = run(size, Path(tmp), args.max_fits)
            rows.append((size, total, timings, result))
            if size == args.sizes[0] and args.cells > 0:
                errors = cell_errors(Path(tmp) / f"out{size}", args.cells)
            if size == args.sizes[0] and args.texels > 0:
                texels = texel_errors(Path(tmp) / f"out{size}", size, args.texels)
            shutil.rmtree(Path(tmp) / f"out{size}")
    print(f"bake of {EXAMPLE.relative_to(ROOT)} (3 varying fields), in this process; "
          f"load average {load:.1f} at the start")
    head = f"{'texels':>11} {'total':>8} " + " ".join(f"{p:>16}" for p in PHASES)
    print(head + "  (CPU s)")
    for size, total, timings, _ in rows:
        cells = " ".join(f"{timings.get(p, 0.0):16.2f}" for p in PHASES)
        print(f"{size:>5} x {size:<5}{total:8.2f} {cells}")
    base = rows[0]
    r = base[3]
    print(f"grid {' x '.join(map(str, r.grid_shape))} ({r.fits} fits), interpolation error "
          f"<= {r.interpolation_error:.3g} in albedo at {r.checks} checked cell centres")
    verdict = "met" if base[1] <= TARGET_S else "MISSED"
    print(f"{base[0]}^2 end to end: {base[1]:.1f} s CPU vs target <= {TARGET_S:g} s: {verdict}")
    for size, total, timings, _ in rows[1:]:
        extra = total - base[1]
        size_bound = sum(timings.get(p, 0.0) - base[2].get(p, 0.0)
                         for p in ("interpolating", "writing"))
        print(f"{size}^2 / {base[0]}^2: {total / base[1]:.2f}x the CPU; of the extra "
              f"{extra:.1f} s, {size_bound:.1f} s is interpolating and writing")
    if args.cells > 0:
        tol = grid_solve.DEFAULT_TOLERANCE
        print(f"interpolation error at {errors.size} cell centres of the {args.sizes[0]}^2 grid: "
              f"median {np.median(errors):.4f}, 90 % {np.quantile(errors, 0.9):.4f}, max "
              f"{errors.max():.4f}; within the tolerance {tol:g}: {(errors <= tol).sum()} of "
              f"{errors.size}")
    if args.texels > 0:
        print(f"{texels.size} texels of the {args.sizes[0]}^2 bake vs convert's export of "
              f"their own stacks: median {np.median(texels):.4f}, 90 % "
              f"{np.quantile(texels, 0.9):.4f}, max {texels.max():.4f}; within 0.005 (the "
              f"target): {(texels <= 0.005).sum()} of {texels.size}")


if __name__ == "__main__":
    main()
