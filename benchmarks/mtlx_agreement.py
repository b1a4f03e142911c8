"""The exported examples as MaterialX's GLSL renders them (tables for tests/usd_export/test_glsl).

Run::

    .venv/bin/python benchmarks/mtlx_agreement.py

Needs a headless OpenGL 4 context (moderngl's EGL backend; Mesa llvmpipe without a GPU). For each
example's default export (``usd_export.convert``, format mtlx) and the synthetic networks of
test_glsl (layered coats included): the largest difference between
MaterialX 1.39.5's generated GLSL under one directional light (float32) and
``usd_export.network`` (float64) on the test's direction grid; then, per view angle, the albedo
under that light (integrated over light directions from the same GLSL), under a uniform white
environment with FIS (1024 samples and MaterialX's default 16) and with prefilter, and the
largest gap over RGB of each environment path to the direct-light albedo.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.usd_export import glsl_harness as gh
from tests.usd_export import test_glsl as tg
from usd_export import network


def main() -> None:
    t0 = time.perf_counter()
    docs = gh.documents(tg.SYNTHETIC)
    wi, wo = gh.grid()
    theta = gh.THETA
    views = gh.directions(theta, 0.0 * theta)
    print("material              direct: max rel   max abs   (GLSL f32 vs network f64)")
    for name in tg.EXAMPLES + tuple(tg.SYNTHETIC):
        doc = docs[name]
        glsl = gh.Renderer(gh.generate(doc, name, "fis")).direct(wi, wo)
        ref = network.evaluate(gh.network_from_document(doc, name), wi, wo)
        rel = np.abs(glsl - ref) / np.maximum(np.abs(ref), tg.FLOOR)
        print(f"{name:22s} {rel.max():14.2e} {np.abs(glsl - ref).max():9.2e}")
    print("\nalbedo gaps to the direct-light albedo, max over RGB, per view angle (deg)")
    print("material              path        " + " ".join(f"{t:6.0f}" for t in theta) + "    max")
    for name in tg.EXAMPLES + tuple(n for n in tg.SYNTHETIC if "coat" in n):
        doc = docs[name]
        direct = gh.direct_albedo(doc, name)
        net = gh.network_from_document(doc, name)
        rows = {
            "net.albedo": network.albedo(net, np.cos(np.radians(theta))),
            "FIS 1024": gh.Renderer(gh.generate(doc, name, "fis")).environment(views, 1024),
            "FIS 16": gh.Renderer(gh.generate(doc, name, "fis")).environment(views, 16),
            "prefilter": gh.Renderer(gh.generate(doc, name, "prefilter")).environment(views),
        }
        print(f"{name:22s} {'direct':10s}  " + " ".join(f"{v:6.3f}" for v in direct.max(1)))
        for path, val in rows.items():
            gap = np.abs(val - direct).max(axis=1)
            print(f"{'':22s} {path:10s}  " + " ".join(f"{g:6.3f}" for g in gap)
                  + f" {gap.max():6.4f}")
    print(f"\n{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
