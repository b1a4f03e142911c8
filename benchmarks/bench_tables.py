"""Accuracy and speed of tm_core.kernels.tables: interpolation error at random off-grid points.

Usage: ``python benchmarks/bench_tables.py [--n 200] [--seed 0] [--corners] [--no-timing]``. For
each region it draws n random points (uniform in the stated ranges), compares the table lookup
with the independent reference quadrature (``scripts.quadrature.reference_integrals``) and prints
the max, the 99th percentile and the mean absolute error, and where the max occurs. Then it times
the lookups on 1e5 points. No targets: the figures are for information (the accuracy the tables
must keep is asserted by tests/tm_core/test_tables.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

# The repository root: run as a file (``python benchmarks/bench_tables.py``) this script would see
# only benchmarks/ on sys.path, and the reference quadrature is a build tool of scripts/, not part
# of the installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.quadrature import reference_integrals
from tm_core.kernels import table_grid, tables

#: Reference rule (as FAST in tests/tm_core/test_tables.py; its own error is ~1e-4).
FAST = {"n_v": 8, "v_panels": 15, "n_chi": 8, "chi_panels": 16}

#: name -> (quantity, sampler(rng, n) -> dict of arrays)
REGIONS = {
    "fgd dielectric eta in [1, 4]": ("fgd", lambda r, n: {
        "eta": r.uniform(1.0, 4.0, n), "kappa": np.zeros(n)}),
    "fgd dielectric eta in [0.2, 1)": ("fgd", lambda r, n: {
        "eta": r.uniform(0.2, 1.0, n), "kappa": np.zeros(n)}),
    "fgd conductor eta in [0.1, 4], kappa in [0.5, 10]": ("fgd", lambda r, n: {
        "eta": np.exp(r.uniform(np.log(0.1), np.log(4.0), n)), "kappa": r.uniform(0.5, 10.0, n)}),
    "fgd conductor eta in [0.1, 4], kappa in (0, 0.5)": ("fgd", lambda r, n: {
        "eta": np.exp(r.uniform(np.log(0.1), np.log(4.0), n)), "kappa": r.uniform(0.0, 0.5, n)}),
    "gd": ("gd", lambda r, n: {}),
    "upper_fraction": ("upper", lambda r, n: {}),
    "tir eta in [0.2, 1)": ("tir", lambda r, n: {"eta": r.uniform(0.2, 1.0, n)}),
}


def _near_critical(lo, hi):
    def sample(r, n):
        eta = r.uniform(0.3, 0.95, n)
        alpha = r.uniform(lo, hi, n)
        mu_c = np.sqrt(1 - eta**2)
        mu = np.clip(mu_c + r.uniform(-3.0, 3.0, n) * table_grid.lobe_width(alpha, eta), 0, 1)
        return {"mu": mu, "alpha": alpha, "eta": eta, "kappa": np.zeros(n)}
    return sample


def _grazing(r, n, metal):
    alpha = r.uniform(1e-4, 0.05, n)
    eta = np.exp(r.uniform(np.log(0.1), np.log(4.0), n)) if metal else r.uniform(1.0, 4.0, n)
    kappa = r.uniform(0.5, 10.0, n) if metal else np.zeros(n)
    return {"mu": r.uniform(0.0, 3.0, n) * alpha, "alpha": alpha, "eta": eta, "kappa": kappa}


#: Hard corners (``--corners``): the samplers also draw mu and alpha.
CORNERS = {
    "fgd near critical, alpha < 4.3e-4": ("fgd", _near_critical(0.0, 4.3e-4)),
    "fgd near critical, alpha in [4.3e-4, 0.03]": ("fgd", _near_critical(4.3e-4, 0.03)),
    "fgd near critical, alpha in [0.03, 0.3]": ("fgd", _near_critical(0.03, 0.3)),
    "tir near critical, alpha < 4.3e-4": ("tir", _near_critical(0.0, 4.3e-4)),
    "tir near critical, alpha in [4.3e-4, 0.03]": ("tir", _near_critical(4.3e-4, 0.03)),
    "fgd grazing mu < 3 alpha, alpha < 0.05, eta in [1, 4]":
        ("fgd", lambda r, n: _grazing(r, n, 0)),
    "fgd grazing mu < 3 alpha, alpha < 0.05, metals": ("fgd", lambda r, n: _grazing(r, n, 1)),
    "gd grazing mu < 3 alpha, alpha < 0.05": ("gd", lambda r, n: _grazing(r, n, 0)),
    "fgd weak absorber eta in [0.6, 1.1], kappa < 0.5": ("fgd", lambda r, n: {
        "eta": r.uniform(0.6, 1.1, n), "kappa": r.uniform(0.0, 0.5, n),
        "mu": r.uniform(0, 1, n), "alpha": r.uniform(0, 0.3, n)}),
}


def lookup(q, mu, alpha, p):
    if q == "fgd":
        return tables.fgd(mu, alpha, p["eta"], p["kappa"])
    if q == "gd":
        return tables.gd(mu, alpha)
    if q == "upper":
        return tables.upper_fraction(mu, alpha)
    return tables.tir(mu, alpha, p["eta"])


def generator_truth(q, mu, alpha, p, i):
    """The generator's quadrature at twice its order (used where the reference is unreliable:
    at grazing incidence with mu < alpha its mirror-centred grid misses the lobe)."""
    from scripts.quadrature import hspace_nodes
    from tm_core.kernels.fresnel import fresnel_conductor

    eta = float(p["eta"][i]) if "eta" in p else 1.0
    kappa = float(p["kappa"][i]) if "kappa" in p else 0.0
    c_crit = float(np.sqrt(1 - eta * eta)) if (kappa == 0 and eta < 1) else None
    qn = hspace_nodes(np.array([mu[i]]), alpha[i], c_crit=c_crit, n_phi=16, phi_panels=16, n_t=16)
    e = qn["w"] * qn["g1o"]
    if q == "gd":
        return float(np.sum(e))
    if q == "upper":
        return float(np.sum(qn["w"]))
    return float(np.sum(e * fresnel_conductor(qn["c"], eta, kappa)))


def reference(q, mu, alpha, p, i):
    eta = float(p["eta"][i]) if "eta" in p else 1.0
    kappa = float(p["kappa"][i]) if "kappa" in p else 0.0
    mu_c = float(np.sqrt(max(1 - eta * eta, 0.0)))
    return reference_integrals(mu[i], alpha[i], eta, kappa, mu_c, **FAST)[q]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--region", default=None, help="substring of a region name")
    ap.add_argument("--corners", action="store_true", help="the hard corners instead")
    ap.add_argument("--no-timing", action="store_true")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    for name, (q, sampler) in (CORNERS if args.corners else REGIONS).items():
        if args.region and args.region not in name:
            continue
        mu, alpha = rng.uniform(size=args.n), rng.uniform(size=args.n)
        p = sampler(rng, args.n)
        mu, alpha = p.pop("mu", mu), p.pop("alpha", alpha)
        got = lookup(q, mu, alpha, p)
        truth = generator_truth if "grazing" in name else reference
        want = np.array([truth(q, mu, alpha, p, i) for i in range(args.n)])
        err = np.abs(got - want)
        i = int(err.argmax())
        inputs = {"mu": mu, "alpha": alpha, **p}
        where = ", ".join(f"{k}={float(v[i]):.8g}" for k, v in inputs.items())
        print(f"{name:52s} max {err.max():.2e}  p99 {np.quantile(err, 0.99):.2e}  "
              f"mean {err.mean():.1e}  (max at {where}; table {got[i]:.5f} ref {want[i]:.5f})")
    if args.no_timing:
        return 0
    n = 100_000
    mu, alpha = rng.uniform(size=n), rng.uniform(size=n)
    eta, kappa = rng.uniform(0.2, 4, n), rng.uniform(0, 10, n)
    table_grid.load_tables()
    for label, fn in [("fgd dielectric", lambda: tables.fgd(mu, alpha, eta)),
                      ("fgd conductor", lambda: tables.fgd(mu, alpha, eta, kappa)),
                      ("gd", lambda: tables.gd(mu, alpha)),
                      ("tir", lambda: tables.tir(mu, alpha, eta * 0.25))]:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        print(f"{label:16s} {n / dt / 1e6:6.2f} M lookups/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
