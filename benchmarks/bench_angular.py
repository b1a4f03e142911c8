"""Accuracy and cost of the angular solution ``tm_core.models.angular`` (docs/angular.md).

Run::

    .venv/bin/python benchmarks/bench_angular.py accuracy [--orders M] [--n-mu N]
        [--samples S] [--cache PATH] [--stacks a,b,...] [--recheck N] [--verbose]
    .venv/bin/python benchmarks/bench_angular.py cost [--orders M] [--n-mu N]
    .venv/bin/python benchmarks/bench_angular.py lobes
    .venv/bin/python benchmarks/bench_angular.py masking

``accuracy``: for each stack of ``examples/validation/`` (read with ``service.schema``), f against
``tm_core.mc.brdf`` (``S`` walks per direction pair, seed 1) at theta_i = 0, 30, 60, 80 degrees,
in-plane (theta_o = -80 ... 80, negative on the mirror side) and off-plane (phi_o = 90 degrees,
theta_o = 15 ... 80); the albedo against ``tm_core.mc.albedo`` (``S`` walks, seed 2) at the same
incident angles; and the reciprocity error sum |f(i, o) - f(o, i)| / sum f over all the pairs of
those directions. A pair passes when |f - mc| <= 3 stderr + 0.02 mc in every channel. The Monte
Carlo values are cached in ``PATH`` (JSON keyed by stack, samples and seed), computed when
missing. ``--recheck N``: every failing pair is estimated again, independently (``N`` walks,
seed 7; mc's standard errors of 1e4 walks are themselves noisy where rare paths dominate) and
judged against that estimate too.

``cost``: set-up time of a new stack (the solution's cache cleared) and the evaluation time per
direction on 1e5 random direction pairs, process CPU time, per stack with its component count
K, and the estimate ``angular.setup_seconds``; then the same for 1, 2 and 4 repetitions
of a rough coat (alpha 0.2, index 1.5 and 1.3 in
turn) over an absorbing medium, over a rough conductor (K = 3, 5, 9: the growth in layers).

``lobes``: tm6, tmx and tmx with its lobes fitted to the angular solution (``Features(fit=True)``)
against the angular solution in-plane and off-plane (:func:`lobes`).

``masking``: tmx's lobes against the angular solution as ``lobes`` measures them, and the same
lobes masked with the height-correlated Smith G2 (MaterialX's; every lobe but the exact top
lobe, each rescaled to its own energy at the incident angle): whether the model's lobes would
lose anything by masking the way the exporter's target renders (:func:`masking`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from service.schema import parse_stack  # noqa: E402  (after the root is on sys.path)
from tm_core import mc  # noqa: E402
from tm_core.models import angular  # noqa: E402
from tm_core.stack import Conductor, Dielectric, Medium, Stack  # noqa: E402

THETA_I = (0.0, 30.0, 60.0, 80.0)
IN_PLANE = (-80.0, -60.0, -45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0, 60.0, 80.0)
OFF_PLANE = (15.0, 30.0, 45.0, 60.0, 80.0)


def stacks(names: list[str] | None = None) -> dict[str, Stack]:
    """The validation stacks by name (all of them, or ``names``)."""
    out = {}
    for path in sorted((ROOT / "examples" / "validation").glob("*.json")):
        if names is None or path.stem in names:
            out[path.stem] = parse_stack(json.loads(path.read_text()))
    return out


def _dir(theta_deg: float, phi_deg: float) -> list[float]:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return [float(np.sin(t) * np.cos(p)), float(np.sin(t) * np.sin(p)), float(np.cos(t))]


def directions() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(wi, wo) (P, 3) of the accuracy pairs and a label per pair."""
    wi, wo, labels = [], [], []
    for ti in THETA_I:
        for to in IN_PLANE:
            wi.append(_dir(ti, 0.0))
            wo.append(_dir(abs(to), 180.0 if to < 0 else 0.0))
            labels.append(f"{ti:g}/{to:g}")
        for to in OFF_PLANE:
            wi.append(_dir(ti, 0.0))
            wo.append(_dir(to, 90.0))
            labels.append(f"{ti:g}/{to:g}@90")
    return np.array(wi), np.array(wo), labels


