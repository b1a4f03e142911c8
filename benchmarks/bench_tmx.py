"""Cost of ``model="tmx"`` against ``model="tm6"``: first call on a new stack, warm and cold calls.

(Over 600 lines: one benchmark whose cases share the stacks, the cache clearing and the report.)

Run: ``.venv/bin/python benchmarks/bench_tmx.py --blas-threads 1 [--repeat N] [--json PATH|-]
[--strict]``

Targets (printed with each verdict): the first call on a new 3-component stack
(``tm_core.clear_caches()`` first; the packaged tables stay loaded) at most ``FIRST_MEDIAN_MS`` =
10 ms CPU median and ``FIRST_MAX_MS`` = 25 ms max over the suite's 3-component stacks; warm
``lobes`` no slower than tm6 (``WARM_TARGET``) at 1, 1024 and 1e5 directions; the cold cases within
``TARGET`` = 2x of tm6; per-direction cost linear in the number of components (``--growth``).

First call (section "first call on a new stack", run by default, ``--no-first`` skips it): for every
stack, ``tm_core.clear_caches()`` then one ``tm_core.lobes`` of one direction (mu = 0.5) per model,
tmx and tm6 alternately, best CPU time of ``--first-repeat`` (default 5) repeats; printed per stack
with its component count K (non-null components) and, over the K = 3 stacks and over all of them,
the median and max against the targets.

Growth (``--growth``): warm tmx and tm6 ``lobes`` per direction (1e4 directions) on stacks of
1, 2, 4, 8, 16 and 32 pairs (rough coat + absorbing medium) over a rough conductor (K = 3 to 65),
with the set-up's CPU time; "linear" means the per-direction time divided by K stays flat.

For each of the 13 stacks of ``examples/validation/`` (read with
``service.commands._common.load_stack``) and batches of 1, 1024 and 100 000 incident cosines spread
over (0, 1) (midpoints ``(i + 0.5) / n``; one direction is mu = 0.5), ``tm_core.lobes`` is timed for
tm6 and tmx side by side: in each repeat the two models are called alternately (the order swapped
every repeat, a ``gc.collect()`` before each call, outside the timer), and the best of the repeats
is kept. Times are process CPU time (``time.process_time``: waiting for a core on this shared
machine is not counted). Printed per stack: both times and the ratio tmx / tm6; per batch size the
ratio of the summed times and the worst per-stack ratio.

tmx does two kinds of work: per stack (quadratures of interfaces, phase functions and media,
the ordinate system and its importance tables, the four-class model at 47 fixed angles; all kept
in ``functools`` caches of the ``tm_core.models.tmx`` package and of
``tm_core.models.ordinates``) and per direction (a scalar
adding pass and interpolation). tm6 has no per-stack cache of its own; both models share the
per-parameter-set caches of ``tm_core.kernels.tables`` (FGD rows, TIR slices).
So three cases are timed:

* ``warm``: the same stack called again, every cache filled by an untimed call first (what a
  renderer or an exporter that evaluates one material many times sees);
* ``cold``: every ``functools`` cache of the ``tm_core.models.tmx`` package and of
  ``tm_core.models.ordinates`` (found by introspection: each module-level function of their
  modules with ``cache_clear``) cleared before
  each timed tmx call; the tables' caches stay filled for both models (tm6 gets no treatment
  because it has nothing of its own to clear): the first call of a new material;
* ``cold-all``: as ``cold`` and in addition the tables' per-parameter caches
  (``tables.clear_caches()``) cleared before each timed call of *both* models.
  ``tables.load_tables`` (reading the packaged npz once per process) is never cleared.

``--modes ... fresh`` adds the first call in a new Python process (imports and the stack file
loaded first; the packaged tables are read by that call for both models): what a one-shot CLI run
pays beyond start-up.

Peak memory is the ``tracemalloc`` peak of one call on 1e5 directions: tm6, tmx warm and tmx cold.

Targets of the warm and cold cases: warm no slower than tm6 (``WARM_TARGET``), cold within
``TARGET`` of it, on the same batch. A verdict is printed per batch size and case for the summed
times ("total") and for every stack ("each"); ``--strict`` exits 1 if a total or a first-call
target is missed. ``--json PATH`` writes a summary (``-``: to stdout, the tables then go to stderr).
"""

from __future__ import annotations

import argparse
import functools
import gc
import inspect
import json
import os
import statistics
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

