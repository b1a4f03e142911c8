"""The service under worst-case load: the quick CPU slot and the pre-start cost estimates.

* The quick slot (``service.worker_pool``): with two slots, one takes only jobs estimated quick
  and runs at the worker's priority; worst-case jobs cannot take it, so a small request starts
  at once while they hold the other slot.
* The estimates (``service.cost``, read by ``service.routes._common.run_cpu`` from each job's
  named arguments): a request that cannot finish within ``request_seconds`` is refused before
  it starts (422 naming the limit and the field that drives the cost), and the estimate is an
  upper bound of what a cold job measures.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import re
import time
from collections.abc import Callable, Iterator
from typing import Any

import anyio
import pytest
from fastapi.testclient import TestClient

from service import cost
from service.app import create_app
from service.operations.albedo import albedo_json
from service.operations.brdf import brdf_json
from service.operations.convert import convert_stack
from service.operations.lobes import lobes_json
from service.routes._mc import mc_albedo_json, mc_brdf_json
from service.routes.lobes import bounded_lobes_json
from service.routes.preview import render_png
from service.schema import parse_stack
from service.settings import LIMITS, Settings
from service.worker_child import NICENESS, QUICK_NICENESS
from service.worker_pool import CpuPool, Overloaded

GOLD = {"type": "conductor", "material": "gold", "alpha": 0.1}
SMALL = {"name": "g", "layers": [{"type": "dielectric", "ior": 1.5, "alpha": 0.2}, GOLD]}


def deep(distinct: int = 63, layers: int = 64, shift: float = 0.0) -> dict[str, Any]:
    """``layers - 1`` rough coats with ``distinct`` distinct indices over gold."""
    coats = [{"type": "dielectric", "ior": round(1.2 + shift + 0.013 * (i % distinct), 7),
              "alpha": 0.2} for i in range(layers - 1)]  # fmt: skip
    return {"name": "deep", "layers": [*coats, GOLD]}


def small_pool(**kw: Any) -> CpuPool:
    args: dict[str, Any] = {"slots": 2, "queue_max": 4, "queue_seconds": 0.3,
                            "memory_bytes": 2**40, "cache_bytes": 2**24}  # fmt: skip
    return CpuPool(**{**args, **kw})


@pytest.fixture(scope="module")
def cpu() -> Iterator[CpuPool]:
    """Two slots (one quick), started once for the module's tests (its forkserver imports USD
    and MaterialX); each test reads the counters' changes."""
    pool = small_pool()
    pool.start()
    yield pool
    pool.close()


# ------------------------------------------------------------------------------ the quick slot


def test_the_quick_slot_runs_at_the_workers_priority_the_others_below(cpu: CpuPool) -> None:
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    before = dataclasses.replace(cpu.stats)

    async def main() -> tuple[int, int]:
        quick = await cpu.run(os.getpriority, (os.PRIO_PROCESS, 0), 10, quick=True)
        general = await cpu.run(os.getpriority, (os.PRIO_PROCESS, 0), 10)
        return quick, general

    quick, general = anyio.run(main)
    assert cpu.quick_slots == 1 and cpu.stats.quick_jobs == before.quick_jobs + 1
    assert quick - mine == QUICK_NICENESS == 0
    assert general - mine == NICENESS > 0


def test_a_quick_job_starts_at_once_while_a_long_one_holds_the_other_slot(cpu: CpuPool) -> None:
    """The cause of the 2.6 s small request: worst-case jobs held every slot. Now a long job
    holds the general slot, a second long job waits its queue_seconds and is refused, and a
    quick job meanwhile runs at once in the quick slot (a long job never takes it)."""
    before = dataclasses.replace(cpu.stats)

    async def main() -> tuple[float, float, bool]:
        refused = False
        async with anyio.create_task_group() as tg:
            tg.start_soon(cpu.run, time.sleep, (1.2,), 10)
            await anyio.sleep(0.1)
            t = time.perf_counter()
            await cpu.run(time.sleep, (0.0,), 10, quick=True)
            quick_s = time.perf_counter() - t
            t = time.perf_counter()
            try:
                await cpu.run(time.sleep, (0.0,), 10)
            except Overloaded:
                refused = True
            long_s = time.perf_counter() - t
        return quick_s, long_s, refused

    quick_s, long_s, refused = anyio.run(main)
    assert quick_s < 0.25, quick_s
    assert refused and 0.25 < long_s < 1.0, long_s  # waited queue_seconds (0.3), then 503
    assert cpu.stats.refused_wait == before.refused_wait + 1
    assert cpu.stats.quick_jobs == before.quick_jobs + 1


def test_a_quick_job_also_takes_a_free_general_slot(cpu: CpuPool) -> None:
    before = dataclasses.replace(cpu.stats)

    async def main() -> float:
        async with anyio.create_task_group() as tg:
            tg.start_soon(lambda: cpu.run(time.sleep, (0.8,), 10, quick=True))
            await anyio.sleep(0.1)
            t = time.perf_counter()
            await cpu.run(time.sleep, (0.0,), 10, quick=True)  # the quick slot is busy
            second = time.perf_counter() - t
        return second

    second = anyio.run(main)
    assert second < 0.25
    assert cpu.stats.quick_jobs == before.quick_jobs + 1 and cpu.stats.jobs == before.jobs + 2