def references(name: str, stack: Stack, samples: int, cache: Path) -> dict:
    """mc BRDF and albedo of ``stack`` at the accuracy directions (cached in ``cache``)."""
    data = json.loads(cache.read_text()) if cache.exists() else {}
    key = f"{name}:{samples}"
    if key not in data:
        wi, wo, _ = directions()
        t0 = time.perf_counter()
        e = mc.brdf(stack, wi, wo, n_samples=samples, seed=1)
        a = mc.albedo(stack, np.cos(np.radians(THETA_I)), n_samples=samples, seed=2)
        data = json.loads(cache.read_text()) if cache.exists() else {}
        data[key] = {"f": e.value.tolist(), "f_err": e.stderr.tolist(),
                     "albedo": a.value.tolist(), "albedo_err": a.stderr.tolist(),
                     "seconds": time.perf_counter() - t0}
        cache.write_text(json.dumps(data))
    return data[key]


def recheck(name: str, stack: Stack, label: str, wi: np.ndarray, wo: np.ndarray,
            samples: int, cache: Path) -> tuple[np.ndarray, np.ndarray]:
    """An independent mc estimate (``samples`` walks, seed 7) of one pair (cached)."""
    data = json.loads(cache.read_text()) if cache.exists() else {}
    key = f"{name}:recheck:{samples}:{label}"
    if key not in data:
        e = mc.brdf(stack, wi, wo, n_samples=samples, seed=7)
        data = json.loads(cache.read_text()) if cache.exists() else {}
        data[key] = {"f": e.value.tolist(), "f_err": e.stderr.tolist()}
        cache.write_text(json.dumps(data))
    return np.array(data[key]["f"]), np.array(data[key]["f_err"])


def reciprocity(bsdf: angular.AngularBSDF) -> float:
    """sum |f(i, o) - f(o, i)| / sum f over the accuracy directions, both ways round."""
    wi, wo, _ = directions()
    f1, f2 = bsdf.f(wi, wo), bsdf.f(wo, wi)
    return float(np.abs(f1 - f2).sum() / max(0.5 * (f1 + f2).sum(), 1e-300))


def accuracy(args: argparse.Namespace) -> None:
    cache = Path(args.cache)
    names = args.stacks.split(",") if args.stacks else None
    print(f"orders {args.orders}, n_mu {args.n_mu}, mc samples {args.samples}")
    print(f"{'stack':30s} {'pass':>7s} {'worst':>7s} {'at':>10s} {'rel L1':>7s} "
          f"{'albedo':>8s} {'alb z':>6s} {'recip':>7s} {'setup s':>7s}")
    for name, stack in stacks(names).items():
        ref = references(name, stack, args.samples, cache)
        angular.clear_cache()
        t0 = time.process_time()
        bsdf = angular.solve(stack, orders=args.orders, n_mu=args.n_mu)
        setup = time.process_time() - t0
        wi, wo, labels = directions()
        f = bsdf.f(wi, wo)
        v, err = np.array(ref["f"]), np.array(ref["f_err"])
        excess = np.abs(f - v) - (3.0 * err + 0.02 * v)
        ok = np.all(excess <= 0.0, axis=-1)
        scale = np.where(v > 0, v, 1.0)
        worst = int(np.argmax(np.max(excess / scale, axis=-1)))
        rel = float(np.abs(f - v).sum() / max(v.sum(), 1e-300))
        alb = bsdf.albedo(np.cos(np.radians(THETA_I)))
        av, ae = np.array(ref["albedo"]), np.array(ref["albedo_err"])
        dz = float(np.max(np.abs(alb - av) / np.maximum(ae, 1e-12)))
        print(f"{name:30s} {int(ok.sum()):3d}/{ok.size:3d} "
              f"{float(np.max(np.abs(f[worst] - v[worst]) / scale[worst])):7.3f} "
              f"{labels[worst]:>10s} {rel:7.4f} {float(np.max(np.abs(alb - av))):8.5f} "
              f"{dz:6.2f} {reciprocity(bsdf):7.4f} {setup:7.2f}")
        if args.verbose or args.recheck:
            for k in np.flatnonzero(~ok):
                line = (f"    {labels[k]:>10s} f {np.round(f[k], 4)} mc {np.round(v[k], 4)} "
                        f"+- {np.round(err[k], 4)}")
                if args.recheck:
                    r, re = recheck(name, stack, labels[k], wi[k], wo[k], args.recheck, cache)
                    good = bool(np.all(np.abs(f[k] - r) <= 3.0 * re + 0.02 * r))
                    line += (f"; {args.recheck} walks, seed 7: {np.round(r, 4)} "
                             f"+- {np.round(re, 4)} {'pass' if good else 'FAIL'}")
                print(line)


