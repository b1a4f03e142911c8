"""Regenerate tm_core/kernels/data/microfacet_tables.npz (FGD, GD, TIR and the VNDF upper fraction).

Usage: ``python scripts/make_tables.py [--out PATH]`` (also ``make tables``). Deterministic: the
same inputs give the same bytes (fixed quadrature, fixed zip timestamps). Takes a few minutes on
one core.

Method (see ``scripts/quadrature.py``, ``tm_core.kernels.table_grid`` and ``tables``):

* every entry is a Gauss-Legendre quadrature over microfacet normals with the visibility limit,
  the Fresnel critical angle and the TIR bound as exact breakpoints (``hspace_nodes``);
* GD, the upper fraction, the dielectric eta < 1 table (critical-angle-relative mu axis) and TIR
  evaluate their integrands at every node directly;
* the dielectric eta >= 1 table and the 4-D conductor table, whose Fresnel factor is smooth in
  c = wi.h, first accumulate the quadrature weight of each (mu, alpha) node onto a fine grid in c
  (histogram with linear splitting, ``N_C`` bins), then take one matrix product with
  F(c; eta, kappa) for all (eta, kappa) nodes at once;
* the eta < 1 FGD (as the residual FGD - b(alpha) F(mu) E_ss) and TIR tables use a
  roughness-scaled critical-angle warp of mu (``table_grid.warp_mu``): one quadrature per
  (eta, alpha) node;
* the alpha = 0 (and, for conductors, kappa = 0) slices hold the exact limits;
  ``tm_core.kernels.tables`` replaces them at query time by the exact values anyway;
* storage: uint16 quantisation, differences along the first axis, high/low byte planes, deflate.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scripts.quadrature import hspace_nodes  # noqa: E402
from tm_core.kernels import table_grid as T  # noqa: E402
from tm_core.kernels.fresnel import fresnel_conductor, fresnel_dielectric  # noqa: E402

#: Bins of the c = wi.h histogram (linear splitting; F is piecewise linear between bins).
N_C = 2049
#: Quadrature rule (see ``hspace_nodes``).
QUAD = {"n_phi": 8, "phi_panels": 8, "n_t": 8}
#: Rule for the eta < 1 / TIR tables (more theta pieces per phi, one call per (eta, alpha) node).
QUAD_LO = {"n_phi": 8, "phi_panels": 8, "n_t": 8}


def _histogram(c, w, n_c=N_C):
    """Linear-splitting histogram of weights w (M, Q) at positions c (M, Q) in [0, 1]: (M, n_c)."""
    m = c.shape[0]
    p = np.clip(c, 0.0, 1.0) * (n_c - 1)
    i0 = np.minimum(np.floor(p).astype(np.intp), n_c - 2)
    f = p - i0
    rows = (np.arange(m) * n_c)[:, None]
    out = np.bincount((rows + i0).ravel(), weights=(w * (1.0 - f)).ravel(), minlength=m * n_c)
    out += np.bincount((rows + i0 + 1).ravel(), weights=(w * f).ravel(), minlength=m * n_c)
    return out.reshape(m, n_c)


def make_gd_upper():
    n_mu, n_a = T.TABLE_SHAPES["gd"]
    mu = T.axis_nodes("mu", n_mu)
    alphas = T.axis_nodes("alpha", n_a)
    gd = np.ones((n_mu, n_a))
    up = np.ones((n_mu, n_a))
    for j, a in enumerate(alphas[1:], start=1):
        q = hspace_nodes(mu, a, **QUAD)
        gd[:, j] = np.sum(q["w"] * q["g1o"], axis=-1)
        up[:, j] = np.sum(q["w"], axis=-1)
    return gd, up


def make_fgd_hi():
    n_mu, n_a, n_e = T.TABLE_SHAPES["fgd_hi"]
    mu = T.axis_nodes("mu", n_mu)
    alphas = T.axis_nodes("alpha", n_a)
    etas = T.axis_nodes("eta_hi", n_e)
    c_grid = np.linspace(0.0, 1.0, N_C)
    f = fresnel_dielectric(c_grid[:, None], etas[None, :])  # (N_C, n_e)
    out = np.empty((n_mu, n_a, n_e))
    out[:, 0, :] = fresnel_dielectric(mu[:, None], etas[None, :])
    for j, a in enumerate(alphas[1:], start=1):
        q = hspace_nodes(mu, a, **QUAD)
        out[:, j, :] = _histogram(q["c"], q["w"] * q["g1o"]) @ f
    return out


def make_fgd_lo_tir():
    """eta < 1: FGD residual FGD - b(alpha) F(mu) E_ss and TIR on the critical-angle warp."""
    n_x, n_a, n_c = T.TABLE_SHAPES["fgd_lo"]
    assert T.TABLE_SHAPES["tir"] == (n_x, n_a, n_c)
    z = T.axis_nodes("warp", n_x)
    alphas = T.axis_nodes("alpha", n_a)
    etas = T.axis_nodes("eta_lo", n_c)
    out = np.zeros((n_x, n_a, n_c))
    tir = np.zeros((n_x, n_a, n_c))
    for k, eta in enumerate(etas):
        mu_c = float(np.sqrt(max(1.0 - eta * eta, 0.0)))
        if mu_c == 0.0:  # eta = 1: nothing reflects, nothing is trapped
            continue
        for j, a in enumerate(alphas):
            mu = T.unwarp_mu(z, mu_c, T.lobe_width(a, eta))
            if j == 0:  # exact smooth limits: FGD = F(mu) (residual 0), TIR = the step
                tir[:, 0, k] = np.where(mu < mu_c, 1.0, np.where(mu > mu_c, 0.0, 0.5))
                continue
            q = hspace_nodes(mu, a, c_crit=mu_c, mu_c=mu_c, **QUAD_LO)
            e = q["w"] * q["g1o"]
            gd = np.sum(e, axis=-1)
            fgd = np.sum(e * fresnel_dielectric(q["c"], eta), axis=-1)
            out[:, j, k] = fgd - T.cv_weight(a) * fresnel_dielectric(mu, eta) * gd  # residual
            tir[:, j, k] = np.sum(e * (q["woz"] < mu_c), axis=-1) / gd
    return out, tir


def make_fgd_cond():
    n_mu, n_a, n_e, n_k = T.TABLE_SHAPES["fgd_cond"]
    mu = T.axis_nodes("mu", n_mu)
    alphas = T.axis_nodes("alpha", n_a)
    etas = T.axis_nodes("eta_cond", n_e)
    kappas = T.axis_nodes("kappa", n_k)
    c_grid = np.linspace(0.0, 1.0, N_C)
    f = fresnel_conductor(c_grid[:, None, None], etas[None, :, None], kappas[None, None, :])
    f = f.reshape(N_C, n_e * n_k)
    out = np.empty((n_mu, n_a, n_e, n_k))
    out[:, 0] = fresnel_conductor(mu[:, None, None], etas[None, :, None], kappas[None, None, :])
    for j, a in enumerate(alphas[1:], start=1):
        q = hspace_nodes(mu, a, **QUAD)
        out[:, j] = (_histogram(q["c"], q["w"] * q["g1o"]) @ f).reshape(n_mu, n_e, n_k)
    return out


def encode(a, lo=0.0, hi=1.0):
    """Check the range and encode (``table_grid.encode``: uint16, delta, byte planes)."""
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite table entry")
    amin, amax = float(a.min()), float(a.max())
    if amin < lo - 1e-6 or amax > hi + 1e-6:
        raise ValueError(f"table entry outside [{lo}, {hi}]: [{amin}, {amax}]")
    return T.encode(a, lo, hi)


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like np.savez_compressed, but with fixed zip timestamps so the bytes are reproducible."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asarray(arrays[name]), allow_pickle=False)
    tmp.replace(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_out = ROOT / "tm_core" / "kernels" / "data" / T.TABLE_FILE
    ap.add_argument("--out", type=Path, default=default_out)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    data = {}
    ranges = dict.fromkeys(T.TABLE_SHAPES, (0.0, 1.0))
    ranges["fgd_lo"] = (-1.0, 1.0)  # a residual
    gd, up = make_gd_upper()
    data["gd"], data["upper"] = encode(gd), encode(up)
    print(f"gd, upper   {time.perf_counter() - t0:7.1f} s", file=sys.stderr)
    data["fgd_hi"] = encode(make_fgd_hi())
    print(f"fgd_hi      {time.perf_counter() - t0:7.1f} s", file=sys.stderr)
    lo, tir = make_fgd_lo_tir()
    data["fgd_lo"], data["tir"] = encode(lo, *ranges["fgd_lo"]), encode(tir)
    print(f"fgd_lo, tir {time.perf_counter() - t0:7.1f} s", file=sys.stderr)
    data["fgd_cond"] = encode(make_fgd_cond())
    print(f"fgd_cond    {time.perf_counter() - t0:7.1f} s", file=sys.stderr)
    for name, shape in T.TABLE_SHAPES.items():
        assert data[name].shape == (2, *shape), (name, data[name].shape, shape)
    meta = {"version": T.FORMAT_VERSION, "shapes": {k: list(v) for k, v in T.TABLE_SHAPES.items()},
            "quant": T.QUANT, "n_c": N_C, "range": ranges, "quadrature": QUAD,
            "quadrature_lo": QUAD_LO, "domain": {k: list(v) for k, v in T.DOMAIN.items()}}
    data["meta"] = np.array(json.dumps(meta, sort_keys=True))
    write_npz(args.out, data)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB) in "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