def test_one_slot_has_no_quick_slot() -> None:
    assert small_pool(slots=1).quick_slots == 0
    assert small_pool(quick_slot=False).quick_slots == 0
    assert CpuPool.from_settings(Settings(quick_seconds=0)).quick_slots == 0
    assert CpuPool.from_settings(Settings()).quick_slots == 1


# ------------------------------------------------------------------------------ the estimates


def test_every_route_job_is_estimated_from_its_named_arguments() -> None:
    stack = parse_stack(json.dumps(SMALL))
    theta = [0.0, 30.0, 60.0]
    wo = [(10.0, 180.0)] * 5
    w = cost.job_work(bounded_lobes_json, (stack, theta, "tm6"), {})
    assert w == cost.Work(stack, "tm6", angles=3)
    assert cost.job_work(lobes_json, (stack, theta), {}) == cost.Work(stack, "tmx", angles=3)
    assert cost.job_work(albedo_json, (stack, theta, "belcour"), {}) == cost.Work(
        stack, "belcour", angles=3
    )
    assert cost.job_work(brdf_json, (stack, 30.0, wo, "tmx"), {}) == cost.Work(
        stack, "tmx", directions=5
    )
    assert cost.job_work(convert_stack, (stack, "usda", 8, "tmx"), {}) == cost.Work(
        stack, "tmx", convert=True
    )
    mc = cost.job_work(mc_albedo_json, (stack, theta, 1000, 1, 10.0), {})
    assert mc == cost.Work(stack, "mc", mc_paths=3000, mc_seconds=10.0)
    mc = cost.job_work(mc_brdf_json, (stack, 30.0, wo, 100, 1, 10.0), {})
    assert mc is not None and mc.mc_paths == 500
    pv = {"size": 128, "light": None, "env": "studio", "spp": 8, "seed": 0, "model": "tmx",
          "network": True, "max_lobes": 8}  # fmt: skip
    assert cost.job_work(render_png, (stack,), pv) == cost.Work(
        stack, "tmx", pixels=128 * 128, spp=8, network=True
    )
    assert cost.job_work(time.sleep, (1.0,), {}) is None  # no stack: no estimate


def test_the_estimate_names_what_drives_the_cost() -> None:
    big = parse_stack(json.dumps(deep()))
    e = cost.estimate(cost.Work(big, "tmx", angles=256))
    # the set-up is most of it (bench_cost.py: this job measured 2.1-2.3 s in all on a quiet
    # machine; the law's set-up 2.8 s)
    assert e.loc == "stack" and e.setup > 2.0 and e.seconds > e.setup
    assert "64-layer stack (63 rough interfaces, 64 distinct indices)" in e.what
    e = cost.estimate(cost.Work(big, "tm6", directions=4096))
    assert e.loc == "wo_deg" and "4096 directions" in e.what
    e = cost.estimate(cost.Work(big, "tmx", pixels=512 * 512, spp=16, network=True))
    assert e.loc == "spp" and e.seconds > LIMITS.request_seconds
    small = parse_stack(json.dumps(SMALL))
    e = cost.estimate(cost.Work(small, "tmx", angles=2))
    assert e.seconds < Settings().quick_seconds  # a small request is quick
    e = cost.estimate(cost.Work(small, "mc", mc_paths=10**6, mc_seconds=10.0))
    assert e.seconds == 10.0 and e.loc == "samples"  # the run stops itself at its deadline
    assert e.bounded  # so it is never refused for its estimate (mc_seconds may be > 15 s)
    from tm_core.models import angular

    coats = parse_stack(json.dumps(deep(4, 5)))
    e = cost.estimate(cost.Work(coats, "angular", directions=100))
    assert e.loc == "model" and e.setup == angular.setup_seconds(coats)  # the model's own law
    # more distinct indices (ordinates), more components, more angles: never cheaper
    costs = [
        cost.estimate(cost.Work(parse_stack(json.dumps(deep(d, n))), "tmx", angles=a))
        for d, n, a in ((4, 16, 1), (8, 16, 1), (8, 32, 1), (32, 64, 1), (32, 64, 256))
    ]
    assert [c.seconds for c in costs] == sorted(c.seconds for c in costs)