import tm_core
from tm_core.kernels import tables
from tm_core.models import angular, ordinates, tmx

ROOT = Path(__file__).resolve().parents[1]
BATCHES = (1, 1024, 100_000)
MODES = ("warm", "cold", "cold-all", "fresh")
#: The cases run by default ("fresh", a new Python process per call, is opt-in: ~1 min more).
DEFAULT_MODES = ("warm", "cold", "cold-all")
MODELS = ("tm6", "tmx")
#: Cold cases: tmx within this factor of tm6 on the same batch.
TARGET = 2.0
#: Warm case: tmx no slower than tm6 on the same batch.
WARM_TARGET = 1.0
#: The first call on a new 3-component stack: median and max over the suite, CPU ms.
FIRST_MEDIAN_MS = 10.0
FIRST_MAX_MS = 25.0
#: Pairs (rough coat + medium) over a conductor of the ``--growth`` stacks: K = 2 pairs + 1.
GROWTH_PAIRS = (1, 2, 4, 8, 16, 32)
#: Default repeats (best of) per case and batch size.
REPEATS = {"warm": {1: 21, 1024: 11, 100_000: 3}, "cold": {1: 5, 1024: 5, 100_000: 3},
           "fresh": {1: 3, 1024: 3, 100_000: 2}}
CLOCK = time.process_time


#: The tmx the benchmark times: ``"tmx"``, or with ``--fit`` tmx with its lobes fitted to the
#: angular solution (``Features(fit=True)``).
TMX: dict[str, str | Callable[..., object]] = {"tmx": "tmx"}


def _model(m: str):  # the model tm_core.lobes is given for the label ``m``
    return TMX["tmx"] if m == "tmx" else m


def tmx_caches() -> list:
    """Every cache of the ``tm_core.models.tmx`` and ``tm_core.models.angular`` packages and of
    ``tm_core.models.ordinates`` (module-level functions defined there that have
    ``cache_clear``)."""
    pkgs = (tmx.__name__, angular.__name__)
    mods = [ordinates] + [m for name, m in sorted(sys.modules.items())
                          if name in pkgs or name.startswith(tuple(p + "." for p in pkgs))]
    out = []
    for mod in mods:
        for obj in vars(mod).values():
            mine = getattr(obj, "__module__", "") == mod.__name__
            if mine and callable(getattr(obj, "cache_clear", None)):
                out.append(obj)
    return out


TMX_CACHES = tmx_caches()


def clear_tmx() -> None:
    for fn in TMX_CACHES:
        fn.cache_clear()
    assert all(fn.cache_info().currsize == 0 for fn in TMX_CACHES)


def clear_tables() -> None:
    """The per-parameter-set caches of ``tm_core.kernels.tables`` (shared by tm6 and tmx)."""
    tables.clear_caches()


def prepare(mode: str, model: str) -> None:
    """Untimed set-up before one timed call of ``model`` in case ``mode``."""
    if mode in ("cold", "cold-all") and model == "tmx":
        clear_tmx()
    if mode == "cold-all":
        clear_tables()
    gc.collect()


def mode_target(mode: str) -> float:
    """The tmx / tm6 target of a case: warm no slower, cold within ``TARGET``."""
    return WARM_TARGET if mode == "warm" else TARGET


def cosines(n: int) -> np.ndarray:
    """``n`` incident cosines spread over (0, 1): midpoints (i + 0.5) / n."""
    return (np.arange(n) + 0.5) / n


#: Timed calls whose lobes differed from the warm-up call's (caches must not change results).
MISMATCHES: list[str] = []


def time_pair(stack, mu: np.ndarray, mode: str, repeat: int) -> dict[str, float]:
    """Best CPU time of ``tm_core.lobes`` per model, the models called alternately."""
    ref = {m: tm_core.lobes(stack, mu, model=_model(m)) for m in MODELS}  # fill every cache
    best = dict.fromkeys(MODELS, np.inf)
    for r in range(repeat):
        for m in (MODELS if r % 2 == 0 else MODELS[::-1]):
            prepare(mode, m)
            t0 = CLOCK()
            out = tm_core.lobes(stack, mu, model=_model(m))
            best[m] = min(best[m], CLOCK() - t0)
            if not (np.array_equal(out.energy, ref[m].energy)
                    and np.array_equal(out.alpha, ref[m].alpha)):
                MISMATCHES.append(f"{stack.name or '?'} {m} {mode} n={mu.size}")
    return best


