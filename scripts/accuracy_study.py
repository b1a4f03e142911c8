"""Accuracy study: tm6 and tmx directional albedo (and in-plane lobe shapes) against Monte Carlo.

The command-line front end of :mod:`service.validation.study`, which documents the stacks (the
validation suite plus ``--random`` stacks of ``service.validation.stacks.random_stack``), the
seeds and the Monte Carlo cache (``--cache``, default ``out/tmx``: ``mc_cache.json`` for the
albedo, ``mc_lobe_cache.json`` for the in-plane slices, keyed by stack, angles, walks and seed).
Every run first computes the reference values its comparisons need and the cache lacks, so
re-runs of the model side take seconds.

Usage (from the repository root)::

    .venv/bin/python scripts/accuracy_study.py --mc-only --workers 2   # fill both caches
    .venv/bin/python scripts/accuracy_study.py                         # table + out/tmx/study.json
    .venv/bin/python scripts/accuracy_study.py --lobes --reciprocity   # + lobe shapes, reciprocity
    .venv/bin/python scripts/accuracy_study.py --ablate trap,split     # tmx without two features
    .venv/bin/python scripts/accuracy_study.py --golden                # tests/tm_core/data/...

Per stack class it prints the mean and max |albedo - mc| over stacks, angles and channels for each
model, and the largest mc standard error in the class.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.validation import study  # noqa: E402  (the repository root is on sys.path first)

GOLDEN = ROOT / "tests" / "tm_core" / "data" / "tmx_golden.json"
DEFAULTS = study.StudyConfig()


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--mc-only", action="store_true",
                    help="only fill the Monte Carlo caches (albedo and lobe slices)")
    ap.add_argument("--lobes", action="store_true", help="also the in-plane lobe-shape study")
    ap.add_argument("--reciprocity", action="store_true", help="also the reciprocity error")
    ap.add_argument("--workers", type=int, default=1, help="processes for the Monte Carlo runs")
    ap.add_argument("--worst", type=int, default=8, help="print the N worst stack/angle rows")
    ap.add_argument("--out", default=None, help="study JSON (default: CACHE/study.json)")
    ap.add_argument("--golden", nargs="?", const=str(GOLDEN), default=None, metavar="PATH",
                    help="write the suite's mc albedo (the golden file of "
                         "tests/tm_core/test_tmx.py, default path "
                         "tests/tm_core/data/tmx_golden.json) and exit")
    ap.add_argument("--ablate", default="",
                    help="comma-separated fields of tm_core.models.tmx.Features to switch off")
    ap.add_argument("--enable", default="",
                    help="comma-separated fields of tm_core.models.tmx.Features to switch on")
    ap.add_argument("--models", default=",".join(study.STUDY_MODELS),
                    help="comma-separated analytic models (also tmx-classes: tmx's four flux "
                         "classes alone, without the ordinate energies)")
    ap.add_argument("--n-segment", type=int, default=None,
                    help="ordinates per segment of the Snell invariant for tmx (default: "
                         "tm_core.models.ordinates.N_SEGMENT), for the convergence study")
    ap.add_argument("--cache", default=str(ROOT / "out" / "tmx"), metavar="DIR",
                    help="directory of the Monte Carlo caches (default out/tmx)")
    ap.add_argument("--samples", type=int, default=DEFAULTS.samples,
                    help=f"mc walks per albedo angle (default {DEFAULTS.samples})")
    ap.add_argument("--lobe-samples", type=int, default=DEFAULTS.lobe_samples,
                    help=f"mc walks per slice direction (default {DEFAULTS.lobe_samples})")
    ap.add_argument("--random", type=int, default=DEFAULTS.n_random, metavar="N",
                    help=f"random stacks after the suite (default {DEFAULTS.n_random})")
    return ap


def print_table(summary: dict[str, Any], models: Sequence[str], thetas: Sequence[float]) -> None:
    """The per-group table of :func:`service.validation.study.summarize_rows`, then by angle."""
    print(f"{'class':18s} {'n':>3s} {'mc err':>7s} " + " ".join(
        f"{m + ' mean':>9s} {m + ' max':>8s}" for m in models))
    for g in study.GROUP_ORDER:
        if g not in summary:
            continue
        d = summary[g]
        line = f"{g:18s} {d['n_stacks']:3d} {d['max_mc_stderr']:7.4f} "
        line += " ".join(f"{d[m]['mean']:9.4f} {d[m]['max']:8.4f}" for m in models)
        print(line)
    d = summary.get("ALL")
    if d:
        print("mean abs error by angle", tuple(thetas))
        for m in models:
            print(f"  {m:5s} mean", " ".join(f"{x:.4f}" for x in d[f"{m}_mean_by_angle"]),
                  "| max", " ".join(f"{x:.4f}" for x in d[f"{m}_max_by_angle"]))


def print_lobes(lobes: dict[str, dict[str, float]], models: Sequence[str]) -> dict[str, float]:
    """One line per stack and angle, then the mean per model (returned)."""
    print("in-plane f cos relative L1 error vs mc (rough suite stacks)")
    if not lobes:
        print("  no rough suite stack")
        return {}
    for k, d in lobes.items():
        print(f"  {k:34s} " + " ".join(f"{m} {d[m]:.3f}" for m in models)
              + f"  (mc noise {d['mc_rel_noise']:.3f})")
    tot = {m: float(np.mean([d[m] for d in lobes.values()])) for m in models}
    print("  mean", " ".join(f"{m} {v:.3f}" for m, v in tot.items()))
    return tot


def print_reciprocity(rec: dict[str, Any], models: Sequence[str]) -> None:
    print("reciprocity error sum|f(i,o)-f(o,i)| / sum f, mean (max) over stacks")
    for k in rec[models[0]]:
        print(f"  {k:18s} " + " ".join(
            f"{m} {rec[m][k]['mean']:.3f} ({rec[m][k]['max']:.3f})" for m in models))


def print_worst(rows: Sequence[dict[str, Any]], models: Sequence[str], n: int,
                thetas: Sequence[float]) -> None:
    """The ``n`` largest errors (max over channels) of each model: stack@angle error."""
    for m in models:
        items = []
        for r in rows:
            e = np.max(np.array(r[f"{m}_abs_err"]), axis=-1)
            items += [(e[a], r["name"], th) for a, th in enumerate(thetas)]
        worst = sorted(items, reverse=True)[:n]
        print(f"worst {m}:", "; ".join(f"{name}@{th:g} {e:.3f}" for e, name, th in worst))


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    config = dataclasses.replace(DEFAULTS, cache_dir=Path(args.cache), samples=args.samples,
                                 lobe_samples=args.lobe_samples, n_random=args.random)
    try:
        models = study.model_variants(_names(args.models), ablate=_names(args.ablate),
                                      enable=_names(args.enable), n_segment=args.n_segment)
    except ValueError as e:
        ap.error(str(e))
    stacks = study.study_stacks(config)
    if args.golden:
        suite = [s for s in stacks if s.source == "suite"]
        study.complete_references(config, suite, slices=False, workers=args.workers)
        path = Path(args.golden)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(study.golden_document(config, suite), indent=1))
        print(f"wrote {path}")
        return 0
    study.complete_references(config, stacks, slices=args.mc_only or args.lobes,
                              workers=args.workers)
    if args.mc_only:
        return 0
    labels = list(models)
    rows = study.albedo_rows(config, stacks, models)
    res: dict[str, Any] = {"rows": rows, "summary": study.summarize_rows(rows, labels)}
    print(f"{len(rows)} stacks with cached mc x {len(config.thetas_deg)} angles x 3 channels")
    print_table(res["summary"], labels, config.thetas_deg)
    if args.lobes:
        res["lobes"] = study.lobe_study(config, stacks, models)
        res["lobes_mean"] = print_lobes(res["lobes"], labels)
    if args.reciprocity:
        res["reciprocity"] = study.reciprocity_study(stacks, models)
        print_reciprocity(res["reciprocity"], labels)
    if args.worst:
        print_worst(rows, labels, args.worst, config.thetas_deg)
    out = Path(args.out) if args.out else config.cache_dir / "study.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
