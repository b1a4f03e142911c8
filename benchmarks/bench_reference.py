"""Cost of the Monte Carlo reference against TM6 for the same directional albedo.

For three stacks, the time ``tm_core.mc.albedo`` needs to reach a 1% relative standard error on
the albedo at theta_i = 30 degrees (every channel), against the time ``tm_core.albedo`` (TM6)
needs for the same number; also the walk and scattering-event throughput of the walk.

Method: a pilot run measures the per-walk relative standard deviation s (worst channel); the
walks needed are n = (s / 0.01)^2; the run with n walks is then timed and its achieved relative
error printed (if it misses 1%, n grows by the missing factor and the run is repeated). TM6 is
timed as the best of several repeats after a warm-up call (table loading excluded).

Usage: ``python benchmarks/bench_reference.py [--target 0.01] [--seed 0]``. Runs on one core
(NumPy's own kernels are single-threaded here).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

import tm_core
from tm_core import mc
from tm_core.stack import Conductor, Dielectric, Medium, Stack

GOLD = Conductor(ior=(0.18, 0.42, 1.37), k=(3.42, 2.35, 1.77))

STACKS = {
    "smooth coat / rough gold": Stack([Dielectric(1.5), Conductor(GOLD.ior, GOLD.k, 0.3)]),
    "rough coat / scattering medium / gold": Stack([
        Dielectric(1.5, 0.2),
        Medium(0.5, (2.0, 1.5, 1.0), (0.05, 0.1, 0.3), 0.5),
        GOLD,
    ]),
    "Fig. 1: medium (sigma_s 0.755, g 0.9) / smooth gold": Stack([
        Medium(1.0, 0.755, 0.0, 0.9),
        GOLD,
    ]),
}


def _rel_sd(est: mc.Estimate, n: int) -> float:
    return float(np.max(est.stderr * math.sqrt(n) / np.maximum(est.value, 1e-300)))


def bench_mc(stack: Stack, mu: float, target: float, seed: int) -> dict:
    pilot_n = 20_000
    est = mc.albedo(stack, mu, pilot_n, seed=seed)
    n = max(1000, math.ceil((_rel_sd(est, pilot_n) / target) ** 2))
    for attempt in range(3):
        stats = mc.WalkStats()
        t0, c0 = time.perf_counter(), time.process_time()
        est = mc.albedo(stack, mu, n, seed=seed + 1 + attempt, stats=stats)
        secs, cpu = time.perf_counter() - t0, time.process_time() - c0
        rel = float(np.max(est.stderr / est.value))
        if rel <= target:
            break
        n = math.ceil(n * (rel / target) ** 2 * 1.05)
    return {"n": n, "seconds": secs, "cpu": cpu, "rel": rel, "value": est.value, "stats": stats}


def bench_throughput(stack: Stack, mu: float, n: int = mc.CHUNK) -> tuple[float, float, float]:
    """Steady state on one full chunk: (walks/s, events/s) per CPU second, events per walk."""
    stats = mc.WalkStats()
    c0 = time.process_time()
    mc.albedo(stack, mu, n, seed=99, stats=stats)
    cpu = time.process_time() - c0
    return stats.walks / cpu, stats.events / cpu, stats.events / stats.walks


def bench_tm6(stack: Stack, mu: float, repeats: int = 50, batch: int = 1024
              ) -> tuple[float, float, np.ndarray]:
    """Best time of one tm6 albedo call, and the per-direction time in a batch of ``batch``."""
    value = tm_core.albedo(stack, mu)  # warm-up: tables, imports
    mus = np.full(batch, mu)
    tm_core.albedo(stack, mus)
    best = best_b = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeats):
            tm_core.albedo(stack, mu)
        best = min(best, (time.perf_counter() - t0) / repeats)
        t0 = time.perf_counter()
        tm_core.albedo(stack, mus)
        best_b = min(best_b, (time.perf_counter() - t0) / batch)
    return best, best_b, np.asarray(value)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", type=float, default=0.01, help="relative standard error")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-tm6", action="store_true", help="time the Monte Carlo side only")
    args = ap.parse_args(argv)
    mu = math.cos(math.radians(30.0))
    print(f"albedo at theta_i = 30 deg, mc to {100 * args.target:g}% relative standard error")
    print("times: wall clock (and CPU time of this process, which is what one core would take "
          "on an idle machine)")
    tot_w = tot_e = tot_cpu = 0.0
    for name, stack in STACKS.items():
        r = bench_mc(stack, mu, args.target, args.seed)
        s = r["stats"]
        print(f"\n{name}")
        print(f"  mc : {r['n']:>9d} walks  {r['seconds']:8.3f} s (cpu {r['cpu']:.3f} s)  "
              f"rel.err {100 * r['rel']:.2f}%  albedo {np.array2string(r['value'], precision=4)}")
        print(f"       this run: {s.walks / r['cpu']:,.0f} walks/s, {s.events / r['cpu']:,.0f} "
              f"events/s per CPU second ({s.events / s.walks:.1f} events/walk)")
        ws, es, epw = bench_throughput(stack, mu)
        tot_w, tot_e, tot_cpu = tot_w + mc.CHUNK, tot_e + epw * mc.CHUNK, tot_cpu + mc.CHUNK / ws
        print(f"       steady state ({mc.CHUNK} walks): {ws:,.0f} walks/s, {es:,.0f} events/s "
              f"per CPU second")
        if not args.no_tm6:
            t6, t6b, v6 = bench_tm6(stack, mu)
            print(f"  tm6: {1e3 * t6:.3f} ms per call, {1e6 * t6b:.1f} us per direction in a "
                  f"batch of 1024  albedo {np.array2string(v6, precision=4)}")
            ratio = r["seconds"] / t6b
            print(f"  ratio mc / tm6 time: {r['seconds'] / t6:,.0f} (one call, wall), "
                  f"{ratio:,.0f} (batched tm6, wall)  target >= 1e4: "
                  f"{'met' if ratio >= 1e4 else 'MISSED'}")
            if ratio < 1e4:
                print(f"    why: mc needed only {r['n']:,} walks for "
                      f"{100 * args.target:g}% ({r['seconds']:.3f} s) against "
                      f"{1e6 * t6b:.1f} us per tm6 direction")
    events = tot_e / tot_cpu
    print(f"\nsteady state over the three stacks: {tot_w / tot_cpu:,.0f} walks/s, "
          f"{events:,.0f} scattering events/s per CPU second  target >= 1e6 (one core): "
          f"{'met' if events >= 1e6 else 'MISSED'}")
    if events < 1e6:
        print(f"    why: {1e9 / events:.0f} ns of CPU per event ({tot_e / tot_w:.1f} events per "
              f"walk); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