def fresh_child(path: str, model: str, n: int) -> None:
    """In a new process: CPU time of the first ``lobes`` call after the imports and the stack
    file are loaded (the packaged tables are read by that call, for both models)."""
    stack = load_stack(path)
    mu = cosines(n)
    t0 = CLOCK()
    tm_core.lobes(stack, mu, model=model)
    print(repr(CLOCK() - t0))


def time_fresh(path: Path, n: int, repeat: int) -> dict[str, float]:
    """Best CPU time of the first call in a fresh process per model (what a one-shot CLI run
    pays beyond start-up and imports), the models alternating."""
    best = dict.fromkeys(MODELS, np.inf)
    for r in range(repeat):
        for m in (MODELS if r % 2 == 0 else MODELS[::-1]):
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--fresh-child",
                                  str(path), m, str(n)], capture_output=True, text=True, check=True)
            best[m] = min(best[m], float(out.stdout.strip().splitlines()[-1]))
    return best


def peak_mib(stack, mu: np.ndarray, model: str, cold: bool) -> float:
    model = _model(model)
    tm_core.lobes(stack, mu, model=model)  # caches filled
    if cold:
        clear_tmx()
    gc.collect()
    tracemalloc.start()
    tm_core.lobes(stack, mu, model=model)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return peak


BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_threads() -> str:
    v = os.environ.get("OPENBLAS_NUM_THREADS")
    return v if v else f"default (unset: OpenBLAS uses up to {os.cpu_count()} threads)"


def git_state() -> str:
    """HEAD commit and whether tm_core has uncommitted changes (others edit the same tree)."""
    try:
        def git(*a: str) -> str:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,
                                  check=True).stdout.strip()

        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--", "tm_core")
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no git)"
    return head + (" + uncommitted changes in tm_core" if dirty else " (tm_core clean)")


def load_stack(path: str | Path) -> tm_core.Stack:
    """The ``tm_core.Stack`` of a stack file (validated as the CLI does)."""
    from service.schema import parse_stack

    return parse_stack(Path(path).read_bytes())


Say = Callable[..., None]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=0, help="repeats (best of) per case (default: "
                    "auto, warm 21/11/3, cold 5/5/3 for 1/1024/1e5 directions)")
    ap.add_argument("--batches", type=int, nargs="+", default=list(BATCHES))
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(DEFAULT_MODES),
                    help="cases to time (default: warm cold cold-all; 'fresh': the first call in "
                    "a new process, tables loading included, for both models)")
    ap.add_argument("--fresh-child", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--stacks", nargs="+", default=None,
                    help="only the stacks whose name contains one of these")
    ap.add_argument("--no-memory", action="store_true", help="skip the tracemalloc peaks")
    ap.add_argument("--no-first", action="store_true",
                    help="skip the first call on a new stack (tm_core.clear_caches() first)")
    ap.add_argument("--first-repeat", type=int, default=5, metavar="N",
                    help="repeats (best of) of each first call (default 5)")
    ap.add_argument("--growth", action="store_true",
                    help="also the warm per-direction cost against the component count "
                    "(K = 3 to 65; about 1 min)")
    ap.add_argument("--json", metavar="PATH", help="write a JSON summary (- for stdout)")
    ap.add_argument("--strict", action="store_true", help="exit 1 if a total misses the target")
    ap.add_argument("--fit", action="store_true",
                    help="time tmx with Features(fit=True): lobes fitted to the angular solution"
                    " (not with the fresh mode)")
    ap.add_argument("--blas-threads", type=int, default=0, metavar="N",
                    help="re-run with OPENBLAS_NUM_THREADS=N (the pool is fixed when numpy is "
                    "imported); tmx's per-stack work is small-matrix BLAS, whose idle threads "
                    "spin and count as CPU time on a busy machine")
    return ap


