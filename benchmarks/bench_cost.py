"""Calibration of the service's pre-start cost estimates (``service.cost``) against measurements.

Runs a set of cold jobs (each stack new: its indices shifted, so that no cache helps) in this
process with one BLAS thread, as a CPU slot runs them: lobes, albedo, BRDF and conversions of
stacks of 2-64 layers with 1-63 distinct indices, rough and smooth coats, media, thick media, for
tmx, tm6 and belcour, and small previews. Prints each job's measured CPU seconds
(``time.process_time``), the estimate and their ratio, then the targets:

* every estimate >= 0.8x its measurement (an estimate is an upper bound; 0.8 leaves room for a
  busy machine's cache contention, which inflates CPU time);
* median estimate / measured <= 2 (not so loose that valid requests are refused or kept out
  of the quick slot).

``--fit`` also prints the least upper bound of the tmx measurements over the law's terms (a
linear programme: minimise the summed relative estimate subject to estimate >= measured), from
which ``service.cost``'s tmx coefficients were taken. The angular model's law is its own
(``tm_core.models.angular.setup_seconds``, measured by ``benchmarks/bench_angular.py``).

Run: ``.venv/bin/python benchmarks/bench_cost.py [--quick] [--fit]`` (a few minutes; ``--quick``
about one).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as in a CPU slot (before NumPy is imported)

from service import cost  # noqa: E402
from service.operations.albedo import albedo_json  # noqa: E402
from service.operations.brdf import brdf_json  # noqa: E402
from service.operations.convert import convert_stack  # noqa: E402
from service.operations.convert import warm_up as convert_warm_up  # noqa: E402
from service.operations.lobes import lobes_json  # noqa: E402
from service.schema import parse_stack  # noqa: E402

GOLD = {"type": "conductor", "material": "gold", "alpha": 0.1}
MEDIUM = {"type": "medium", "thickness": 0.5, "sigma_s": [0.5, 0.6, 0.7], "sigma_a": 0.1, "g": 0.5}
THICK = {"type": "medium", "thickness": 9.9e5, "sigma_s": [1e6, 1e5, 1.0],
         "sigma_a": [0.0, 1e-6, 0.5], "g": 0.9}  # fmt: skip


def coats(layers: int, distinct: int, alpha: float = 0.2) -> list[dict[str, Any]]:
    """``layers - 1`` coats with ``distinct`` distinct indices over gold."""
    return [*({"type": "dielectric", "ior": 1.2 + 0.013 * (i % distinct), "alpha": alpha}
              for i in range(layers - 1)), GOLD]  # fmt: skip


def coat_media(pairs: int, distinct: int, medium: dict[str, Any] = MEDIUM) -> list[dict[str, Any]]:
    """``pairs`` (rough coat, medium) pairs with ``distinct`` distinct indices over gold."""
    out: list[dict[str, Any]] = []
    for i in range(pairs):
        out += [{"type": "dielectric", "ior": 1.2 + 0.013 * (i % distinct), "alpha": 0.2}, medium]
    return [*out, GOLD]


def media(n: int) -> list[dict[str, Any]]:
    return [*([MEDIUM] * n), GOLD]


def angles(n: int) -> list[float]:
    return [89.9 * i / max(1, n - 1) for i in range(n)]


#: (label, job function, stack layers, keyword arguments) of the calibration set
Case = tuple[str, Callable[..., Any], list[dict[str, Any]], dict[str, Any]]


def cases(quick: bool) -> list[Case]:
    lob, conv = lobes_json, convert_stack
    out: list[Case] = []
    shapes = [(2, 1), (8, 2), (8, 4), (16, 4), (16, 8), (32, 8), (32, 16), (64, 2), (64, 16),
              (64, 32), (64, 63)]  # fmt: skip
    if quick:
        shapes = [(2, 1), (16, 8), (64, 32)]
    for n, d in shapes:
        out.append((f"tmx lobes {n} layers {d} indices", lob, coats(n, d),
                    {"theta_deg": [30.0], "model": "tmx"}))  # fmt: skip
    big = [(64, 4), (64, 63)] if not quick else [(64, 32)]
    for n, d in big:
        out += [
            (f"tmx lobes {n}/{d} 256 angles", lob, coats(n, d),
             {"theta_deg": angles(256), "model": "tmx"}),
            (f"tmx lobes smooth {n}/{d}", lob, coats(n, d, 0.0),
             {"theta_deg": [30.0], "model": "tmx"}),
            (f"tmx convert {n}/{d}", conv, coats(n, d), {"fmt": "usda", "max_lobes": 32}),
            (f"tmx albedo {n}/{d} 256 angles", albedo_json, coats(n, d),
             {"theta_deg": angles(256), "model": "tmx"}),
            (f"tmx brdf {n}/{d} 4096 directions", brdf_json, coats(n, d),
             {"theta_i_deg": 30.0, "wo_deg": [(60.0 * (i % 64) / 63, 5.0 * (i // 64))
                                              for i in range(4096)], "model": "tmx"}),
        ]  # fmt: skip
    pairs = [(1, 1), (16, 8), (31, 31)] if not quick else [(31, 31)]
    for p, d in pairs:
        out.append((f"tmx lobes {p} coat+medium pairs, {d} indices", lob, coat_media(p, d),
                    {"theta_deg": [30.0], "model": "tmx"}))  # fmt: skip
    out += [
        ("tmx lobes 63 media", lob, media(63), {"theta_deg": [30.0], "model": "tmx"}),
        ("tmx lobes 31 thick pairs 256 angles", lob, coat_media(31, 31, THICK),
         {"theta_deg": angles(256), "model": "tmx"}),
        ("tmx convert 31 pairs", conv, coat_media(31, 31), {"fmt": "usda", "max_lobes": 32}),
        ("tmx convert 3 layers", conv, coats(3, 2), {"fmt": "usda", "max_lobes": 8}),
        ("tmx convert bare conductor", conv, [GOLD], {"fmt": "usda", "max_lobes": 8}),
    ]  # fmt: skip
    for model in ("tm6", "belcour"):
        out += [
            (f"{model} lobes 64/63 256 angles", lob, coats(64, 63),
             {"theta_deg": angles(256), "model": model}),
            (f"{model} lobes 31 pairs 256 angles", lob, coat_media(31, 31),
             {"theta_deg": angles(256), "model": model}),
            (f"{model} convert 64/32", conv, coats(64, 32),
             {"fmt": "usda", "max_lobes": 32, "model": model}),
        ]  # fmt: skip
    return out


def measure(case: Case, k: int) -> tuple[float, cost.Estimate]:
    """CPU seconds of the cold job (indices shifted by ``k``) and its estimate."""
    _, fn, layers, kwargs = case
    shifted = [{**lay, "ior": round(lay["ior"] + k * 1.7e-4, 7)} if lay["type"] == "dielectric"
               else dict(lay) for lay in layers]  # fmt: skip
    if len(shifted) == 1:  # a bare conductor: no index to shift, its roughness instead
        shifted[0]["alpha"] = round(shifted[0]["alpha"] + k * 1.7e-4, 7)
    stack = parse_stack(json.dumps({"name": "calibration", "layers": shifted}))
    work = cost.job_work(fn, (stack,), kwargs)
    assert work is not None
    t = time.process_time()
    fn(stack, **kwargs)
    return time.process_time() - t, cost.estimate(work)


def fit_tmx(rows: list[tuple[Case, float]]) -> None:
    """Print the least upper bound of the tmx measurements over the law's terms."""
    import numpy as np
    from scipy.optimize import linprog

    names = ["base", "rough x n2", "smooth x n2", "medium x n2", "(K/64)^2", "angle x K",
             "direction x K", "convert", "convert x K", "convert, bare"]  # fmt: skip
    x, y = [], []
    for (_, fn, layers, kwargs), seconds in rows:
        if kwargs.get("model", "tmx") != "tmx":
            continue
        work = cost.job_work(fn, (parse_stack(json.dumps({"layers": layers})),), kwargs)
        assert work is not None
        sc = cost.StackCost.of(work.stack)
        n2 = (sc.ordinates / 64) ** 2
        k = sc.components
        x.append([1.0, sc.rough_interfaces * n2, sc.smooth_interfaces * n2, sc.media * n2,
                  (k / 64) ** 2, work.angles * k, work.directions * k, float(work.convert),
                  work.convert * k, float(work.convert and k == 1)])  # fmt: skip
        y.append(seconds)
    a, b = np.array(x), np.array(y)
    weight = 1 / np.maximum(b, 0.02)
    res = linprog((a * weight[:, None]).sum(0), A_ub=-a, b_ub=-b, bounds=[(0, None)] * a.shape[1])
    print("\nleast upper bound of the tmx measurements (seconds per unit):")
    for name, value in zip(names, res.x, strict=True):
        print(f"  {name:<16} {value:.3g}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smaller set (about a minute)")
    ap.add_argument("--fit", action="store_true", help="also print the tmx least upper bound")
    args = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()}  (cores: {os.cpu_count()})")
    convert_warm_up()  # imports, tables, USD and MaterialX: a CPU slot has them at start
    lobes_json(parse_stack(json.dumps({"layers": coats(2, 1)})), [0.0])
    rows: list[tuple[Case, float]] = []
    ratios: list[float] = []
    print(f"{'job':<44} {'CPU s':>8} {'estimate':>9} {'ratio':>6}")
    for k, case in enumerate(cases(args.quick), start=1):
        seconds, est = measure(case, k)
        rows.append((case, seconds))
        ratios.append(est.seconds / seconds)
        print(f"{case[0]:<44} {seconds:8.3f} {est.seconds:9.3f} {ratios[-1]:6.2f}", flush=True)
    low, median = min(ratios), statistics.median(ratios)
    print(f"\nestimate / measured over {len(ratios)} jobs: min {low:.2f}, median {median:.2f}, "
          f"max {max(ratios):.2f}")  # fmt: skip
    print(f"every estimate >= 0.8x measured: {low:.2f}  (target >= 0.8) "
          f"{'met' if low >= 0.8 else 'MISSED'}")  # fmt: skip
    if low < 0.8:
        worst = min(zip(ratios, rows, strict=True), key=lambda t: t[0])[1]
        print(f"  why: {worst[0][0]} measured {worst[1]:.2f} s, over its law's terms")
    print(f"median estimate / measured: {median:.2f}  (target <= 2) "
          f"{'met' if median <= 2 else 'MISSED'}")  # fmt: skip
    if args.fit:
        fit_tmx(rows)
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
