"""Regenerate tm_core/models/tmx/data/interface_curves.npz, the class model's tabulated
single-scattering curves of a rough dielectric (``tm_core.models.tmx.curves``).

Usage: ``.venv/bin/python scripts/make_interface_curves.py [--out PATH]``. Evaluates
``curves.node_curves`` at every (alpha, eta) node of ``curves.grid_nodes()`` (on ``mu_grid()``
for eta >= 1, on ``curves.lo_nodes(eta)`` below) and stores them as float32 (their quadrature is
accurate to ~5e-4, float32 rounding adds < 1e-7). Deterministic: the same code gives the same
bytes (fixed zip timestamps). About 12 s of CPU.
"""

from __future__ import annotations

import argparse
import io
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tm_core.models.tmx import curves  # noqa: E402

OUT = ROOT / "tm_core" / "models" / "tmx" / "data" / curves.TABLE_FILE


def build() -> dict[str, np.ndarray]:
    alphas, lo, hi = curves.grid_nodes()
    out = {"lo": np.empty((alphas.size, lo.size, len(curves.CURVES), curves.N_LO), np.float32),
           "hi": np.empty((alphas.size, hi.size, len(curves.CURVES), curves.MU_NODES), np.float32)}
    for i, a in enumerate(alphas):
        for j, e in enumerate(lo):
            out["lo"][i, j] = curves.node_curves(float(a), float(e), curves.lo_nodes(float(e)))
        for j, e in enumerate(hi):
            out["hi"][i, j] = curves.node_curves(float(a), float(e))
        print(f"\ralpha {i + 1}/{alphas.size}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return out


def write(arrays: dict[str, np.ndarray], path: Path) -> None:
    """An .npz with fixed timestamps (byte-identical across runs), written atomically. Stored
    uncompressed: 2.8 MB instead of 2.0, but a new process reads it in ~2 ms instead of ~11
    (deflate's decompression cost more than the quadratures the table saves on one call)."""
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.save(buf, arrays[name], allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED
            zf.writestr(info, buf.getvalue())
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help=f"output file (default {OUT})")
    args = ap.parse_args(argv)
    t0 = time.process_time()
    arrays = build()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write(arrays, args.out)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB) in "
          f"{time.process_time() - t0:.0f} s CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
