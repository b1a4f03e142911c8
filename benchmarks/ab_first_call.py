"""The first call of ``model="tmx"`` on a new stack in two versions of the code, side by side.

Run::

    .venv/bin/python benchmarks/ab_first_call.py                # HEAD against the working tree
    .venv/bin/python benchmarks/ab_first_call.py --base 2bd4fa6 --rounds 10
    .venv/bin/python benchmarks/ab_first_call.py --a /path/to/checkout --b .

Why: this machine is shared and its speed drifts by up to 1.5x within minutes, so two runs of
``bench_tmx.py`` one after the other do not tell a 10 % change from noise. Here both versions are
imported into ONE process (each package set under its own ``sys.modules`` entries, swapped in
before each call) and called alternately, stack by stack, so both are timed at the same moment.

For each stack of ``examples/validation/`` (``--stacks`` filters by name), ``--rounds`` rounds
of: for A then B (B then A in odd rounds), ``tm_core.clear_caches()`` and one ``tm_core.lobes``
of one direction (mu = 0.5), process CPU time, best over the rounds. Printed: per stack the two
times, their ratio B/A and whether the two versions' lobe energies and roughnesses are equal
(bit for bit, else their largest difference); over the stacks of three components (K, as in
``bench_tmx.py``) and over all of them the median times, and the ratio of the summed times.

``--base REV`` (default ``HEAD``) makes A a temporary ``git worktree`` of that revision (removed
at the end) and B the working tree; ``--a`` / ``--b`` name two checkouts instead. Both must
import with this interpreter (the same dependencies).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tm_core", "service", "usd_export")
CLOCK = time.process_time


def _ours(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _drop() -> None:
    for k in [k for k in sys.modules if _ours(k)]:
        del sys.modules[k]


def load_tree(path: Path) -> dict[str, ModuleType]:
    """Import ``tm_core`` (with tmx) and ``service.schema`` from the checkout ``path``; returns
    its modules (to be swapped in by :func:`use`)."""
    _drop()
    sys.path.insert(0, str(path))
    try:
        tm = importlib.import_module("tm_core")
        importlib.import_module("tm_core.models.tmx")
        importlib.import_module("service.schema")
    finally:
        sys.path.pop(0)
    if not Path(tm.__file__).resolve().is_relative_to(path.resolve()):
        raise SystemExit(f"tm_core was imported from {tm.__file__}, not from {path}")
    return {k: v for k, v in sys.modules.items() if _ours(k)}


def use(mods: dict[str, ModuleType]) -> ModuleType:
    """Make one version's modules the imported ones (imports inside functions resolve to them)."""
    _drop()
    sys.modules.update(mods)
    return mods["tm_core"]


def components(stack) -> int:
    """K: the stack's non-null components (as ``bench_tmx.components``)."""
    return sum(not c.is_null for c in stack.components())


def compare(la, lb) -> str:
    """'equal' if both versions' energies and roughnesses are bit-identical, else the largest
    absolute difference."""
    diff = 0.0
    for f in ("energy", "alpha"):
        a, b = np.asarray(getattr(la, f)), np.asarray(getattr(lb, f))
        if a.shape != b.shape:
            return f"{f} shapes differ"
        if not np.array_equal(a, b):
            diff = max(diff, float(np.max(np.abs(a - b))))
    return "equal" if diff == 0.0 else f"{diff:.1e}"


def run(a: Path, b: Path, rounds: int, names: list[str] | None) -> dict:
    trees = [load_tree(a), load_tree(b)]
    files = sorted((ROOT / "examples" / "validation").glob("*.json"))
    if names:
        files = [p for p in files if any(n in p.stem for n in names)]
    if not files:
        raise SystemExit("no stack matches --stacks")
    mu = np.array([0.5])
    stacks, first = [], []
    for mods in trees:
        tm = use(mods)
        parse = mods["service.schema"].parse_stack
        stacks.append({p.stem: parse(p.read_bytes()) for p in files})
        first.append({n: tm.lobes(s, mu, model="tmx") for n, s in stacks[-1].items()})
    best: dict[tuple[str, int], float] = {}
    for r in range(rounds):
        for name in stacks[0]:
            for i in (0, 1) if r % 2 == 0 else (1, 0):
                tm = use(trees[i])
                s = stacks[i][name]
                tm.clear_caches()
                gc.collect()
                t0 = CLOCK()
                tm.lobes(s, mu, model="tmx")
                dt = CLOCK() - t0
                best[name, i] = min(best.get((name, i), np.inf), dt)
        print(f"  round {r + 1}/{rounds}", file=sys.stderr, end="\r", flush=True)
    print(file=sys.stderr)
    rows = {n: {"K": components(stacks[0][n]), "a_ms": best[n, 0] * 1e3,
                "b_ms": best[n, 1] * 1e3, "same": compare(first[0][n], first[1][n])}
            for n in stacks[0]}
    return rows


def report(rows: dict, a: str, b: str) -> None:
    print(f"A = {a}\nB = {b}")
    print(f"{'stack':30s} {'K':>2s} {'A ms':>7s} {'B ms':>7s} {'B/A':>6s}  lobes")
    for n, v in rows.items():
        print(f"{n:30s} {v['K']:2d} {v['a_ms']:7.2f} {v['b_ms']:7.2f} "
              f"{v['b_ms'] / v['a_ms']:6.3f}  {v['same']}")
    for label, sel in (("K = 3", [v for v in rows.values() if v["K"] == 3]),
                       ("all", list(rows.values()))):
        if not sel:
            continue
        ma = statistics.median(v["a_ms"] for v in sel)
        mb = statistics.median(v["b_ms"] for v in sel)
        total = sum(v["b_ms"] for v in sel) / sum(v["a_ms"] for v in sel)
        print(f"  {label:6s} ({len(sel):2d} stacks): median A {ma:.2f} ms, B {mb:.2f} ms "
              f"(B/A {mb / ma:.3f}); summed B/A {total:.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Both versions run in one process, alternately: "
                                        "the ratio is what to read, not the times.")
    ap.add_argument("--base", default="HEAD",
                    help="git revision for A, checked out in a temporary worktree; B is the "
                         "working tree (default HEAD)")
    ap.add_argument("--a", type=Path, help="a checkout for A instead of --base")
    ap.add_argument("--b", type=Path, default=ROOT, help="the checkout for B (default: this one)")
    ap.add_argument("--rounds", type=int, default=8, help="alternations per stack (default 8)")
    ap.add_argument("--stacks", nargs="+", help="only the stacks whose name contains one of these")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        print("note: OPENBLAS_NUM_THREADS is not 1; the set-up's small products may spin idle "
              "BLAS threads (bench_tmx.py --blas-threads 1 sets it)", file=sys.stderr)
    if args.a is not None:
        rows = run(args.a, args.b, args.rounds, args.stacks)
        report(rows, str(args.a), str(args.b))
        return 0
    with tempfile.TemporaryDirectory(prefix="ab_first_call_") as tmp:
        wt = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(wt),
                        args.base], check=True)
        try:
            rows = run(wt, args.b, args.rounds, args.stacks)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)],
                           check=False)
        report(rows, f"{args.base} (git worktree)", str(args.b))
    return 0


if __name__ == "__main__":
    sys.exit(main())
