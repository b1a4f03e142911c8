"""Core throughput: lobes and brdf of a layered stack, against one plain-NumPy GGX lobe.

Run: ``.venv/bin/python benchmarks/bench_core.py [--model tm6] [--repeats N] [--strict]``

For a 3-component stack (dusty gold: coat / medium / conductor) and a 9-component stack (four
dielectric interfaces each over a medium, then a conductor) and batches of 1, 1e3 and 1e5 random
directions, it times

* ``tm_core.lobes(stack, mu)``       (lobe mixtures per second),
* ``tm_core.brdf(stack, wi, wo)``     (BRDF evaluations per second: lobes + evaluate),
* ``tm_core.bsdf.evaluate(lobes, wi, wo)`` on precomputed lobes (the mixture's own cost),
* ``tm_core.sample(stack, wi, u)``    (for information: lobes + sample + evaluate + pdf),
* one GGX lobe ``D G1(wi) G1(wo) / (4 mu_i mu_o)`` written inline in plain NumPy on the same batch,

with the calls interleaved in each repeat and the median time of each kept, and prints each time
as a ratio to the single lobe. Times are process CPU time by default (``--clock cpu``: steadier on
a shared machine, since waiting for a core is not counted); ``--clock wall`` uses perf_counter.
Peak memory is the ``tracemalloc`` peak of one call on 1e5 directions, and the growth of the
process's maximum resident set (``ru_maxrss``) over the run.

Targets, on 1e5 directions of the 3-component stack: lobes within 30x and brdf within
15x of the single-lobe time; peak memory below 500 MB. Each target is printed with its measured
value and met / MISSED; a miss is followed by one line saying what dominates the cost, measured
in the same run (a ``cProfile`` of one call: the functions with the most own time, and for brdf
the split between the lobes and their evaluation). ``--strict`` exits 1 if one is missed.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import resource
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

import tm_core
from tm_core import Conductor, Dielectric, Medium, Stack, bsdf

GOLD = Conductor(ior=(0.18, 0.54, 1.36), k=(3.42, 2.23, 1.86), alpha=0.05)
STACKS = {
    "3-comp dusty gold": Stack(
        (Dielectric(1.5, 0.1), Medium(1.0, 0.755, (0.0, 0.1, 0.3), 0.9), GOLD), name="dusty_gold"
    ),
    "9-comp 4 coats": Stack(
        (
            Dielectric(1.5, 0.1),
            Medium(0.5, 0.755, (0.0, 0.1, 0.3), 0.9),
            Dielectric(1.3, 0.2),
            Medium(0.3, 1.2, (0.05, 0.05, 0.2), 0.5),
            Dielectric(1.6, 0.05),
            Medium(0.2, 0.4, (0.2, 0.1, 0.0), 0.0),
            Dielectric(1.4, 0.3),
            Medium(1.0, 0.1, 0.02, 0.7),
            GOLD,
        ),
        name="four_coats",
    ),
}
BATCHES = (1, 1_000, 100_000)
TARGET_LOBES, TARGET_BRDF, TARGET_MB = 30.0, 15.0, 500.0


def single_lobe(wi: np.ndarray, wo: np.ndarray, alpha: float) -> np.ndarray:
    """One GGX lobe, f = D G1(wi) G1(wo) / (4 mu_i mu_o), in plain NumPy (the yardstick)."""
    h = wi + wo
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    a2 = alpha * alpha
    c2 = h[..., 2] ** 2
    d = a2 / (np.pi * (c2 * (a2 - 1.0) + 1.0) ** 2)
    mu_i, mu_o = wi[..., 2], wo[..., 2]
    g1_i = 2.0 / (1.0 + np.sqrt(1.0 + a2 * (1.0 - mu_i**2) / mu_i**2))
    g1_o = 2.0 / (1.0 + np.sqrt(1.0 + a2 * (1.0 - mu_o**2) / mu_o**2))
    return d * g1_i * g1_o / (4.0 * mu_i * mu_o)


def directions(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random incident / outgoing directions (cosines in [0.05, 1]) and sampling uniforms."""
    rng = np.random.default_rng(seed)

    def dirs() -> np.ndarray:
        mu = rng.uniform(0.05, 1.0, n)
        phi = rng.uniform(0.0, 2.0 * np.pi, n)
        s = np.sqrt(1.0 - mu * mu)
        return np.stack([s * np.cos(phi), s * np.sin(phi), mu], axis=-1)

    return dirs(), dirs(), rng.random((n, 3))