def _time(label: str, stack: Stack, args: argparse.Namespace, wi: np.ndarray,
          wo: np.ndarray) -> None:
    """Print the set-up time of a new solution of ``stack`` and its evaluation time per pair."""
    angular.clear_cache()
    t0 = time.process_time()
    bsdf = angular.solve(stack, orders=args.orders, n_mu=args.n_mu)
    t1 = time.process_time()
    bsdf.f(wi, wo)
    t2 = time.process_time()
    k = sum(1 for c in stack.components() if not c.is_null)
    est = angular.setup_seconds(stack, orders=args.orders, n_mu=args.n_mu)
    print(f"{label:30s} {k:3d} {t1 - t0:8.3f} {est:8.3f} {1e6 * (t2 - t1) / len(wi):12.2f}")


def cost(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(100_000, 3))
    b = rng.normal(size=(100_000, 3))
    a[:, 2] = np.abs(a[:, 2])
    b[:, 2] = np.abs(b[:, 2])
    print(f"orders {args.orders}, n_mu {args.n_mu}; process CPU seconds")
    print(f"{'stack':30s} {'K':>3s} {'setup s':>8s} {'estimate':>8s} {'eval us/dir':>12s}")
    for name, stack in stacks().items():
        _time(name, stack, args, a, b)
    for pairs in (1, 2, 4):
        layers: list = []
        for j in range(pairs):  # alternate indices: an index-matched coat would be no coat
            layers += [Dielectric(1.5 if j % 2 == 0 else 1.3, 0.2),
                       Medium(0.3, 0.5, (0.05, 0.1, 0.2), 0.5)]
        stack = Stack((*layers, Conductor((0.2, 0.9, 1.1), (3.0, 2.4, 2.2), 0.2)))
        _time(f"{pairs} x (rough coat + medium)", stack, args, a, b)


#: The rough suite stacks of the lobe study (``service.validation.study.lobe_stacks``).
LOBE_STACKS = ("absorbing_rough_gold", "backscatter_gold", "bare_rough_gold", "forward_chromium",
               "rough_coat_copper", "thick_white_silver", "thin_medium_aluminium",
               "two_coats_titanium")


def lobes(args: argparse.Namespace) -> None:
    """tm6, tmx and tmx with ``Features(fit=True)`` against the angular solution (default
    resolution) at theta_i 30 and 60: relative L1 of f cos in-plane (theta_o -85 ... 85 step 5,
    the study's slice) and off-plane (phi_o = 90, theta_o 5 ... 85); their costs:
    ``benchmarks/bench_tmx.py --fit``."""
    import functools

    import tm_core
    from tm_core.api import LobeModel
    from tm_core.models import tmx

    fit = functools.partial(tmx.stack_to_lobes, features=tmx.Features(fit=True))
    models: dict[str, str | LobeModel] = {"tm6": "tm6", "tmx": "tmx", "fit": fit}
    r_in = np.radians(np.arange(-85.0, 86.0, 5.0))
    r_off = np.radians(np.arange(5.0, 86.0, 5.0))
    planes = {"in": np.stack([np.sin(r_in), 0 * r_in, np.cos(r_in)], axis=-1),
              "off": np.stack([0 * r_off, np.sin(r_off), np.cos(r_off)], axis=-1)}
    err: dict[tuple[str, str], list[float]] = {}
    print(f"{'stack@theta_i':28s} " + " ".join(f"{m + ' ' + p:>9s}" for p in planes
                                                for m in models))
    for name, stack in stacks(list(LOBE_STACKS)).items():
        ref = angular.solve(stack)
        for t in (30.0, 60.0):
            ti = np.radians(t)
            row = []
            for p, wo in planes.items():
                wi = np.broadcast_to([np.sin(ti), 0.0, np.cos(ti)], wo.shape)
                truth = ref.f(wi, wo) * wo[:, 2:3]
                for m, model in models.items():
                    f = tm_core.brdf(stack, wi, wo, model=model) * wo[:, 2:3]
                    e = float(np.abs(f - truth).sum() / truth.sum())
                    err.setdefault((m, p), []).append(e)
                    row.append(e)
            print(f"{name + '@' + format(t, 'g'):28s} " + " ".join(f"{e:9.3f}" for e in row))
    for (m, p), v in err.items():
        print(f"{m:4s} {p:3s}-plane mean {np.mean(v):.3f} max {np.max(v):.3f}")


