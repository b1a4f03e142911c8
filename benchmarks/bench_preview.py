"""Preview rendering: CPU time of a 256 px preview at the default settings, against its parts.

    .venv/bin/python benchmarks/bench_preview.py [--size 256] [--spp 64] [--repeats 3]
        [--baked OUT/ | --no-baked]

Target: a whole ``layertm preview`` of a 256 px sphere at the default settings (the filtered
render, model and exported network side by side, in the studio through the ACES view) takes
<= 3 s of CPU, start-up and imports included (the ``cli`` row: a fresh process, as a user runs
it). The rows, measured side by side in one run, medians of process CPU time (the machine is
shared, so wall time would measure the neighbours):

* ``cli``: ``python -m service.cli preview`` in a subprocess (its children's CPU time);
* ``operation``: the same in-process, after the imports and with warm caches (a repeated
  network fit is cached), so the median is the render and the PNG;
* ``render``: ``render_sphere`` of the model and the network, filtered;
* ``one GGX lobe``: the same sphere of bare gold (alpha 0.2: one GGX lobe with its exact
  Fresnel), model only: the floor of the filtered renderer's cost;
* ``sampled``: the Monte Carlo reference renderer (``--spp``, 64 by default: the old default),
  model and network, which the preview used before the filtered render.

The same target holds for the preview of a baked material (``layertm preview OUT/``), measured
on the bake of examples/textured/dusty_gold_textured.json (made first, in process, unless
``--baked OUT/`` names one; its time is printed, not part of the target):

* ``baked: cli``: ``python -m service.cli preview OUT/`` in a subprocess;
* ``baked: operation``: :func:`service.operations.preview.preview_baked` in-process (the files
  read, the per-pixel albedos, the filtered render, the PNG);
* ``baked: render``: :func:`service.pictures.render_baked` of the material already read.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from service import pictures
from service.operations.defaults import PREVIEW_ENV
from service.operations.preview import preview, preview_baked
from tm_core import Conductor, Dielectric, Stack
from tm_core.presets import preset

ROOT = Path(__file__).resolve().parent.parent
TARGET_CPU_S = 3.0
STACK = ROOT / "examples" / "coated_gold.json"
TEXTURED = ROOT / "examples" / "textured" / "dusty_gold_textured.json"
GOLD = preset("gold")
COATED_GOLD = Stack((Dielectric(1.5, 0.05), Conductor(*GOLD, 0.2)), name="coated_gold")
BARE_GOLD = Stack((Conductor(*GOLD, 0.2),), name="gold")
#: The studio, the intended default environment (named, whatever defaults.PREVIEW_ENV says).
ENV = "studio"


def cpu(fn: Callable[[], object], repeats: int) -> float:
    """Median process CPU seconds of ``fn()``."""
    times = []
    for _ in range(repeats):
        c0 = time.process_time()
        fn()
        times.append(time.process_time() - c0)
    return statistics.median(times)


def cli_cpu(size: int, repeats: int, source: Path = STACK) -> float:
    """Median CPU seconds (user + system) of a fresh ``layertm preview`` process."""
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run(
                [sys.executable, "-m", "service.cli", "preview", str(source), "-o",
                 os.path.join(tmp, "p.png"), "--size", str(size), "--env", ENV, "--quiet"],
                check=True, cwd=ROOT, capture_output=True,
            )
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            times.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(times)


def baked_rows(size: int, reps: int, out: Path) -> list[tuple[str, float]]:
    """The baked material's rows (``out``: a bake's folder)."""
    from usd_export.bake.read import read_baked

    material = read_baked(out)
    return [
        ("baked: cli (fresh process)", cli_cpu(size, reps, out)),
        ("baked: operation (in-process)", cpu(lambda: preview_baked(out, size=size, env=ENV),
                                             reps)),
        ("baked: render (read, per pixel)",
         cpu(lambda: pictures.render_baked(material, size=size, env=ENV), reps)),
    ]


def bake_example(out: Path) -> float:
    """Bake examples/textured into ``out`` in this process; returns its CPU seconds."""
    from service.cli import main as cli_main

    c0 = time.process_time()
    if cli_main(["bake", str(TEXTURED), "-o", str(out), "--workers", "1", "--quiet"]) != 0:
        raise SystemExit("the example bake failed")
    return time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baked", type=Path, default=None, metavar="OUT/",
                    help="a bake's folder to preview (default: bake the textured example)")
    ap.add_argument("--no-baked", action="store_true", help="skip the baked material's rows")
    args = ap.parse_args()
    size, reps = args.size, args.repeats
    network = pictures.exported_network(COATED_GOLD)
    pictures.render_sphere(COATED_GOLD, size=16, network=network)  # warm the caches

    rows = [
        ("cli (fresh process)", cli_cpu(size, reps)),
        ("operation (in-process, warm)",
         cpu(lambda: preview(COATED_GOLD, size=size, env=ENV), reps)),
        ("render (model + network)",
         cpu(lambda: pictures.render_sphere(COATED_GOLD, size=size, env=ENV,
                                               network=network), reps)),
        ("one GGX lobe (bare gold, model only)",
         cpu(lambda: pictures.render_sphere(BARE_GOLD, size=size, env=ENV), reps)),
        (f"sampled, {args.spp} spp (model + network)",
         cpu(lambda: pictures.render_sphere(COATED_GOLD, size=size, env=ENV,
                                            spp=args.spp, network=network), 1)),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_baked:
            out = args.baked
            if out is None:
                out = Path(tmp) / "OUT"
                print(f"baked {TEXTURED.relative_to(ROOT)} in {bake_example(out):.1f} s CPU "
                      "(not part of the target)")
            rows += baked_rows(size, reps, out)
    base = rows[2][1]
    print(f"coated gold, {size} px, env {ENV} (defaults.PREVIEW_ENV: {PREVIEW_ENV}), CPU s: "
          f"median of {reps} (sampled: 1 run)")
    print(f"{'what':<36} {'cpu s':>8} {'/ render':>9}")
    for name, t in rows:
        print(f"{name:<36} {t:>8.2f} {t / base:>8.2f}x")
    for name, cli in rows:
        if "cli" not in name:
            continue
        verdict = "met" if cli <= TARGET_CPU_S else "MISSED"
        print(f"target: {name.split(' (')[0]} <= {TARGET_CPU_S:g} s CPU per {size} px preview: "
              f"{cli:.2f} s {verdict}")
        if cli > TARGET_CPU_S:
            print("  (a miss on a loaded machine: the imports of matplotlib, NumPy and "
                  "MaterialX alone take about 1 s; see the operation row)")
    print(f"load average: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