CLOCK = time.process_time


def timed(fn: Callable[[], object]) -> float:
    t0 = CLOCK()
    fn()
    return CLOCK() - t0


def bench(stack: Stack, n: int, model: str, repeats: int) -> dict[str, float]:
    wi, wo, u = directions(n, seed=n)
    mu = wi[:, 2].copy()
    lobes = tm_core.lobes(stack, mu, model=model)
    calls = {
        "one lobe": lambda: single_lobe(wi, wo, 0.3),
        "lobes": lambda: tm_core.lobes(stack, mu, model=model),
        "brdf": lambda: tm_core.brdf(stack, wi, wo, model=model),
        "evaluate": lambda: bsdf.evaluate(lobes, wi, wo),
        "sample": lambda: tm_core.sample(stack, wi, u, model=model),
    }
    for fn in calls.values():  # warm-up (tables, caches, first-touch allocations)
        fn()
    times: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            times[k].append(timed(fn))
    return {k: statistics.median(v) for k, v in times.items()}


def peak_mb(stack: Stack, n: int, model: str) -> dict[str, float]:
    wi, wo, u = directions(n, seed=n)
    out = {}
    for name, fn in (
        ("lobes", lambda: tm_core.lobes(stack, wi[:, 2].copy(), model=model)),
        ("brdf", lambda: tm_core.brdf(stack, wi, wo, model=model)),
        ("sample", lambda: tm_core.sample(stack, wi, u, model=model)),
    ):
        tracemalloc.start()
        fn()
        out[name] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    return out


def hot_spots(fn: Callable[[], object], top: int = 3) -> str:
    """What one call of ``fn`` spends its time in: the ``top`` functions by own time, each with
    its share of the call (cProfile; its overhead inflates small Python functions a little)."""
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    stats = pstats.Stats(prof)
    rows = stats.stats  # type: ignore[attr-defined]  # pstats keeps its table untyped
    total = sum(r[2] for r in rows.values()) or 1.0
    hot = sorted(rows.items(), key=lambda kv: kv[1][2], reverse=True)[:top]
    parts = []
    for (path, _line, name), r in hot:
        module = os.path.splitext(os.path.basename(path))[0] if path != "~" else "numpy"
        parts.append(f"{module}.{name.strip('<>')} {100 * r[2] / total:.0f}%")
    return ", ".join(parts)


def why_missed(name: str, stack: Stack, model: str, t: dict[str, float]) -> str:
    """One line on what dominates a missed target's cost, measured now."""
    if name == "lobes":
        mu = directions(100_000, seed=100_000)[0][:, 2].copy()
        return (f"{model} lobe mixture on 1e5 directions, own time: "
                + hot_spots(lambda: tm_core.lobes(stack, mu, model=model)))
    if name == "brdf":
        share = 100 * t["lobes"] / t["brdf"]
        what = "the lobes dominate" if share >= 50 else "evaluating the mixture dominates"
        return (f"brdf = lobes ({share:.0f}% of it, {t['lobes'] / t['one lobe']:.1f}x alone) + "
                f"evaluating the mixture ({t['evaluate'] / t['one lobe']:.1f}x): {what}")
    return "tracemalloc peak of the largest call (see the table above)"