def _time_mode(mode: str, args: argparse.Namespace, stacks: dict, files: dict,
               say: Say) -> tuple[dict, dict]:
    """One case over every stack and batch size: the times and the verdicts per batch size."""
    say()
    say(f"== {mode} ==")
    head = f"{'stack':28s}" + "".join(
        f" | {'tm6 ms':>9s} {'tmx ms':>9s} {'ratio':>6s}" for _ in args.batches)
    say(f"{'':28s}" + "".join(f" | {f'{n} directions':^26s}" for n in args.batches))
    say(head)
    say("-" * len(head))
    res: dict = {}
    for name, stack in stacks.items():
        row = f"{name:28s}"
        for n in args.batches:
            rep = args.repeat or REPEATS.get(mode, REPEATS["cold"]).get(n, 3)
            if mode == "fresh":
                t = time_fresh(files[name], n, rep)
            else:
                t = time_pair(stack, cosines(n), mode, rep)
            res.setdefault(n, {})[name] = t
            row += f" | {t['tm6'] * 1e3:9.3f} {t['tmx'] * 1e3:9.3f} {t['tmx'] / t['tm6']:6.2f}"
        say(row)
    tot = f"{'TOTAL (sum)':28s}"
    worst = f"{'worst stack ratio':28s}"
    verdicts: dict = {}
    target = mode_target(mode)
    for n in args.batches:
        per = res[n]
        s6 = sum(v["tm6"] for v in per.values())
        sx = sum(v["tmx"] for v in per.values())
        ratios = {k: v["tmx"] / v["tm6"] for k, v in per.items()}
        wk = max(ratios, key=lambda k: ratios[k])
        tot += f" | {s6 * 1e3:9.3f} {sx * 1e3:9.3f} {sx / s6:6.2f}"
        worst += f" | {wk[:19]:>19s} {ratios[wk]:6.2f}"
        verdicts[n] = {
            "tm6_total_s": s6, "tmx_total_s": sx, "ratio_total": sx / s6,
            "ratio_min": min(ratios.values()), "ratio_max": ratios[wk], "worst_stack": wk,
            "stacks_over_target": sorted(k for k, r in ratios.items() if r > target),
            "met_total": sx / s6 <= target, "met_each": ratios[wk] <= target, "target": target,
        }
    say("-" * len(head))
    say(tot)
    say(worst)
    return res, verdicts


def _report_targets(args: argparse.Namespace, verdicts: dict, say: Say) -> None:
    say()
    say(f"targets: warm tmx no slower than tm6 ({WARM_TARGET:g}x), cold cases within {TARGET:g}x, "
        f"on the same batch (total = ratio of the summed times; each = every stack)")
    for mode in args.modes:
        for n in args.batches:
            v = verdicts[mode][n]
            target = v["target"]
            over = len(v["stacks_over_target"])
            each = "met" if v["met_each"] else f"MISSED ({over} stacks over)"
            say(f"  {mode:8s} n={n:<7d} total {v['ratio_total']:6.2f}  "
                f"{'met' if v['met_total'] else 'MISSED':6s}  each: "
                f"{v['ratio_min']:.2f}..{v['ratio_max']:.2f} {each}")
            if not (v["met_total"] and v["met_each"]):
                say(f"    why: tmx over {target:g}x of tm6 on "
                    + ", ".join(v["stacks_over_target"][:4])
                    + (" ..." if over > 4 else "")
                    + f" (slowest {v['ratio_max']:.2f}x; see the per-stack table above)")
    say(f"  results of every in-process timed call equal to the warm-up call's (energy, alpha): "
        f"{'yes' if not MISMATCHES else 'NO: ' + ', '.join(MISMATCHES)}")


def _setup_costs(args: argparse.Namespace, res: dict, stacks: dict, say: Say) -> dict:
    """tmx's per-stack set-up: cold minus warm time at the smallest batch."""
    setup: dict = {}
    if "warm" not in res:
        return setup
    for mode in ("cold", "cold-all"):
        if mode not in res:
            continue
        n = min(args.batches)
        setup[mode] = {k: res[mode][n][k]["tmx"] - res["warm"][n][k]["tmx"] for k in stacks}
        wk = max(setup[mode], key=setup[mode].get)
        med = statistics.median(setup[mode].values())
        med6 = statistics.median(r["tm6"] for r in res["warm"][n].values())
        say(f"  tmx per-stack set-up in {mode!r} (cold - warm tmx time at n={n}): median "
            f"{med * 1e3:.1f} ms, max {setup[mode][wk] * 1e3:.1f} ms ({wk}); tm6 at n={n}: "
            f"median {med6 * 1e3:.2f} ms")
    return setup


def components(stack) -> int:
    """K: the stack's non-null components (what the per-direction pass iterates over)."""
    return sum(not c.is_null for c in stack.components())


