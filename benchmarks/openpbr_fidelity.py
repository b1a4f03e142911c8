"""Fidelity of the OpenPBR target, measured like the lobe network's, side by side in one run.

For each example and validation-suite stack (``examples/*.json``, ``examples/validation``):

* against the model (tmx): the exported albedo's largest error at 0-89 deg (every channel) and
  the BRDF's relative L1 / L2 error at theta_i 0-80 deg (``usd_export.pipeline``'s grid), for
  the OpenPBR surface and for the lobe network (``usd_export.fit_stack``, default options);
* against the Monte Carlo reference (``tm_core.mc``, ``--samples`` walks per angle, seed 0):
  the largest albedo difference at 0, 30, 60 and 80 deg for both, with the reference's largest
  standard error;
* the CPU time of each OpenPBR fit (``time.process_time``);
* with ``--glsl``, for the examples: MaterialX 1.39.5's GLSL of each exported surface, compiled
  headless (``tests/usd_export/glsl_harness.py``), its albedo under a uniform white environment
  (FIS with 1024 and 16 samples, and prefilter) against the direct-light albedo
  (``usd_export.openpbr.surface.albedo``), max over 0-85 deg and RGB (the lobe target's aim:
  0.005).

The issue's targets for the lobe network (albedo within 0.005 of the model, BRDF rel. L1 <=
0.05, within 0.006 of mc) are printed beside the figures; the OpenPBR target has none of its
own: its errors are reported as measured.

Run: ``.venv/bin/python benchmarks/openpbr_fidelity.py [--samples 20000] [--json out.json]``,
``... --glsl``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

import tm_core
import usd_export
from service.schema import parse_stack
from tm_core import mc
from usd_export.openpbr import fit_openpbr, surface

ROOT = Path(__file__).resolve().parents[1]
MC_THETA_DEG = np.array([0.0, 30.0, 60.0, 80.0])
TARGET_ALBEDO, TARGET_L1, TARGET_MC = 0.005, 0.05, 0.006


def stacks() -> list[tuple[str, tm_core.Stack]]:
    paths = sorted(ROOT.glob("examples/*.json")) + sorted(ROOT.glob("examples/validation/*.json"))
    return [(p.stem, parse_stack(json.loads(p.read_text()))) for p in paths]


def measure(name: str, stack: tm_core.Stack, samples: int) -> dict[str, float | str]:
    t0 = time.process_time()
    op = fit_openpbr(stack)
    cpu = time.process_time() - t0
    lobes = usd_export.fit_stack(stack)
    mu = np.cos(np.radians(MC_THETA_DEG))
    ref = mc.albedo(stack, mu, n_samples=samples, seed=0)
    mean = np.asarray(ref.value, dtype=float)
    err = float(np.max(ref.stderr))
    c = mean.shape[-1]
    op_mc = surface.albedo(op.surface, mu)[..., :c]
    idx = [int(np.argmin(np.abs(lobes.theta_deg - t))) for t in MC_THETA_DEG]
    lobes_mc = lobes.albedo_export[idx]
    return {
        "stack": name,
        "openpbr_albedo_max": op.errors.albedo_max,
        "openpbr_at_deg": op.errors.albedo_max_theta_deg,
        "openpbr_l1": op.errors.brdf_rel_l1,
        "openpbr_l2": op.errors.brdf_rel_l2,
        "lobes_albedo_max": lobes.errors.albedo_max,
        "lobes_l1": lobes.errors.brdf_rel_l1,
        "openpbr_vs_mc": float(np.abs(op_mc - mean).max()),
        "lobes_vs_mc": float(np.abs(lobes_mc - mean).max()),
        "mc_stderr": err,
        "openpbr_cpu_s": cpu,
    }


def environment_gaps() -> None:
    """The --glsl table (module docstring)."""
    sys.path.insert(0, str(ROOT))                    # the harness lives in the test tree
    from tests.usd_export import glsl_harness as gh
    from tests.usd_export.openpbr_glsl import glsl_shader
    from usd_export.openpbr import preview
    from usd_export.openpbr.files import OpenPBRMaterial, to_mtlx_bytes

    fitted = [(n, fit_openpbr(s).surface) for n, s in stacks() if n in gh.EXAMPLES]
    mats = [OpenPBRMaterial(n, s, {}, preview(s)) for n, s in fitted]
    text = to_mtlx_bytes(mats).decode()
    views = gh.directions(gh.THETA, 0.0 * gh.THETA)
    print("example | FIS 1024 | FIS 16 | prefilter   (max |environment - direct| albedo)")
    for m in mats:
        direct = surface.albedo(m.surface, np.cos(np.radians(gh.THETA)))
        fis = gh.Renderer(glsl_shader(text, m.name, "fis"))
        pre = gh.Renderer(glsl_shader(text, m.name, "prefilter"))
        gaps = [np.abs(env - direct).max() for env in
                (fis.environment(views, 1024), fis.environment(views, 16), pre.environment(views))]
        print(f"{m.name} | " + " | ".join(f"{g:.4f}" for g in gaps))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20_000, help="mc walks per angle")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    ap.add_argument("--only", nargs="*", default=None, help="stack names to measure")
    ap.add_argument("--glsl", action="store_true",
                    help="only the environment-light table of the examples (needs EGL)")
    args = ap.parse_args()
    if args.glsl:
        environment_gaps()
        return
    rows = [measure(n, s, args.samples) for n, s in stacks()
            if args.only is None or n in args.only]
    cols = ["stack", "openpbr_albedo_max", "openpbr_at_deg", "lobes_albedo_max", "openpbr_l1",
            "lobes_l1", "openpbr_vs_mc", "lobes_vs_mc", "mc_stderr", "openpbr_cpu_s"]
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(f"{r[k]:.4f}" if isinstance(r[k], float) else str(r[k]) for k in cols))
    for key, target in (("albedo_max", TARGET_ALBEDO), ("l1", TARGET_L1), ("vs_mc", TARGET_MC)):
        o = [float(r[f"openpbr_{key}"]) for r in rows]
        lb = [float(r[f"lobes_{key}"]) for r in rows]
        ratio = np.mean(o) / np.mean(lb)
        print(f"{key}: openpbr mean {np.mean(o):.4f} max {np.max(o):.4f}; lobes mean "
              f"{np.mean(lb):.4f} max {np.max(lb):.4f}; ratio of means {ratio:.1f}"
              f" (the lobe network's target {target}; openpbr has none)")
    cpu = [float(r["openpbr_cpu_s"]) for r in rows]
    print(f"openpbr fit CPU: median {np.median(cpu):.2f} s, max {np.max(cpu):.2f} s "
          f"(load average {os.getloadavg()[0]:.1f})")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
