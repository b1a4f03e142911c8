"""The exported material against its model: export errors, and the fit's continuity.

The figures of docs/export.md, section 11, and of the fit's continuity along a textured stack's
fields (docs/export.md section 11, docs/bake.md section 6):

    .venv/bin/python scripts/export_fidelity.py table
    .venv/bin/python scripts/export_fidelity.py continuity \
        examples/textured/dusty_gold_textured.json
    .venv/bin/python scripts/export_fidelity.py mc
    .venv/bin/python scripts/export_fidelity.py bare
    .venv/bin/python scripts/export_fidelity.py g2
    .venv/bin/python scripts/export_fidelity.py retro [STACK]

``table``: every stack of examples/*.json and examples/validation/*.json through
``usd_export.fit_stack`` (tmx, default options); per stack the largest |exported albedo - model
albedo| over RGB at 0-89, 0-80 and 0-60 deg and the BRDF relative L1 / L2; then the means over
the stacks (about 3 s of CPU).

``continuity``: along each varying field of a textured stack (the others at the middle of
their ranges), ``--points`` stacks evenly spaced over the field's range, each fitted in the
topology and groups of the stack at the middle of all ranges (as the bake fits them); prints
the largest second difference of the exported albedo (0-85 deg, any channel) and of the
model's, and where the exported one exceeds ``--flag``. A jump in the fit shows as a second
difference far above the model's (about 10 s of CPU per field at 65 points).

``mc``: the exported material against the Monte Carlo reference, on the accuracy study's stacks
(the 13 of examples/validation/ and 44 random ones, ``service.validation.study``) at its angles
(0, 30, 60, 75, 85 deg), from its cache of 70 000-walk runs (``out/tmx/mc_cache.json``; fill it
first with ``.venv/bin/python scripts/accuracy_study.py --mc-only --workers 2``, about 3 min):
per stack the largest |exported albedo - mc| and |tmx - mc| over angles and channels and the
largest standard error; then mean and max over the suite, the random stacks and all (about
5 s of CPU).

``bare``: bare conductors, the six metal presets gold, aluminium, silver, copper, chromium and
titanium at roughness 0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.7 and 1: the largest |exported -
model| albedo at 0-89 deg with the default export (one lobe and its view scale), the tree
without view scales (two lobes, ``usd_export.pair``) and one lobe alone (``max_lobes=1``, no
view scale), then the median, the worst and how many miss 0.005 (about 15 s of CPU).

``g2``: how much of the BRDF error no export in MaterialX's microfacet nodes can remove. The
model's lobes (and its exact top lobe) mask with uncorrelated Smith G2 = G1(wi) G1(wo), as its
single-scattering interfaces and ``tm_core.mc`` do; every microfacet node of MaterialX
(``generalized_schlick_bsdf``, ``dielectric_bsdf``, ``conductor_bsdf``) masks with the
height-correlated 1 / (1 + Lambda(wi) + Lambda(wo)). Per stack, the BRDF rel. L1 (the fit
report's grid and norm, ``pipeline.brdf_grid``) between the model and the same lobes with the
height-correlated G2, each lobe rescaled at every incident angle to its own model energy: an
export with exactly the model's energies, roughnesses and centres scores this; next to it the
default export's L1 (about 3 s of CPU).

``retro``: what could stand for a stack's retro-centred model lobes (default backscatter_gold)
in a file without ``retroreflective``: the BRDF rel. L1 (as ``g2``) of the model with those
lobes replaced by one node of each kind as MaterialX renders it, rescaled at every incident
angle to their energy (everything else the model's): forward and retroreflective
``generalized_schlick_bsdf`` at two roughnesses, ``oren_nayar_diffuse_bsdf`` at sigma 0-4.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

import tm_core
import usd_export
from service.operations.bake import textured_stack
from service.schema import parse_spec, parse_stack
from usd_export import network, pipeline
from usd_export.bake import solve

ROOT = Path(__file__).resolve().parents[1]


def _stack_files() -> list[Path]:
    """The 18 stacks: examples/*.json, then examples/validation/*.json."""
    return (sorted((ROOT / "examples").glob("*.json"))
            + sorted((ROOT / "examples" / "validation").glob("*.json")))


def table() -> None:
    files = _stack_files()
    print(f"{'stack':32s} {'0-89':>7s} {'0-80':>7s} {'0-60':>7s} {'L1':>7s} {'L2':>7s}")
    rows = []
    for path in files:
        fit = usd_export.fit_stack(parse_stack(path.read_bytes()))
        diff = np.abs(fit.albedo_export - fit.albedo_model).max(-1)
        th = fit.theta_deg
        rows.append((diff.max(), diff[th <= 80].max(), diff[th <= 60].max(),
                     fit.errors.brdf_rel_l1, fit.errors.brdf_rel_l2))
        print(f"{path.stem:32s} " + " ".join(f"{v:7.4f}" for v in rows[-1]))
    mean = np.mean(rows, axis=0)
    print(f"{'mean of ' + str(len(rows)) + ' stacks':32s} " + " ".join(f"{v:7.4f}" for v in mean))


def g2_floor(stack: tm_core.Stack) -> float:
    """BRDF rel. L1 between the model's lobes and the same lobes masked with the height-correlated
    Smith G2 (each rescaled to its own energy at every incident angle); see ``g2`` above."""
    from tm_core import bsdf
    from tm_core.kernels.ggx import smith_lambda

    wi, wo, weight = pipeline.brdf_grid()
    lobes = tm_core.lobes(stack, wi[..., 2], model="tmx")
    w = weight[..., None]
    ref = bsdf.evaluate(lobes, wi, wo) * wo[..., 2:3]                   # (I, N, C)
    alt = np.zeros_like(ref)
    for j in range(lobes.energy.shape[-2]):
        keep = np.zeros(lobes.energy.shape[-2], dtype=bool)
        keep[j] = True
        one = dataclasses.replace(lobes, energy=np.where(keep[:, None], lobes.energy, 0.0))
        f = bsdf.evaluate(one, wi, wo) * wo[..., 2:3]
        # mirror and retro lobes' incident proxies have the cosine of wi: Lambda(wi) is theirs
        a = lobes.alpha[..., j] if j or lobes.top is None else np.asarray(lobes.top.alpha)
        li, lo = smith_lambda(wi[..., 2], a), smith_lambda(wo[..., 2], a)
        with np.errstate(invalid="ignore"):  # inf / inf at grazing, where f is 0
            ratio = np.nan_to_num((1.0 + li) * (1.0 + lo) / (1.0 + li + lo), nan=0.0)
        g = f * ratio[..., None]
        e_f, e_g = (np.sum(w * x, axis=1, keepdims=True) for x in (f, g))
        alt += g * np.divide(e_f, e_g, out=np.zeros_like(e_f), where=e_g > 0)
    return float(np.sum(w * np.abs(alt - ref)) / np.sum(w * np.abs(ref)))


def retro(name: str) -> None:
    from tm_core import bsdf

    path = ROOT / "examples" / "validation" / f"{name}.json"
    if not path.exists():
        path = ROOT / "examples" / f"{name}.json"
    if not path.exists():
        raise SystemExit(f"retro: no stack {name!r} in examples/ or examples/validation/")
    stack = parse_stack(path.read_bytes())
    wi, wo, weight = pipeline.brdf_grid()
    w = weight[..., None]
    lobes = tm_core.lobes(stack, wi[..., 2], model="tmx")
    back = np.asarray(lobes.retro, dtype=bool)
    if not back.any():
        print(f"{name}: no retro-centred lobe")
        return
    ref = bsdf.evaluate(lobes, wi, wo) * wo[..., 2:3]
    one = dataclasses.replace(lobes, energy=np.where(back[:, None], lobes.energy, 0.0))
    r = bsdf.evaluate(one, wi, wo) * wo[..., 2:3]
    e_r = np.sum(w * r, axis=1, keepdims=True)
    print(f"{name}: retro lobes {np.flatnonzero(back).tolist()}, alpha "
          f"{np.round(np.asarray(lobes.alpha)[0, 0, back], 3).tolist()} at 0 deg")
    nodes = [(f"forward GGX alpha {a}", network.GSLobe((1.0,) * 3, (1.0,) * 3, 5.0, a))
             for a in (0.7, 0.85)]
    nodes += [(f"retroreflective GGX alpha {a} (1.39.5)",
               network.GSLobe((1.0,) * 3, (1.0,) * 3, 5.0, a, True)) for a in (0.7, 0.85)]
    nodes += [(f"Oren-Nayar sigma {x:g}", network.OrenNayarBsdf((1.0,) * 3, x))
              for x in (0.0, 0.5, 1.0, 2.0, 4.0)]
    for label, leaf in nodes:
        g = network.evaluate(network.Network(leaf), wi, wo)
        e_g = np.sum(w * g, axis=1, keepdims=True)
        alt = ref - r + g * np.divide(e_r, e_g, out=np.zeros_like(e_r), where=e_g > 0)
        print(f"  {label:40s} {float(np.sum(w * np.abs(alt - ref)) / np.sum(w * ref)):.3f}")


def g2() -> None:
    files = _stack_files()
    print(f"{'stack':32s} {'G2 floor':>9s} {'export L1':>10s}")
    rows = []
    for path in files:
        stack = parse_stack(path.read_bytes())
        rows.append((g2_floor(stack), usd_export.fit_stack(stack).errors.brdf_rel_l1))
        print(f"{path.stem:32s} {rows[-1][0]:9.4f} {rows[-1][1]:10.4f}")
    mean = np.mean(rows, axis=0)
    print(f"{'mean of ' + str(len(rows)) + ' stacks':32s} {mean[0]:9.4f} {mean[1]:10.4f}")


def against_mc() -> int:
    from service.validation.reference import McCache
    from service.validation.study import StudyConfig, study_stacks

    config = StudyConfig()
    cache = McCache(config.albedo_cache)
    mu = np.cos(np.radians(config.thetas_deg))
    rows: dict[str, list[tuple[float, float]]] = {"suite": [], "random": []}
    print(f"{'stack':32s} {'export':>7s} {'tmx':>7s} {'stderr':>7s}")
    for s in study_stacks(config):
        ref = cache.get(config.albedo_key(s))
        if ref is None:
            continue
        mc_v, mc_e = np.array(ref["value"]), np.array(ref["stderr"])
        fit = usd_export.fit_stack(s.stack, brdf_errors=False)
        exported = network.albedo(fit.network, mu)[..., :mc_v.shape[-1]]
        model = np.asarray(tm_core.albedo(s.stack, mu), dtype=float)
        row = (float(np.abs(exported - mc_v).max()), float(np.abs(model - mc_v).max()))
        rows[s.source].append(row)
        print(f"{s.name:32s} {row[0]:7.4f} {row[1]:7.4f} {float(mc_e.max()):7.4f}")
    if not rows["suite"] and not rows["random"]:
        print(f"no Monte Carlo references in {config.albedo_cache}: run "
              "`.venv/bin/python scripts/accuracy_study.py --mc-only --workers 2` first")
        return 1
    for label, part in (("suite", rows["suite"]), ("random", rows["random"]),
                        ("all", rows["suite"] + rows["random"])):
        if part:
            a = np.array(part)
            print(f"{label + ' (' + str(len(part)) + ' stacks), mean / max':32s} "
                  f"{a[:, 0].mean():7.4f} {a[:, 1].mean():7.4f}   max {a[:, 0].max():.4f} "
                  f"{a[:, 1].max():.4f}")
    return 0


BARE_METALS = ("gold", "aluminium", "silver", "copper", "chromium", "titanium")
BARE_ALPHAS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0)


def bare() -> None:
    from tm_core.presets import preset

    print(f"{'metal':10s} {'alpha':>5s} {'default':>7s} {'pair':>7s} {'one':>7s}")
    rows = []
    for metal in BARE_METALS:
        for alpha in BARE_ALPHAS:
            stack = tm_core.Stack((tm_core.Conductor(*preset(metal), alpha),))
            rows.append(tuple(usd_export.fit_stack(stack, brdf_errors=False, **kw).errors.albedo_max
                              for kw in ({}, {"view_scale": False},
                                         {"max_lobes": 1, "view_scale": False})))
            print(f"{metal:10s} {alpha:5.2f} " + " ".join(f"{v:7.4f}" for v in rows[-1]))
    a = np.array(rows)
    for label, col in (("default (one lobe and its view scale)", a[:, 0]),
                       ("the tree's pair (view_scale=False)", a[:, 1]),
                       ("one lobe alone (max_lobes=1, view_scale=False)", a[:, 2])):
        print(f"{label}: median {np.median(col):.4f}, worst {col.max():.4f}, over 0.005 "
              f"{int((col > 0.005).sum())} of {col.size}")


def _second(x: np.ndarray) -> np.ndarray:
    """Largest |second difference| over everything but the first axis, (n - 2,)."""
    d2 = np.abs(x[2:] - 2.0 * x[1:-1] + x[:-2])
    return d2.reshape(d2.shape[0], -1).max(-1)


def continuity(file: Path, points: int, flag: float) -> None:
    textured = textured_stack(parse_spec(file.read_bytes()), file.parent, "tmx")
    params = tuple(m.parameter for m in textured.maps)
    lo = [float(m.values.min()) for m in textured.maps]
    hi = [float(m.values.max()) for m in textured.maps]
    mid = tuple(0.5 * (a + b) for a, b in zip(lo, hi, strict=True))
    ref = usd_export.fit_stack(solve.stack_at(textured.stack, params, mid), brdf_errors=False)
    mu = np.cos(np.radians(solve.CHECK_THETA_DEG))
    for k, param in enumerate(params):
        xs = np.linspace(lo[k], hi[k], points)
        stacks = [solve.stack_at(textured.stack, params, mid[:k] + (float(x),) + mid[k + 1:])
                  for x in xs]
        exported = np.array([network.albedo(usd_export.fit_stack(
            s, topology=ref.topology, groups=ref.groups, brdf_errors=False).network, mu)
            for s in stacks])
        model = np.array([tm_core.albedo(s, mu, model="tmx") for s in stacks])
        d2, m2 = _second(exported), _second(model)
        where = ", ".join(f"{xs[i + 1]:.4g}: {d2[i]:.4f}" for i in np.nonzero(d2 > flag)[0])
        print(f"{param.path} over [{lo[k]:.4g}, {hi[k]:.4g}], {points} stacks: largest second "
              f"difference of the exported albedo {d2.max():.4f} at {xs[int(d2.argmax()) + 1]:.4g}"
              f" (median {np.median(d2):.5f}), the model's {m2.max():.4f}; over {flag}: "
              f"{where or 'none'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("table", help="the 18 stacks' export errors and their means")
    c = sub.add_parser("continuity", help="second differences along a textured stack's fields")
    c.add_argument("file", type=Path, help="a textured stack (JSON with texture references)")
    c.add_argument("--points", type=int, default=65, help="stacks per field (default 65)")
    c.add_argument("--flag", type=float, default=0.002,
                   help="list the points whose second difference exceeds this (default 0.002)")
    sub.add_parser("mc", help="the export against the accuracy study's Monte Carlo references")
    sub.add_parser("bare", help="bare conductors: the two-lobe export against one lobe")
    sub.add_parser("g2", help="the BRDF error MaterialX's height-correlated masking alone makes")
    r = sub.add_parser("retro", help="what could stand for retro lobes without retroreflective")
    r.add_argument("stack", nargs="?", default="backscatter_gold",
                   help="a stack of examples/ or examples/validation/ (default backscatter_gold)")
    args = ap.parse_args()
    if args.command == "table":
        table()
    elif args.command == "mc":
        return against_mc()
    elif args.command == "bare":
        bare()
    elif args.command == "g2":
        g2()
    elif args.command == "retro":
        retro(args.stack)
    else:
        continuity(args.file, args.points, args.flag)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