def maxrss_mb() -> float:
    # ru_maxrss is in KiB on Linux (bytes on macOS).
    scale = 1.0 if sys.platform == "darwin" else 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale / 2**20


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="tm6", choices=sorted(tm_core.MODELS))
    parser.add_argument("--repeats", type=int, default=0, help="repeats per batch (default: auto)")
    parser.add_argument("--strict", action="store_true", help="exit 1 if a target is missed")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                        help="process CPU time (default) or wall-clock time")
    args = parser.parse_args(argv)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter

    try:
        tm_core.MODELS[args.model]  # imports the model's module
    except ImportError as exc:
        print(f"model {args.model!r} is not available ({exc})", file=sys.stderr)
        return 2

    rss0 = maxrss_mb()
    print(f"layertm core benchmark: model={args.model}, numpy {np.__version__}, {args.clock} time, "
          f"median of interleaved repeats; ratio = time / time of one plain-NumPy GGX lobe")
    print(f"load average {' '.join(f'{v:.1f}' for v in os.getloadavg())} on {os.cpu_count()} CPUs")
    header = (f"{'stack':<18} {'lobes':>5} {'N':>7} | {'one lobe':>9} | "
              f"{'lobes/s':>10} {'ratio':>6} | {'brdf/s':>10} {'ratio':>6} | {'evaluate':>6} | "
              f"{'sample/s':>10} {'ratio':>6}")
    print(header)
    print("-" * len(header))
    results: dict[tuple[str, int], dict[str, float]] = {}
    for label, stack in STACKS.items():
        n_lobes = tm_core.lobes(stack, np.array([1.0]), model=args.model).n_lobes
        for n in BATCHES:
            repeats = args.repeats or (201 if n == 1 else 41 if n <= 1000 else 7)
            t = bench(stack, n, args.model, repeats)
            results[(label, n)] = t
            r = {k: t[k] / t["one lobe"] for k in t}
            print(f"{label:<18} {n_lobes:>5} {n:>7} | {t['one lobe'] * 1e3:>7.3f}ms | "
                  f"{n / t['lobes']:>10.3g} {r['lobes']:>5.1f}x | "
                  f"{n / t['brdf']:>10.3g} {r['brdf']:>5.1f}x | {r['evaluate']:>7.1f}x | "
                  f"{n / t['sample']:>10.3g} {r['sample']:>5.1f}x")

    print()
    print("peak memory of one call on 1e5 directions (tracemalloc, MiB):")
    peaks = {}
    for label, stack in STACKS.items():
        peaks[label] = peak_mb(stack, 100_000, args.model)
        print(f"  {label:<18} " + "  ".join(f"{k} {v:7.1f}" for k, v in peaks[label].items()))
    rss1 = maxrss_mb()
    print(f"process max RSS {rss1:.0f} MiB (+{rss1 - rss0:.0f} MiB over the run, "
          f"{rss0:.0f} MiB after imports)")

    label = "3-comp dusty gold"
    t = results[(label, 100_000)]
    checks = [
        ("lobes", f"lobes within {TARGET_LOBES:g}x", t["lobes"] / t["one lobe"], TARGET_LOBES),
        ("brdf", f"brdf within {TARGET_BRDF:g}x", t["brdf"] / t["one lobe"], TARGET_BRDF),
        ("memory", f"peak memory < {TARGET_MB:g} MB",
         max(peaks[label].values()) * 2**20 / 1e6, TARGET_MB),
    ]
    print()
    print(f"targets ({label}, 1e5 directions; measured value, then met or MISSED):")
    missed = 0
    for key, name, value, limit in checks:
        ok = value < limit
        missed += not ok
        print(f"  {name:<24} {value:8.1f}  {'met' if ok else 'MISSED'}")
        if not ok:
            print(f"    why: {why_missed(key, STACKS[label], args.model, t)}")
    return 1 if (missed and args.strict) else 0


if __name__ == "__main__":
    sys.exit(main())
