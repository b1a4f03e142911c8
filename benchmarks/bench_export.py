"""CPU time of ``usd_export.convert`` for stacks not seen before, per stage and per format.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_export.py [--repeats N] [--json]

Stacks: a 3-component stack (coat / scattering medium / conductor, like examples/dusty_gold)
and a 9-component stack (four coat + medium pairs over a conductor). Every repeat converts a
stack *not seen before* in the process (its medium thickness and coat index moved a little, so
no cache of tm_core or of the fitter holds it), and, side by side in the same run, the same
stack again (seen: the model's per-stack work cached). Medians of process CPU time
(``time.process_time``; single-core with OPENBLAS_NUM_THREADS=1), after one warm-up conversion
that pays the pxr / MaterialX imports. Stages of a new stack (``fit_stack``'s timings plus the
writers):

* model    : tm_core lobes and albedo on the fit angles (the default model, tmx)
* fit      : targets, merging, the network's fit (usd_export.merge, usd_export.fit)
* measure  : BRDF error grid (model BRDF and exported network)
* write    : the writers: MaterialX document (build, serialise, validate) or UsdShade stage
             (build, serialise)

Target: convert() of a new 3-component stack <= 100 ms CPU median, every format.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from typing import Any

import tm_core
import usd_export
from tm_core import DEFAULT_MODEL, Conductor, Dielectric, Medium, Stack
from usd_export import materialx, pipeline, usd

STACKS = {
    "3-component": Stack((Dielectric(1.5, 0.05), Medium(0.5, 0.8, (0.02, 0.08, 0.3), 0.6),
                          Conductor((0.18, 0.42, 1.37), (3.42, 2.35, 1.77), 0.15)),
                         name="three"),
    "9-component": Stack(tuple(
        layer for i in range(4)
        for layer in (Dielectric(1.4 + 0.05 * i, 0.05 + 0.05 * i),
                      Medium(0.3, 0.4, (0.05, 0.05 * (i + 1), 0.1), 0.5))
    ) + (Conductor((0.18, 0.42, 1.37), (3.42, 2.35, 1.77), 0.15),), name="nine"),
}
FORMATS = ("usda", "usdc", "mtlx")
TARGET_MS = 100.0
CLOCK = time.process_time


def new_stack(stack: Stack, k: int) -> Stack:
    """``stack`` with every medium 0.1 % thicker and every coat index 1e-4 higher per ``k``:
    the same kind of stack, never seen before by any cache (k = 1, 2, ...)."""
    layers = []
    for layer in stack.layers:
        if isinstance(layer, Medium):
            layer = dataclasses.replace(layer, thickness=layer.thickness * (1 + 1e-3 * k))
        elif isinstance(layer, Dielectric):
            layer = dataclasses.replace(layer, ior=layer.ior + 1e-4 * k)
        layers.append(layer)
    return Stack(tuple(layers), name=stack.name)


def _staged(stack: Stack, fmt: str) -> dict[str, float]:
    """The stages of one conversion (what convert does, timed piece by piece)."""
    t: dict[str, float] = {}
    fit = pipeline.fit_stack(stack, usd_export.DEFAULT_MAX_LOBES, DEFAULT_MODEL, timings=t,
                             clock=CLOCK)
    t0 = CLOCK()
    name = usd_export.unique_names([stack.name])[0]
    spec = usd_export.MaterialSpec(name, fit.network, usd_export.provenance(stack, fit),
                                   usd_export.preview_params(fit.lobes,
                                                             usd_export.normal_albedo(fit)))
    if fmt == "mtlx":
        materialx.to_mtlx_bytes([spec])
    else:
        usd.to_usd_bytes([spec], fmt)
    t["write"] = CLOCK() - t0
    return t


def _convert_ms(stack: Stack, fmt: str) -> float:
    t0 = CLOCK()
    usd_export.convert([stack], fmt)
    return 1e3 * (CLOCK() - t0)


def measure(repeats: int) -> dict[str, dict[str, Any]]:
    """label fmt -> medians: convert of new and seen stacks, and the stages (ms)."""
    usd_export.warm_up()
    out: dict[str, dict[str, Any]] = {}
    k = 0
    for label, base in STACKS.items():
        _convert_ms(base, "usda")   # warm-up: imports, the model's first set-up
        for fmt in FORMATS:
            new, seen, stages = [], [], []
            for _ in range(repeats):
                k += 1
                new.append(_convert_ms(new_stack(base, k), fmt))
                seen.append(_convert_ms(base, fmt))
                k += 1
                stages.append(_staged(new_stack(base, k), fmt))
            out[f"{label} {fmt}"] = {
                "components": len(base.components()),
                "model_lobes": tm_core.lobes(base, 1.0).n_lobes,
                "new_ms": statistics.median(new), "seen_ms": statistics.median(seen),
                "stages_ms": {s: 1e3 * statistics.median(r[s] for r in stages)
                              for s in stages[0]},
            }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cpu", action="store_true",
                    help="CPU time, which is always used now (kept so older command lines run)")
    args = ap.parse_args(argv)
    res = measure(args.repeats)
    if args.json:
        json.dump(res, sys.stdout, indent=2)
        print()
        return 0
    load = os.getloadavg()[0]
    print(f"median of {args.repeats} runs, CPU ms (time.process_time); load average {load:.1f} "
          f"on {os.cpu_count()} CPUs")
    stages = ("model", "fit", "measure", "write")
    head = (f"{'stack':<13} {'fmt':<5} {'new':>7} {'seen':>7} {'new/seen':>8}  "
            + " ".join(f"{s:>8}" for s in stages))
    print(head)
    print("-" * len(head))
    for key, r in res.items():
        label, fmt = key.split()
        print(f"{label:<13} {fmt:<5} {r['new_ms']:7.1f} {r['seen_ms']:7.1f} "
              f"{r['new_ms'] / r['seen_ms']:8.2f}  "
              + " ".join(f"{r['stages_ms'][s]:8.1f}" for s in stages))
    print(f"\ntarget: convert() of a new 3-component stack <= {TARGET_MS:.0f} ms CPU median")
    worst = max(FORMATS, key=lambda f: res[f"3-component {f}"]["new_ms"])
    r = res[f"3-component {worst}"]
    ok = r["new_ms"] <= TARGET_MS
    print(f"  worst format {worst}: {r['new_ms']:.1f} ms = {r['new_ms'] / TARGET_MS:.2f} x "
          f"the target: {'met' if ok else 'MISSED'}")
    if not ok:
        top = max(stages, key=lambda s: r["stages_ms"][s])
        print(f"    why: {top} takes {r['stages_ms'][top]:.1f} ms of it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
