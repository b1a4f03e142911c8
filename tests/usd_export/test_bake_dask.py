"""A bake on a real ``distributed.LocalCluster`` (2 worker processes), one worker killed
mid-bake: the result is complete and byte-identical to a bake in this process."""

from __future__ import annotations

import hashlib
import os
import signal
from pathlib import Path

import numpy as np
import pytest

import tm_core
from usd_export.bake import Parameter, ParameterMap, bake
from usd_export.bake.engine import OnDask

STACK = tm_core.Stack(
    layers=(tm_core.Dielectric(ior=1.5, alpha=0.1),
            tm_core.Medium(thickness=1.0, sigma_s=(0.755,) * 3, sigma_a=(0.0, 0.1, 0.3), g=0.9),
            tm_core.Conductor(ior=(0.18, 0.54, 1.36), k=(3.42, 2.23, 1.86), alpha=0.05)),
    name="dusty_gold")


def _maps() -> list[ParameterMap]:
    y, x = np.mgrid[0:32, 0:32] / 31.0
    return [ParameterMap(Parameter.from_path("layers[1].thickness"), 0.4 + 1.2 * x * y)]


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and ".bake" not in p.parts}


@pytest.mark.slow
def test_a_killed_worker_s_tasks_are_recomputed_and_the_bytes_match_a_local_bake(tmp_path):
    from distributed import Client, LocalCluster

    local = bake(STACK, _maps(), tmp_path / "local", tile=16, workers=1, max_fits=5)
    killed: list[int] = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        client.wait_for_workers(2)
        pids = [nanny.process.pid for nanny in cluster.workers.values()]

        def kill_one(phase: str, done: int, total: int) -> None:
            # after the second fit has come back, while the others of its batch are running
            if phase == "fits" and done == 2 and not killed:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        remote = bake(STACK, _maps(), tmp_path / "dask", tile=16, max_fits=5,
                      engine=OnDask(client, "test cluster"), progress=kill_one)
        alive = [nanny.process.pid for nanny in cluster.workers.values() if nanny.process]
    assert killed and killed[0] not in alive          # the worker died (its nanny made another)
    assert remote.tiles_computed == local.tiles_computed == 4
    assert remote.fits == local.fits and remote.grid_shape == local.grid_shape
    files = _digests(tmp_path / "local")
    assert {"material.mtlx", "material.usda"} <= set(files)
    assert sum(f.startswith("maps/") for f in files) == len(local.maps) > 0
    assert _digests(tmp_path / "dask") == files


@pytest.mark.slow
def test_a_sampled_uneven_bake_writes_the_same_bytes_on_a_cluster(tmp_path):
    # two parameters and more cells than MAX_CHECKS: the hashed check sample, the second,
    # independent sample and the splits at the worst cells all take part (15 x 3 nodes, 28
    # cells, 97 fits in this process); the cluster runs the same tasks in its own order
    from distributed import Client, LocalCluster

    from usd_export.bake import solve as grid_solve

    y, x = np.mgrid[0:16, 0:16] / 15.0
    maps = [ParameterMap(Parameter.from_path("layers[1].thickness"), 0.3 + 1.2 * x),
            ParameterMap(Parameter.from_path("layers[1].sigma_a[2]"), 0.1 + 0.4 * y**2)]
    local = bake(STACK, maps, tmp_path / "local", tile=16, workers=1, max_fits=80)
    assert int(np.prod([n - 1 for n in local.grid_shape])) > grid_solve.MAX_CHECKS
    with np.load(tmp_path / "local" / ".bake" / "grid.npz") as z:
        assert np.ptp(np.diff(z["axis0"])) > 0           # the thickness nodes are uneven
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        client.wait_for_workers(2)
        remote = bake(STACK, maps, tmp_path / "dask", tile=16, max_fits=80,
                      engine=OnDask(client, "test cluster"))
    assert (remote.grid_shape, remote.fits, remote.checks) == (local.grid_shape, local.fits,
                                                               local.checks)
    assert remote.interpolation_error == local.interpolation_error
    assert _digests(tmp_path / "dask") == _digests(tmp_path / "local")