def first_call(stack, model: str, repeat: int, clear: Callable[[], None]) -> float:
    """Best CPU time of one ``lobes`` call of one direction after ``clear()``."""
    mu = np.array([0.5])
    best = np.inf
    for _ in range(repeat):
        clear()
        gc.collect()
        t0 = CLOCK()
        tm_core.lobes(stack, mu, model=_model(model))
        best = min(best, CLOCK() - t0)
    return best


def _per_stack(fn) -> bool:
    """Whether a cached function is keyed by a whole stack (its first parameter is ``stack``)."""
    params = list(inspect.signature(fn.__wrapped__).parameters)
    return bool(params) and params[0] == "stack"


#: The per-stack caches among ``TMX_CACHES`` (the ordinate system, the class model's nodes, the
#: fit's nodes and the angular solution); the rest are per parameter set (quadratures, curves).
STACK_CACHES = [fn for fn in TMX_CACHES if _per_stack(fn)]


def clear_stack_level() -> None:
    """Only the per-stack caches (``STACK_CACHES``): the per-parameter-set quadratures stay, as
    tabulated ones would be."""
    for fn in STACK_CACHES:
        fn.cache_clear()


def _first_calls(stacks: dict, repeat: int, say: Say) -> dict:
    """The first call on a new stack (``tm_core.clear_caches()``): per stack and the targets."""
    say()
    say(f"== first call on a new stack (tm_core.clear_caches() before each; 1 direction; best of "
        f"{repeat}) ==")
    say(f"{'stack':28s} {'K':>2s} {'tmx ms':>8s} {'tm6 ms':>8s} {'ratio':>6s} "
        f"{'tmx ms, per-parameter quadratures kept':>40s}")
    res: dict = {}
    for name, stack in stacks.items():
        tm_core.lobes(stack, np.array([0.5]), model=_model("tmx"))  # imports, tables loaded
        t = {m: first_call(stack, m, repeat, tm_core.clear_caches)
             for m in (MODELS if len(res) % 2 == 0 else MODELS[::-1])}
        t["tmx_stack_level"] = first_call(stack, "tmx", repeat, clear_stack_level)
        t["K"] = components(stack)
        res[name] = t
        say(f"{name:28s} {t['K']:2d} {t['tmx'] * 1e3:8.1f} {t['tm6'] * 1e3:8.2f} "
            f"{t['tmx'] / t['tm6']:6.1f} {t['tmx_stack_level'] * 1e3:40.1f}")
    verdict: dict = {}
    for label, sel in (("K = 3", [v for v in res.values() if v["K"] == 3]),
                       ("all", list(res.values()))):
        if not sel:
            continue
        times = [v["tmx"] * 1e3 for v in sel]
        kept = [v["tmx_stack_level"] * 1e3 for v in sel]
        med, mx = statistics.median(times), max(times)
        verdict[label] = {"n": len(sel), "median_ms": med, "max_ms": mx,
                          "median_kept_ms": statistics.median(kept), "max_kept_ms": max(kept),
                          "tm6_median_ms": statistics.median(v["tm6"] * 1e3 for v in sel)}
        say(f"  {label:6s} ({len(sel):2d} stacks): tmx median {med:.1f} ms, max {mx:.1f} ms "
            f"(tm6 median {verdict[label]['tm6_median_ms']:.2f} ms); per-parameter quadratures "
            f"kept: median {verdict[label]['median_kept_ms']:.1f}, max "
            f"{verdict[label]['max_kept_ms']:.1f} ms")
    v3 = verdict.get("K = 3")
    if v3:
        ok_med, ok_max = v3["median_ms"] <= FIRST_MEDIAN_MS, v3["max_ms"] <= FIRST_MAX_MS
        v3["met"] = ok_med and ok_max
        say(f"  target (K = 3): median <= {FIRST_MEDIAN_MS:g} ms "
            f"{'met' if ok_med else 'MISSED'}, max <= {FIRST_MAX_MS:g} ms "
            f"{'met' if ok_max else 'MISSED'}")
        if not v3["met"]:
            say("    why: the per-parameter-set quadratures (each rough interface's and base's "
                "VNDF quadrature on the ordinates, each medium's phase matrices and slab; the "
                "class model's curves come from a packaged table) are computed for every new "
                "stack; with them kept the call is the 'kept' column")
    return {"stacks": res, "summary": verdict}


