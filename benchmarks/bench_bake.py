"""Bake benchmark: 1024 x 1024 texels with three varying fields, end to end, CPU seconds.

Bakes examples/textured/dusty_gold_textured.json (the coat's roughness, the dust's thickness
and its blue absorption vary) at --size 1024 and 2048, in this process (``workers=1``, so
``time.process_time`` counts every fit), and prints side by side the CPU seconds of solving
(the model), fitting (fit + measure), checking (the interpolation error), interpolating the
tiles and writing the maps and documents; the targets: 1024^2 in <= 60 s CPU; doubling the
resolution costs mostly interpolation and writing (the grid, hence the fits, does not depend on
the size).

    .venv/bin/python benchmarks/bench_bake.py [--sizes 1024 2048]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from service.operations.bake import bake_spec
from service.schema import parse_spec

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "textured" / "dusty_gold_textured.json"
TARGET_S = 60.0
PHASES = ("solving", "fitting", "checking", "interpolating", "writing")


def run(size: int, folder: Path) -> tuple[float, dict[str, float], object]:
    spec = parse_spec(EXAMPLE.read_bytes())
    t0 = time.process_time()
    result = bake_spec(spec, EXAMPLE.parent, folder / f"out{size}", size=(size, size),
                       workers=1)
    return time.process_time() - t0, result.timings, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048])
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            total, timings, result = run(size, Path(tmp))
            rows.append((size, total, timings, result))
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


if __name__ == "__main__":
    main()
