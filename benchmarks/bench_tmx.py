"""Cost of ``model="tmx"`` against ``model="tm6"`` (target: within 2x of tm6 on the same batch).

Run: ``.venv/bin/python benchmarks/bench_tmx.py [--repeat N] [--json PATH|-] [--strict]``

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

Target: tmx within 2x of tm6 on the same batch. A verdict is printed per batch size and
case for the summed times ("total") and for every stack ("each"); ``--strict`` exits 1 if a total
is missed. ``--json PATH`` writes a summary (``-``: to stdout, the tables then go to stderr).
"""

from __future__ import annotations

import argparse
import functools
import gc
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
TARGET = 2.0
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
            "stacks_over_target": sorted(k for k, r in ratios.items() if r > TARGET),
            "met_total": sx / s6 <= TARGET, "met_each": ratios[wk] <= TARGET,
        }
    say("-" * len(head))
    say(tot)
    say(worst)
    return res, verdicts


def _report_targets(args: argparse.Namespace, verdicts: dict, say: Say) -> None:
    say()
    say(f"target: tmx within {TARGET:g}x of tm6 on the same batch (total = ratio of the summed "
        f"times; each = every stack)")
    for mode in args.modes:
        for n in args.batches:
            v = verdicts[mode][n]
            over = len(v["stacks_over_target"])
            each = "met" if v["met_each"] else f"MISSED ({over} stacks over)"
            say(f"  {mode:8s} n={n:<7d} total {v['ratio_total']:6.2f}  "
                f"{'met' if v['met_total'] else 'MISSED':6s}  each: "
                f"{v['ratio_min']:.2f}..{v['ratio_max']:.2f} {each}")
            if not (v["met_total"] and v["met_each"]):
                say(f"    why: tmx over {TARGET:g}x of tm6 on "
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
    say("'cold-all' also clears the tables' caches (tables.clear_caches()) before every call of "
        "both models")

    res: dict = {}
    verdicts: dict = {}
    cpu0 = CLOCK()
    for mode in args.modes:
        res[mode], verdicts[mode] = _time_mode(mode, args, stacks, files, say)
    _report_targets(args, verdicts, say)
    setup = _setup_costs(args, res, stacks, say)
    mem = {} if args.no_memory else _memory(stacks, say)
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
        }
        text = json.dumps(summary, indent=1, sort_keys=True)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    missed = any(not v["met_total"] for r in verdicts.values() for v in r.values())
    return 1 if (missed and args.strict) else 0


if __name__ == "__main__":
    sys.exit(main())