def growth_stack(pairs: int) -> tm_core.Stack:
    """``pairs`` x (rough coat, absorbing medium) over a rough conductor: K = 2 pairs + 1
    components (alternating indices: an index-matched coat would be no coat)."""
    from tm_core.stack import Conductor, Dielectric, Medium

    layers: list = []
    for j in range(pairs):
        layers += [Dielectric(1.5 if j % 2 == 0 else 1.3, 0.2),
                   Medium(0.3, 0.5, (0.05, 0.1, 0.2), 0.5)]
    return tm_core.Stack((*layers, Conductor((0.2, 0.9, 1.1), (3.0, 2.4, 2.2), 0.2)))


def _growth(say: Say, n: int = 10_000, repeat: int = 3) -> dict:
    """Warm per-direction cost against the component count K, tmx and tm6, and tmx's set-up."""
    say()
    say(f"== growth in components: warm lobes per direction ({n} directions, best of {repeat}) ==")
    say(f"{'stack':24s} {'K':>3s} {'set-up s':>9s} {'tmx us/dir':>11s} {'/K':>7s} "
        f"{'tm6 us/dir':>11s} {'/K':>7s}")
    mu = cosines(n)
    out: dict = {}
    for pairs in GROWTH_PAIRS:
        stack = growth_stack(pairs)
        k = components(stack)
        tm_core.clear_caches()
        t0 = CLOCK()
        tm_core.lobes(stack, mu[:1], model=_model("tmx"))
        setup = CLOCK() - t0
        row = {"K": k, "setup_s": setup}
        for m in MODELS:
            tm_core.lobes(stack, mu, model=_model(m))
            best = np.inf
            for _ in range(repeat):
                gc.collect()
                t0 = CLOCK()
                tm_core.lobes(stack, mu, model=_model(m))
                best = min(best, CLOCK() - t0)
            row[m] = best / n * 1e6
        out[f"{pairs} pairs"] = row
        say(f"{f'{pairs} x (coat + medium)':24s} {k:3d} {setup:9.3f} {row['tmx']:11.2f} "
            f"{row['tmx'] / k:7.3f} {row['tm6']:11.2f} {row['tm6'] / k:7.3f}")
    first, last = out[f"{GROWTH_PAIRS[0]} pairs"], out[f"{GROWTH_PAIRS[-1]} pairs"]
    kr = last["K"] / first["K"]
    for m in MODELS:
        g = last[m] / first[m]
        say(f"  {m}: per-direction time x{g:.1f} from K = {first['K']} to {last['K']} "
            f"(linear: x{kr:.1f}; quadratic: x{kr * kr:.0f})")
    lin = last["tmx"] / first["tmx"] <= 2.0 * kr
    say(f"  target: tmx per direction linear in K (within 2x of x{kr:.1f}): "
        f"{'met' if lin else 'MISSED'}")
    if not lin:
        say("    why: the beam pass keeps every partial stack's reflectance per direction and "
            "reads a table per (component, partial stack): K (K + 1) / 2 values, work ~K^2")
    return {"rows": out, "linear_met": lin}