@pytest.mark.parametrize(
    "path, extra",
    [
        ("/v1/lobes", {"theta_deg": [0, 30]}),
        ("/v1/convert", {"max_lobes": 32}),
        ("/v1/albedo", {"theta_deg": [0, 30]}),
        ("/v1/brdf", {"theta_i_deg": 30, "wo_deg": [[30, 180]]}),
    ],
)
def test_a_request_over_its_budget_is_refused_before_it_starts(path: str, extra: dict) -> None:
    """With request_seconds 2, a 64-layer stack of 63 distinct indices (~4.5 s measured, cold)
    is refused at once, 422 naming the limit; a small stack on the same server is answered."""
    limits = dataclasses.replace(LIMITS, request_seconds=2.0)
    app = create_app(Settings(warm_up=False, limits=limits))
    with TestClient(app) as c:
        jobs = app.state.cpu_pool.stats.jobs
        t = time.perf_counter()
        r = c.post(path, json={"stack": deep(), **extra})
        elapsed = time.perf_counter() - t
        assert r.status_code == 422, r.text
        ((loc, msg),) = [(p["loc"], p["msg"]) for p in r.json()["detail"]]
        assert loc == "stack" and "64-layer stack" in msg and "limit request_seconds" in msg
        assert elapsed < 1.0 and app.state.cpu_pool.stats.jobs == jobs  # nothing computed
        assert c.post(path, json={"stack": SMALL, **extra}).status_code == 200
        assert app.state.cpu_pool.stats.quick_jobs >= 1  # the small one ran as a quick job


@pytest.mark.slow
def test_the_estimate_bounds_the_measured_cpu_time() -> None:
    """Cold jobs (new indices: nothing cached) measured in this process's CPU time are within
    the estimate (x 1.5 for a busy machine's cache contention) and the estimate within 5x."""
    shift = (time.time_ns() % 10**6) * 1e-9  # indices no other test has used
    cases: list[tuple[Callable[..., Any], dict[str, Any], dict[str, Any]]] = [
        (lobes_json, {"theta_deg": [2.0 * i for i in range(32)]}, deep(4, 8, shift)),
        (albedo_json, {"theta_deg": [0.0, 45.0]}, deep(8, 16, shift)),
        (brdf_json, {"theta_i_deg": 30.0, "wo_deg": [(10.0, 180.0)] * 512}, deep(2, 6, shift)),
        (render_png, {"size": 64, "light": None, "env": "studio", "spp": None, "seed": 0,
                      "model": "tmx", "network": False, "max_lobes": 8}, deep(1, 2, shift)),
    ]
    small = parse_stack(json.dumps(SMALL))
    for fn, kw, _ in cases:  # imports and tables of each function (a CPU slot has them), not
        fn(small, **kw)  # measured
    ratios = []
    for fn, kw, spec in cases:
        stack = parse_stack(json.dumps(spec))
        work = cost.job_work(fn, (stack,), kw)
        assert work is not None
        # the job's own CPU time: a collection of the garbage that the suite's earlier tests left
        # in this process is not the job's (a CPU slot runs it in a fresh worker); once, late in a
        # full run, the 512-direction BRDF measured 10x its usual 50 ms
        gc.collect()
        gc.disable()
        try:
            t = time.process_time()
            fn(stack, **kw)
            measured = time.process_time() - t
        finally:
            gc.enable()
        ratios.append(cost.estimate(work).seconds / measured)
    assert all(1 / 1.5 <= r <= 5.0 for r in ratios), ratios


@pytest.mark.slow
def test_an_openpbr_conversion_is_estimated_as_the_openpbr_fit() -> None:
    """convert with target openpbr: read from the arguments, estimated by the OpenPBR fit's law
    (not the lobe network's, 1000x cheaper), a deep stack refused, a measured one bounded."""
    stack = parse_stack(json.dumps(SMALL))
    work = cost.job_work(convert_stack, (stack, "usda", 8, "tmx", "openpbr"), {})
    assert work == cost.Work(stack, "tmx", convert=True, openpbr=True)
    lobes_network = cost.estimate(cost.Work(stack, "tmx", convert=True))
    assert cost.estimate(work).seconds > 10 * lobes_network.seconds
    big = parse_stack(json.dumps(deep()))
    e = cost.estimate(cost.Work(big, "tmx", convert=True, openpbr=True))
    assert e.seconds > LIMITS.request_seconds and "OpenPBR" in e.what
    convert_stack(stack, "usda", 8, "tmx", "openpbr")  # imports and libraries, not measured
    cold = parse_stack(json.dumps(deep(1, 2, (time.time_ns() % 10**6) * 1e-9)))
    t = time.process_time()
    convert_stack(cold, "usda", 8, "tmx", "openpbr")
    measured = time.process_time() - t
    ratio = cost.estimate(cost.Work(cold, "tmx", convert=True, openpbr=True)).seconds / measured
    assert 1 / 1.5 <= ratio <= 20.0, ratio


def test_queue_seconds_from_the_environment() -> None:
    assert Settings.from_env({"LAYERTM_QUEUE_SECONDS": "2.5"}).queue_seconds == 2.5
    assert Settings.from_env({}).queue_seconds == Settings().queue_seconds == 0.5
    for raw, why in (("x", "must be a number"), ("nan", "must be in [0, 600]"),
                     ("-1", "must be in [0, 600]")):  # fmt: skip
        with pytest.raises(ValueError, match=rf"LAYERTM_QUEUE_SECONDS: {re.escape(why)}"):
            Settings.from_env({"LAYERTM_QUEUE_SECONDS": raw})
