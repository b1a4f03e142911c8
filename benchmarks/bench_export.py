"""Time the export of a stack per stage: model, fit, measure, USD build, serialisation.

    python benchmarks/bench_export.py [--repeats N] [--json]

Stacks: a 3-component stack (coat / scattering medium / conductor, like examples/dusty_gold)
and a 9-component stack (four coat + medium pairs over a conductor). For each, the median over
N repeats (after one warm-up run that pays the pxr / MaterialX imports) of

* model    : tm_core lobes and albedo on the 46 fit angles (the default model, tmx; the
             warm-up run also pays tmx's per-stack set-up, cached afterwards, so the medians are
             for a stack already seen: a first conversion of a new 3-component stack took 135 ms
             CPU against 67 ms with tm6 when tmx became the default)
* fit      : targets, merging, generalized_schlick fits (usd_export.merge, usd_export.fit)
* measure  : BRDF error grid (model BRDF and exported network on 7 x 768 direction pairs)
* build    : the UsdShade stage (material, network, preview surface, sphere, binding)
* serialise: layer.ExportToString() (usda), or Export + read back (usdc), or MaterialX
             build + validate + XML (mtlx)

and the share of each stage in the in-process usda convert. The project's target: a 3-component
stack converts to usda in under 100 ms median, with model + fit + measure at most half of it.
"""

from __future__ import annotations

import argparse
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


CLOCK = time.perf_counter


def _one(stack: Stack, fmt: str) -> dict[str, float]:
    t: dict[str, float] = {}
    fit = pipeline.fit_stack(stack, usd_export.DEFAULT_MAX_LOBES, DEFAULT_MODEL, timings=t,
                             clock=CLOCK)
    res_name = usd_export.unique_names([stack.name])[0]
    prov = usd_export.provenance(stack, fit)
    spec = usd_export.MaterialSpec(res_name, fit.network, prov, usd_export.preview_params(
        fit.lobes, usd_export.normal_albedo(fit)))
    t0 = CLOCK()
    if fmt == "mtlx":
        materialx.to_mtlx_bytes([spec])
        t["build"] = 0.0
        t["serialise"] = CLOCK() - t0
        return t
    _, layer = usd.build_stage([spec])
    t1 = CLOCK()
    t["build"] = t1 - t0
    if fmt == "usda":
        layer.ExportToString()
    else:
        import os
        import tempfile

        fd, tmp = tempfile.mkstemp(suffix=".usdc")
        os.close(fd)
        layer.Export(tmp)
        with open(tmp, "rb") as fh:
            fh.read()
        os.unlink(tmp)
    t["serialise"] = CLOCK() - t1
    return t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cpu", action="store_true",
                    help="time stages with process CPU time (time.process_time) instead of wall "
                    "time: far less sensitive to other load on the machine; run with "
                    "OPENBLAS_NUM_THREADS=1 so that CPU time is single-core time")
    args = ap.parse_args(argv)
    global CLOCK
    if args.cpu:
        CLOCK = time.process_time
    usd_export.warm_up()
    results: dict[tuple[str, str], dict[str, Any]] = {}
    for label, stack in STACKS.items():
        n_comp = len(stack.components())
        n_lobes = tm_core.lobes(stack, 1.0).n_lobes
        for fmt in ("usda", "usdc", "mtlx"):
            _one(stack, fmt)   # warm-up
            runs = [_one(stack, fmt) for _ in range(args.repeats)]
            totals = [sum(r.values()) for r in runs]
            end_to_end = []
            for _ in range(max(3, args.repeats // 3)):
                t0 = CLOCK()
                usd_export.convert([stack], fmt)
                end_to_end.append(CLOCK() - t0)
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            results[(label, fmt)] = {
                "components": n_comp, "model_lobes": n_lobes,
                "stages_ms": {k: 1e3 * v for k, v in med.items()},
                "total_ms": 1e3 * statistics.median(totals),
                "convert_ms": 1e3 * statistics.median(end_to_end),
            }
    if args.json:
        json.dump({f"{k[0]} {k[1]}": v for k, v in results.items()}, sys.stdout, indent=2)
        print()
        return 0
    stages = ("model", "fit", "measure", "build", "serialise")
    kind = "CPU time" if args.cpu else "wall time"
    print(f"median of {args.repeats} runs, {kind} (ms); share of the staged total in parentheses")
    head = f"{'stack':<13} {'fmt':<5} " + " ".join(f"{s:>15}" for s in stages) + \
        f" {'total':>8} {'convert()':>9}"
    print(head)
    print("-" * len(head))
    for (label, fmt), r in results.items():
        tot = r["total_ms"]
        cells = " ".join(f"{r['stages_ms'][s]:7.1f} ({100 * r['stages_ms'][s] / tot:4.1f}%)"
                         for s in stages)
        print(f"{label:<13} {fmt:<5} {cells} {tot:8.1f} {r['convert_ms']:9.1f}")
    r = results[("3-component", "usda")]
    fit_share = r["stages_ms"]["model"] + r["stages_ms"]["fit"] + r["stages_ms"]["measure"]
    share = 100 * fit_share / r["total_ms"]
    print("\ntargets (3-component usda; measured value, then met or MISSED):")
    ok = r["convert_ms"] < 100
    print(f"  convert() < 100 ms                {r['convert_ms']:7.1f} ms  "
          f"{'met' if ok else 'MISSED'}")
    if not ok:
        ranked = sorted(stages, key=lambda k: r["stages_ms"][k], reverse=True)
        print("    why: " + ", ".join(
            f"{k} {r['stages_ms'][k]:.1f} ms ({100 * r['stages_ms'][k] / r['total_ms']:.0f}%)"
            for k in ranked[:3]) + f" of the staged {r['total_ms']:.1f} ms dominate"
            + ("; the machine is loaded (load average "
               f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)" if not args.cpu else ""))
    ok = share <= 50
    print(f"  model + fit + measure <= 50 %     {share:7.0f} %   {'met' if ok else 'MISSED'}"
          f"  ({fit_share:.1f} ms)")
    if not ok:
        print(f"    why: fit {r['stages_ms']['fit']:.1f} ms, model {r['stages_ms']['model']:.1f} "
              f"ms, measure {r['stages_ms']['measure']:.1f} ms against build + serialise "
              f"{r['stages_ms']['build'] + r['stages_ms']['serialise']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
