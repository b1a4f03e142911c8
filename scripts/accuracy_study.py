"""Accuracy study: tm6 and tmx directional albedo (and in-plane lobe shapes) against Monte Carlo.

Stacks: the validation suite (``examples/validation/*.json``) plus ``N_RANDOM`` stacks drawn from
the distribution of :func:`random_stack` (documented there; seed ``RANDOM_SEED``). Angles:
``THETAS_DEG``. The Monte Carlo side (``tm_core.mc.albedo``, ``MC_SAMPLES`` walks per angle, seed
derived from the stack index) is cached in ``out/tmx/mc_cache.json`` keyed by the stack's repr,
the angles, the walk count and the seed, so re-runs of the model side take seconds.

Usage (from the repository root)::

    .venv/bin/python scripts/accuracy_study.py --mc-only --workers 2   # fill the cache
    .venv/bin/python scripts/accuracy_study.py                         # table + out/tmx/study.json
    .venv/bin/python scripts/accuracy_study.py --lobes                 # + in-plane lobe L1 study

Per stack class it prints the mean and max |albedo - mc| over stacks, angles and channels for each
model, and the largest mc standard error in the class.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import tm_core  # noqa: E402
import tm_core.api  # noqa: E402

#: Not a public model: tmx's four flux classes alone (its energies before the ordinates).
tm_core.api.MODELS.setdefault("tmx-classes", "tm_core.models.tmx:class_lobes")
from tm_core.presets import PRESETS  # noqa: E402
from tm_core.stack import Conductor, Dielectric, Medium, Stack  # noqa: E402

THETAS_DEG = (0.0, 30.0, 60.0, 75.0, 85.0)
MC_SAMPLES = 70_000  # stderr <= ~0.0019 for an albedo in [0, 1] (variance <= 1/4)
N_RANDOM = 44
RANDOM_SEED = 20261213
OUT = ROOT / "out" / "tmx"
CACHE = OUT / "mc_cache.json"
MODELS = ("tm6", "tmx")
# Lobe-shape study: in-plane f cos(theta_o), theta_i = 30 and 60, theta_o = -85..85 step 5.
LOBE_THETA_I = (30.0, 60.0)
LOBE_DEG = np.arange(-85.0, 85.5, 5.0)
LOBE_SAMPLES = 8_000
LOBE_CACHE = OUT / "mc_lobe_cache.json"


def random_stack(rng: np.random.Generator, i: int) -> Stack:
    """One random stack of the study distribution.

    * 1-4 layers in total (0, 1, 2, 3 above the base with probabilities 0.1, 0.3, 0.3, 0.3),
      the last a conductor preset (uniform over ``tm_core.presets``), smooth
      (alpha = 0) with probability 1/2, else alpha ~ U(0.05, 0.5).
    * Each layer above the base is a coat (probability 1/2) or a medium.
      Coat: ior ~ U(1.2, 2.0); alpha = 0 with probability 1/4, else U(0.02, 0.5).
      Medium: thickness 1, optical depth sigma_t ~ log-uniform(0.05, 20), g ~ U(-0.7, 0.95);
      non-absorbing (sigma_a = 0) with probability 1/2, else a per-channel single-scattering
      albedo ~ U(0.2, 0.98) (one in five of the absorbing ones is a pure absorber, sigma_s = 0).
    """
    n_above = int(rng.choice(4, p=[0.1, 0.3, 0.3, 0.3]))
    layers: list[object] = []
    for _ in range(n_above):
        if rng.random() < 0.5:
            alpha = 0.0 if rng.random() < 0.25 else float(rng.uniform(0.02, 0.5))
            layers.append(Dielectric(round(float(rng.uniform(1.2, 2.0)), 3), round(alpha, 3)))
        else:
            st = float(math.exp(rng.uniform(math.log(0.05), math.log(20.0))))
            g = round(float(rng.uniform(-0.7, 0.95)), 3)
            if rng.random() < 0.5:
                ss, sa = (st,) * 3, (0.0,) * 3
            elif rng.random() < 0.2:
                ss, sa = (0.0,) * 3, tuple(st * float(x) for x in rng.uniform(0.3, 1.0, 3))
            else:
                w = rng.uniform(0.2, 0.98, 3)
                ss = tuple(round(st * float(x), 5) for x in w)
                sa = tuple(round(st * (1.0 - float(x)), 5) for x in w)
            layers.append(Medium(1.0, ss, sa, g))
    name = sorted(PRESETS)[int(rng.integers(0, len(PRESETS)))]
    n, k = PRESETS[name]
    alpha = 0.0 if rng.random() < 0.5 else round(float(rng.uniform(0.05, 0.5)), 3)
    layers.append(Conductor(n, k, alpha))
    return Stack(tuple(layers), name=f"random{i:02d}_{name}")  # type: ignore[arg-type]


def stack_class(stack: Stack) -> str:
    """bare | media (no coat) | coat (no medium) | coated media | two+ coats."""
    n_coat = sum(isinstance(x, Dielectric) for x in stack.layers)
    n_med = sum(isinstance(x, Medium) and x.thickness > 0 for x in stack.layers)
    if n_coat >= 2:
        return "two+ coats"
    if n_coat == 1:
        return "coated media" if n_med else "coat only"
    return "media (no coat)" if n_med else "bare"


def suite_stacks() -> list[tuple[str, Stack]]:
    from service.commands._common import load_stack

    out = []
    for p in sorted((ROOT / "examples" / "validation").glob("*.json")):
        out.append((p.stem, load_stack(p)))
    return out


def all_stacks() -> list[tuple[str, str, Stack]]:
    """(source, name, stack) for the suite and the random draw."""
    rng = np.random.default_rng(RANDOM_SEED)
    res = [("suite", n, s) for n, s in suite_stacks()]
    res += [("random", f"random{i:02d}", random_stack(rng, i)) for i in range(N_RANDOM)]
    return res


def _key(stack: Stack, extra: str) -> str:
    return hashlib.sha1((repr(stack) + "|" + extra).encode()).hexdigest()


def _load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def _mc_job(args: tuple[int, Stack]) -> tuple[str, dict]:
    from tm_core import mc

    idx, stack = args
    mu = np.cos(np.radians(THETAS_DEG))
    t0 = time.perf_counter()
    est = mc.albedo(stack, mu, n_samples=MC_SAMPLES, seed=1000 + idx)
    key = _key(stack, f"{THETAS_DEG}|{MC_SAMPLES}|{1000 + idx}")
    return key, {"value": est.value.tolist(), "stderr": est.stderr.tolist(),
                 "seconds": time.perf_counter() - t0}


def _lobe_dirs(theta_i: float) -> tuple[np.ndarray, np.ndarray]:
    ti = math.radians(theta_i)
    t = np.radians(LOBE_DEG)
    wo = np.stack([-np.sin(t), np.zeros_like(t), np.cos(t)], axis=-1)
    wi = np.broadcast_to(np.array([math.sin(ti), 0.0, math.cos(ti)]), wo.shape).copy()
    return wi, wo


def _lobe_job(args: tuple[int, Stack, float]) -> tuple[str, dict]:
    from tm_core import mc

    idx, stack, theta_i = args
    wi, wo = _lobe_dirs(theta_i)
    est = mc.brdf(stack, wi, wo, n_samples=LOBE_SAMPLES, seed=5000 + 10 * idx + int(theta_i))
    key = _key(stack, f"lobe|{theta_i}|{LOBE_DEG.tolist()}|{LOBE_SAMPLES}")
    return key, {"value": (est.value * wo[:, 2:3]).tolist(), "stderr": (est.stderr * wo[:, 2:3]).tolist()}


def _run_jobs(fn, jobs, cache_path: Path, workers: int) -> None:
    cache = _load(cache_path)
    OUT.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=workers) as ex:
        for key, val in ex.map(fn, jobs):
            cache[key] = val
            tmp = cache_path.with_suffix(".tmp")
            tmp.write_text(json.dumps(cache))
            os.replace(tmp, cache_path)
            print(f"mc done ({len(cache)} cached)", flush=True)


def fill_mc(stacks, workers: int) -> None:
    cache = _load(CACHE)
    jobs = [(i, s) for i, (_, _, s) in enumerate(stacks)
            if _key(s, f"{THETAS_DEG}|{MC_SAMPLES}|{1000 + i}") not in cache]
    # longest first (thick scattering media), so the two workers finish together
    jobs.sort(key=lambda j: -sum(float(np.max(x.sigma_s)) for x in j[1].layers if isinstance(x, Medium)))
    print(f"{len(jobs)} mc albedo jobs", flush=True)
    _run_jobs(_mc_job, jobs, CACHE, workers)


def rough_stacks(stacks):
    """Suite stacks without delta events (every interface and the base alpha >= 0.05)."""
    out = []
    for i, (src, name, s) in enumerate(stacks):
        if src != "suite":
            continue
        alphas = [x.alpha for x in s.layers if isinstance(x, (Dielectric, Conductor))]
        if min(alphas) >= 0.05:
            out.append((i, name, s))
    return out


def fill_lobes(stacks, workers: int) -> None:
    cache = _load(LOBE_CACHE)
    jobs = [(i, s, t) for i, _, s in rough_stacks(stacks) for t in LOBE_THETA_I
            if _key(s, f"lobe|{t}|{LOBE_DEG.tolist()}|{LOBE_SAMPLES}") not in cache]
    print(f"{len(jobs)} mc lobe jobs", flush=True)
    _run_jobs(_lobe_job, jobs, LOBE_CACHE, workers)


def model_albedo(stack: Stack, model: str) -> np.ndarray:
    mu = np.cos(np.radians(THETAS_DEG))
    return np.asarray(tm_core.albedo(stack, mu, model=model), dtype=float)


def study(stacks, models=MODELS) -> dict:
    cache = _load(CACHE)
    rows = []
    for i, (src, name, s) in enumerate(stacks):
        ref = cache.get(_key(s, f"{THETAS_DEG}|{MC_SAMPLES}|{1000 + i}"))
        if ref is None:
            continue
        mc_v, mc_e = np.array(ref["value"]), np.array(ref["stderr"])
        row = {"source": src, "name": name, "class": stack_class(s), "stack": repr(s),
               "thetas_deg": list(THETAS_DEG), "mc": mc_v.tolist(), "mc_stderr": mc_e.tolist()}
        for m in models:
            a = model_albedo(s, m)
            row[m] = a.tolist()
            row[f"{m}_abs_err"] = np.abs(a - mc_v).tolist()
        rows.append(row)
    return {"rows": rows, "summary": summarize(rows, models)}


def summarize(rows, models=MODELS) -> dict:
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["class"], []).append(r)
        groups.setdefault(f"[{r['source']}]", []).append(r)
        groups.setdefault("ALL", []).append(r)
    out = {}
    for g, rs in groups.items():
        d = {"n_stacks": len(rs), "max_mc_stderr": float(max(np.max(r["mc_stderr"]) for r in rs))}
        for m in models:
            e = np.concatenate([np.ravel(r[f"{m}_abs_err"]) for r in rs])
            d[m] = {"mean": float(e.mean()), "max": float(e.max())}
        # per angle
        for m in models:
            e = np.stack([np.max(np.array(r[f"{m}_abs_err"]), axis=-1) for r in rs])  # (S, A)
            d[f"{m}_mean_by_angle"] = np.mean(np.stack([np.mean(np.array(r[f"{m}_abs_err"]), axis=-1)
                                                         for r in rs]), axis=0).tolist()
            d[f"{m}_max_by_angle"] = e.max(axis=0).tolist()
        out[g] = d
    return out


def lobe_study(stacks, models=MODELS) -> dict:
    cache = _load(LOBE_CACHE)
    out = {}
    for i, name, s in rough_stacks(stacks):
        for t in LOBE_THETA_I:
            ref = cache.get(_key(s, f"lobe|{t}|{LOBE_DEG.tolist()}|{LOBE_SAMPLES}"))
            if ref is None:
                continue
            mc_v = np.array(ref["value"])
            wi, wo = _lobe_dirs(t)
            d = {}
            for m in models:
                f = np.asarray(tm_core.brdf(s, wi, wo, model=m)) * wo[:, 2:3]
                d[m] = float(np.sum(np.abs(f - mc_v)) / np.sum(np.abs(mc_v)))
            d["mc_rel_noise"] = float(np.sqrt(np.sum(np.array(ref["stderr"]) ** 2)) / np.sum(np.abs(mc_v)))
            out[f"{name}@{t:g}"] = d
    return out


def reciprocity(stacks, models=MODELS, n_pairs: int = 400, seed: int = 7) -> dict:
    """Reciprocity error sum |f(wi, wo) - f(wo, wi)| / sum (f(wi, wo) + f(wo, wi)) / 2 over
    ``n_pairs`` direction pairs, cosines uniform in (0.05, 1], azimuths uniform; per stack class
    (stacks of the suite and the random draw), mean over stacks and worst stack."""
    rng = np.random.default_rng(seed)
    mu = rng.uniform(0.05, 1.0, (2, n_pairs))
    phi = rng.uniform(0.0, 2 * np.pi, (2, n_pairs))
    s_ = np.sqrt(1 - mu * mu)
    w = np.stack([s_ * np.cos(phi), s_ * np.sin(phi), mu], axis=-1)
    wi, wo = w[0], w[1]
    out: dict = {}
    for m in models:
        per: dict[str, list[float]] = {}
        for _, _, st in stacks:
            a = np.asarray(tm_core.brdf(st, wi, wo, model=m))
            b = np.asarray(tm_core.brdf(st, wo, wi, model=m))
            den = np.sum(0.5 * (a + b))
            e = float(np.sum(np.abs(a - b)) / den) if den > 0 else 0.0
            per.setdefault(stack_class(st), []).append(e)
            per.setdefault("ALL", []).append(e)
        out[m] = {k: {"mean": float(np.mean(v)), "max": float(np.max(v))} for k, v in per.items()}
    return out


def print_table(summary: dict, models=MODELS) -> None:
    hdr = f"{'class':18s} {'n':>3s} {'mc err':>7s} " + " ".join(
        f"{m + ' mean':>9s} {m + ' max':>8s}" for m in models)
    print(hdr)
    order = ["ALL", "[suite]", "[random]", "bare", "media (no coat)", "coat only", "coated media",
             "two+ coats"]
    for g in order:
        if g not in summary:
            continue
        d = summary[g]
        line = f"{g:18s} {d['n_stacks']:3d} {d['max_mc_stderr']:7.4f} "
        line += " ".join(f"{d[m]['mean']:9.4f} {d[m]['max']:8.4f}" for m in models)
        print(line)
    d = summary.get("ALL")
    if d:
        print("mean abs error by angle", THETAS_DEG)
        for m in models:
            print(f"  {m:5s} mean", " ".join(f"{x:.4f}" for x in d[f"{m}_mean_by_angle"]),
                  "| max", " ".join(f"{x:.4f}" for x in d[f"{m}_max_by_angle"]))


#: Suite stacks on which tests/tm_core/test_tmx.py requires tmx to beat tm6 by 3 standard errors.
GOLDEN = ("lossless_rough_coat_mirror", "rough_coat_copper", "scattering_absorbing_copper",
          "fig1_g000", "two_coats_titanium", "thin_medium_aluminium")


def write_golden(stacks) -> None:
    """The mc albedo of the suite stacks (from the cache) for tests/tm_core/test_tmx.py."""
    cache = _load(CACHE)
    out = {"command": "scripts/accuracy_study.py --mc-only && scripts/accuracy_study.py --golden",
           "mc": f"tm_core.mc.albedo(stack, cos(thetas), n_samples={MC_SAMPLES}, seed=1000 + index)",
           "thetas_deg": list(THETAS_DEG), "closer_than_tm6": list(GOLDEN), "stacks": {}}
    for i, (src, name, s) in enumerate(stacks):
        if src == "suite":
            ref = cache[_key(s, f"{THETAS_DEG}|{MC_SAMPLES}|{1000 + i}")]
            out["stacks"][name] = {"file": f"examples/validation/{name}.json",
                                   "value": ref["value"], "stderr": ref["stderr"]}
    path = ROOT / "tests" / "tm_core" / "data" / "tmx_golden.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mc-only", action="store_true", help="only fill the Monte Carlo cache")
    ap.add_argument("--lobes", action="store_true", help="also the in-plane lobe-shape study")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--reciprocity", action="store_true", help="also the reciprocity error")
    ap.add_argument("--worst", type=int, default=8, help="print the N worst stack/angle rows")
    ap.add_argument("--out", default=str(OUT / "study.json"))
    ap.add_argument("--golden", action="store_true",
                    help="write tests/tm_core/kernels/data/tmx_golden.json from the mc cache and exit")
    ap.add_argument("--ablate", default="", help="comma-separated tm_core.models.tmx.FEATURES to switch off")
    ap.add_argument("--enable", default="", help="comma-separated tm_core.models.tmx.FEATURES to switch on")
    ap.add_argument("--models", default=",".join(MODELS),
                    help="comma-separated analytic models (also tmx-classes: tmx's four flux classes "
                         "alone, without the ordinate energies)")
    ap.add_argument("--n-segment", type=int, default=0,
                    help="ordinates per segment of the Snell invariant for tmx (default: "
                         "tm_core.models.ordinates.N_SEGMENT), for the convergence study")
    args = ap.parse_args(argv)
    models = tuple(args.models.split(","))
    if args.n_segment:
        from tm_core.models import ordinates

        ordinates.N_SEGMENT = args.n_segment
    if args.ablate:
        from tm_core.models import tmx

        for name in args.ablate.split(","):
            if name not in tmx.FEATURES:
                ap.error(f"--ablate: unknown feature {name!r}; known: {sorted(tmx.FEATURES)}")
            tmx.FEATURES[name] = False
    if args.enable:
        from tm_core.models import tmx

        for name in args.enable.split(","):
            tmx.FEATURES[name] = True
    stacks = all_stacks()
    if args.golden:
        write_golden(stacks)
        return 0
    if args.mc_only:
        fill_mc(stacks, args.workers)
        if args.lobes:
            fill_lobes(stacks, args.workers)
        return 0
    res = study(stacks, models)
    print(f"{len(res['rows'])} stacks with cached mc x {len(THETAS_DEG)} angles x 3 channels")
    print_table(res["summary"], models)
    if args.lobes:
        res["lobes"] = lobe_study(stacks, models)
        print("in-plane f cos relative L1 error vs mc (rough suite stacks)")
        for k, d in res["lobes"].items():
            print(f"  {k:34s} " + " ".join(f"{m} {d[m]:.3f}" for m in models)
                  + f"  (mc noise {d['mc_rel_noise']:.3f})")
        tot = {m: float(np.mean([d[m] for d in res["lobes"].values()])) for m in models}
        print("  mean", " ".join(f"{m} {v:.3f}" for m, v in tot.items()))
        res["lobes_mean"] = tot
    if args.reciprocity:
        res["reciprocity"] = reciprocity(stacks, models)
        print("reciprocity error sum|f(i,o)-f(o,i)| / sum f, mean (max) over stacks")
        for k in res["reciprocity"][models[0]]:
            print(f"  {k:18s} " + " ".join(
                f"{m} {res['reciprocity'][m][k]['mean']:.3f} ({res['reciprocity'][m][k]['max']:.3f})"
                for m in models))
    if args.worst:
        items = []
        for r in res["rows"]:
            for m in models:
                e = np.max(np.array(r[f"{m}_abs_err"]), axis=-1)
                for a, th in enumerate(THETAS_DEG):
                    items.append((e[a], m, r["name"], th, r["class"]))
        for m in models:
            worst = sorted([x for x in items if x[1] == m], reverse=True)[: args.worst]
            print(f"worst {m}:", "; ".join(f"{n}@{th:g} {e:.3f}" for e, _, n, th, _ in worst))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