def _memory(stacks: dict, say: Say) -> dict:
    """Peak memory (tracemalloc) of one call on 1e5 directions, per stack."""
    mem: dict = {}
    n = 100_000
    mu = cosines(n)
    say()
    say(f"peak memory of one call on {n} directions (tracemalloc, MiB):")
    say(f"  {'stack':28s} {'tm6':>7s} {'tmx warm':>9s} {'tmx cold':>9s}")
    for name, stack in stacks.items():
        mem[name] = {"tm6": peak_mib(stack, mu, "tm6", False),
                     "tmx_warm": peak_mib(stack, mu, "tmx", False),
                     "tmx_cold": peak_mib(stack, mu, "tmx", True)}
        m = mem[name]
        say(f"  {name:28s} {m['tm6']:7.1f} {m['tmx_warm']:9.1f} {m['tmx_cold']:9.1f}")
    mx = {k: max(m[k] for m in mem.values()) for k in ("tm6", "tmx_warm", "tmx_cold")}
    say(f"  {'max':28s} {mx['tm6']:7.1f} {mx['tmx_warm']:9.1f} {mx['tmx_cold']:9.1f}")
    return mem


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.fresh_child:
        fresh_child(args.fresh_child[0], args.fresh_child[1], int(args.fresh_child[2]))
        return 0
    if args.blas_threads and os.environ.get("OPENBLAS_NUM_THREADS") != str(args.blas_threads):
        env = dict(os.environ, **{v: str(args.blas_threads) for v in BLAS_VARS})
        rest = sys.argv[1:] if argv is None else list(argv)
        os.execve(sys.executable, [sys.executable, str(Path(__file__).resolve())] + rest, env)
    out = sys.stderr if args.json == "-" else sys.stdout
    if args.fit:
        if "fresh" in args.modes:
            _parser().error("--fit: not with --modes fresh (the child process takes a name)")
        TMX["tmx"] = functools.partial(tmx.stack_to_lobes, features=tmx.Features(fit=True))

    def say(*a: object) -> None:
        print(*a, file=out, flush=True)

    paths = sorted((ROOT / "examples" / "validation").glob("*.json"))
    if args.stacks:
        paths = [p for p in paths if any(s in p.stem for s in args.stacks)]
    stacks = {p.stem: load_stack(p) for p in paths}
    files = {p.stem: p for p in paths}
    load0 = os.getloadavg()
    say(f"tmx vs tm6 lobes cost: numpy {np.__version__}, CPU time (process_time), best of "
        f"alternating repeats; ratio = tmx / tm6 on the same batch; load average "
        f"{' '.join(f'{v:.2f}' for v in load0)} on {os.cpu_count()} CPUs")
    code0 = git_state()
    say(f"code: {code0}; BLAS threads: {blas_threads()}")
    names = ", ".join(f"{f.__module__.split('.')[-1]}.{f.__name__}" for f in TMX_CACHES)
    say(f"tmx caches cleared in 'cold': {names}")
    per_stack = ", ".join(f"{f.__module__.split('.')[-1]}.{f.__name__}" for f in STACK_CACHES)
    say(f"per-stack caches (cleared alone in the first call's 'kept' column): {per_stack}")
    say("'cold-all' also clears the tables' caches (tables.clear_caches()) before every call of "
        "both models")

    res: dict = {}
    verdicts: dict = {}
    cpu0 = CLOCK()
    first = {} if args.no_first else _first_calls(stacks, args.first_repeat, say)
    for mode in args.modes:
        res[mode], verdicts[mode] = _time_mode(mode, args, stacks, files, say)
    _report_targets(args, verdicts, say)
    setup = _setup_costs(args, res, stacks, say)
    mem = {} if args.no_memory else _memory(stacks, say)
    grow = _growth(say) if args.growth else {}
    load1 = os.getloadavg()
    code1 = git_state()
    if code1 != code0:  # modules are imported once, but say that the tree moved during the run
        say(f"\nnote: the tree changed during the run (now {code1}); the in-process cases used "
            "the code as imported at the start, 'fresh' children import the tree as it is")
    say()
    say(f"benchmark CPU time (this process) {CLOCK() - cpu0:.1f} s; load average at the end "
        f"{' '.join(f'{v:.2f}' for v in load1)}")

    if args.json:
        summary = {
            "what": "tm_core.lobes CPU time, tmx vs tm6, best of alternating repeats",
            "numpy": np.__version__, "cpus": os.cpu_count(), "code": code0, "code_at_end": code1,
            "blas_threads": blas_threads(), "loadavg_start": load0, "loadavg_end": load1,
            "batches": args.batches, "target_ratio": TARGET,
            "tmx_caches_cleared_cold": [f"{f.__module__}.{f.__name__}" for f in TMX_CACHES],
            "tables_caches_cleared_cold_all": ["tm_core.kernels.tables.clear_caches"],
            "times_s": {mode: {str(n): per for n, per in r.items()} for mode, r in res.items()},
            "summary": {mode: {str(n): v for n, v in r.items()} for mode, r in verdicts.items()},
            "peak_mib_1e5": mem, "tmx_setup_s": setup, "result_mismatches": MISMATCHES,
            "first_call": first, "growth": grow,
            "targets": {"first_median_ms": FIRST_MEDIAN_MS, "first_max_ms": FIRST_MAX_MS,
                        "warm_ratio": WARM_TARGET, "cold_ratio": TARGET},
        }
        text = json.dumps(summary, indent=1, sort_keys=True)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    missed = any(not v["met_total"] for r in verdicts.values() for v in r.values())
    missed = missed or not first.get("summary", {}).get("K = 3", {}).get("met", True)
    return 1 if (missed and args.strict) else 0


if __name__ == "__main__":
    sys.exit(main())