def masking(args: argparse.Namespace) -> None:
    """tmx's lobes (uncorrelated Smith G2 = G1 G1, as its interfaces and ``tm_core.mc``) against
    the same lobes with the height-correlated G2 = 1 / (1 + Lambda_i + Lambda_o), each lobe but
    the exact top lobe rescaled to its own hemispherical energy at the incident angle (on
    ``usd_export.pipeline.brdf_grid``): relative L1 of f cos against the angular solution,
    in-plane and off-plane as in :func:`lobes`, at theta_i 30 and 60."""
    import dataclasses

    import tm_core
    from tm_core import bsdf
    from tm_core.kernels.ggx import smith_lambda
    from usd_export import pipeline

    _, wo_g, w_g = pipeline.brdf_grid()
    r_in = np.radians(np.arange(-85.0, 86.0, 5.0))
    r_off = np.radians(np.arange(5.0, 86.0, 5.0))
    planes = {"in": np.stack([np.sin(r_in), 0 * r_in, np.cos(r_in)], axis=-1),
              "off": np.stack([0 * r_off, np.sin(r_off), np.cos(r_off)], axis=-1)}

    def ratio(mi: np.ndarray, mo: np.ndarray, a: float) -> np.ndarray:
        li, lo = smith_lambda(mi, np.asarray(a)), smith_lambda(mo, np.asarray(a))
        with np.errstate(invalid="ignore"):  # inf / inf at grazing, where f is 0
            return np.nan_to_num((1.0 + li) * (1.0 + lo) / (1.0 + li + lo), nan=0.0)

    err: dict[tuple[str, str], list[float]] = {}
    print(f"{'stack@theta_i':28s} {'in G1G1':>8s} {'in corr':>8s} {'off G1G1':>9s} "
          f"{'off corr':>9s}")
    for name, stack in stacks(list(LOBE_STACKS)).items():
        ref = angular.solve(stack)
        for t in (30.0, 60.0):
            k = list(pipeline.BRDF_THETA_I_DEG).index(t)
            ti = np.radians(t)
            wi1 = np.array([np.sin(ti), 0.0, np.cos(ti)])
            lob = tm_core.lobes(stack, np.array([np.cos(ti)]), model="tmx")
            n_l = lob.energy.shape[-2]
            row = []
            for p, wo in planes.items():
                wi = np.broadcast_to(wi1, wo.shape)
                truth = ref.f(wi, wo) * wo[:, 2:3]
                unc, cor = np.zeros_like(truth), np.zeros_like(truth)
                for j in range(n_l):
                    keep = np.arange(n_l) == j
                    one = dataclasses.replace(lob, energy=np.where(keep[:, None], lob.energy, 0.0))
                    f = (bsdf.evaluate(one, wi, wo) * wo[:, 2:3]).reshape(truth.shape)
                    unc += f
                    if j == 0 and lob.top is not None:  # the interface's own reflection
                        cor += f
                        continue
                    a = float(np.asarray(lob.alpha)[..., j].ravel()[0])
                    fg = bsdf.evaluate(one, np.broadcast_to(wi1, wo_g[k].shape), wo_g[k])
                    fg = fg * wo_g[k][:, 2:3]
                    rg = ratio(np.cos(ti), wo_g[k][:, 2], a)[:, None]
                    e_u = np.sum(w_g[k][:, None] * fg, axis=0)
                    e_c = np.sum(w_g[k][:, None] * fg * rg, axis=0)
                    scale = np.divide(e_u, e_c, out=np.zeros_like(e_u), where=e_c > 0)
                    cor += f * ratio(np.cos(ti), wo[:, 2], a)[:, None] * scale
                for m, x in (("G1G1", unc), ("corr", cor)):
                    e = float(np.abs(x - truth).sum() / truth.sum())
                    err.setdefault((m, p), []).append(e)
                    row.append(e)
            print(f"{name + '@' + format(t, 'g'):28s} {row[0]:8.3f} {row[1]:8.3f} {row[2]:9.3f} "
                  f"{row[3]:9.3f}")
    for (m, p), v in err.items():
        print(f"{m:4s} {p:3s}-plane mean {np.mean(v):.3f} max {np.max(v):.3f}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", choices=("accuracy", "cost", "lobes", "masking"))
    p.add_argument("--orders", type=int, default=angular.DEFAULT_ORDERS)
    p.add_argument("--n-mu", type=int, default=angular.DEFAULT_N_MU)
    p.add_argument("--samples", type=int, default=20_000)
    p.add_argument("--cache", default="angular_mc_cache.json")
    p.add_argument("--stacks", default="")
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--recheck", type=int, default=0,
                   help="re-estimate failing pairs with this many walks (seed 7)")
    args = p.parse_args(argv)
    {"accuracy": accuracy, "cost": cost, "lobes": lobes, "masking": masking}[args.what](args)


if __name__ == "__main__":
    main()
