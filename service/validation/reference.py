"""The Monte Carlo reference runs of the harness and their on-disk cache.

The reference is ``tm_core.mc``: directional albedo at a set of incidence angles, and in-plane
slices f cos(theta_o) of the BRDF. Two slice estimators exist, as the two front ends use them:

* :func:`mc_slice_per_direction` (``layertm validate``): one run per outgoing direction, each
  with its own seed, so that neighbouring points of a plotted slice have independent noise;
* an :class:`McJob` of kind ``"slice"`` (the accuracy study): one run over all directions.

The study keeps its reference values in :class:`McCache`, a JSON file of ``key -> {"value",
"stderr"}``; a key (:func:`cache_key`) hashes the stack's repr with everything else that
determines the estimate (angles, walks, seed), so a changed input is a cache miss, never a stale
hit. :func:`fill` computes the missing jobs on a process pool and stores each as it finishes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

import tm_core
from service.validation.stacks import in_plane_directions

__all__ = ["McCache", "McJob", "cache_key", "fill", "mc_slice_per_direction"]

#: ``progress(done, total)`` of one Monte Carlo run.
RunProgress = Callable[..., None]


def cache_key(stack: tm_core.Stack, extra: str) -> str:
    """SHA-1 of ``repr(stack) + "|" + extra``: the cache key of a reference value."""
    return hashlib.sha1((repr(stack) + "|" + extra).encode()).hexdigest()


class McCache:
    """A JSON file of reference values, ``key -> {"value": ..., "stderr": ..., ...}``.

    Read once on construction (a missing file is an empty cache); :meth:`put` rewrites the whole
    file through a temporary name and a rename, so an interrupted run loses at most the job in
    flight and never leaves a truncated file.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.entries: dict[str, dict[str, Any]] = (
            json.loads(self.path.read_text()) if self.path.exists() else {}
        )

    def __contains__(self, key: object) -> bool:
        return key in self.entries

    def __len__(self) -> int:
        return len(self.entries)

    def get(self, key: str) -> dict[str, Any] | None:
        return self.entries.get(key)

    def put(self, key: str, value: dict[str, Any]) -> None:
        self.entries[key] = value
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.entries))
        os.replace(tmp, self.path)


@dataclass(frozen=True)
class McJob:
    """One cached Monte Carlo reference run (picklable, for the process pool).

    ``kind="albedo"``: ``tm_core.mc.albedo`` at ``cos(thetas_deg)``; the entry also records the
    run's wall-clock ``seconds``. ``kind="slice"``: ``tm_core.mc.brdf`` on the in-plane
    directions ``thetas_deg`` (signed outgoing angles) at incidence ``theta_i_deg``, stored as
    f cos(theta_o) and its standard error, (M, C).
    """

    key: str
    stack: tm_core.Stack
    kind: Literal["albedo", "slice"]
    thetas_deg: tuple[float, ...]
    samples: int
    seed: int
    theta_i_deg: float = 0.0

    def run(self) -> dict[str, Any]:
        from tm_core import mc

        if self.kind == "albedo":
            mu = np.cos(np.radians(self.thetas_deg))
            t0 = time.perf_counter()
            est = mc.albedo(self.stack, mu, n_samples=self.samples, seed=self.seed)
            return {"value": est.value.tolist(), "stderr": est.stderr.tolist(),
                    "seconds": time.perf_counter() - t0}
        wi, wo = in_plane_directions(np.asarray(self.thetas_deg), self.theta_i_deg)
        est = mc.brdf(self.stack, wi, wo, n_samples=self.samples, seed=self.seed)
        cos_o = wo[:, 2:3]
        return {"value": (est.value * cos_o).tolist(), "stderr": (est.stderr * cos_o).tolist()}


def _run(job: McJob) -> tuple[str, dict[str, Any]]:
    return job.key, job.run()


def fill(jobs: Iterable[McJob], cache: McCache, workers: int, label: str) -> int:
    """Run the ``jobs`` whose keys ``cache`` lacks, on ``workers`` processes; returns how many.

    Prints ``<n> mc <label> jobs`` first and one line per finished job.
    """
    todo = [j for j in jobs if j.key not in cache]
    print(f"{len(todo)} mc {label} jobs", flush=True)
    if not todo:
        return 0
    with ProcessPoolExecutor(max_workers=workers) as ex:
        for key, value in ex.map(_run, todo):
            cache.put(key, value)
            print(f"mc done ({len(cache)} cached)", flush=True)
    return len(todo)


def mc_slice_per_direction(
    stack: tm_core.Stack,
    theta_i_deg: float,
    deg: np.ndarray,
    *,
    samples: int,
    seed: int,
    part: Callable[[float], RunProgress],
    finish: Callable[[], None],
) -> tuple[np.ndarray, np.ndarray]:
    """mc f cos(theta_o) and its standard error on the in-plane directions ``deg``, (M, C).

    Direction j is its own run of ``samples`` walks with seed ``seed + j``. ``part(weight)``
    gives the progress callback of a run of that weight; ``finish()`` is called after the last.
    """
    from tm_core import mc

    wi, wo = in_plane_directions(deg, theta_i_deg)
    values, errors = [], []
    for j in range(len(wo)):
        est = mc.brdf(stack, wi[j], wo[j], n_samples=samples, seed=seed + j,
                      progress=part(samples))
        values.append(np.asarray(est.value, dtype=float).reshape(-1))
        errors.append(np.asarray(est.stderr, dtype=float).reshape(-1))
    finish()
    return np.stack(values) * wo[:, 2:3], np.stack(errors) * wo[:, 2:3]
