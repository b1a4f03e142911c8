"""tm_core's caches share one byte budget (``tm_core.cache``): a stream of distinct stacks keeps
the bytes held under it, and results do not depend on it."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

import tm_core
from tm_core import Conductor, Dielectric, Medium, Stack
from tm_core.cache import OBJECT_BYTES, bounded_cache, nbytes_of

GOLD = ((0.188, 0.544, 1.332), (3.403, 2.231, 1.869))
MU = np.linspace(0.05, 1.0, 7)


@pytest.fixture
def budget() -> Iterator[None]:
    """Restore the budget and empty the caches after a test that changes them."""
    old = tm_core.cache_info().budget
    yield
    tm_core.set_cache_budget(old)
    tm_core.clear_caches()


def distinct_stack(seed: int, pairs: int = 4) -> Stack:
    """A stack of ``pairs`` (rough dielectric, scattering medium) pairs on gold, with indices,
    roughnesses and coefficients drawn from ``seed`` (distinct stacks miss every cache)."""
    rng = np.random.default_rng(seed)
    layers: list = []
    for _ in range(pairs):
        layers.append(Dielectric(float(1.2 + rng.random()), float(0.05 + 0.3 * rng.random())))
        layers.append(Medium(float(rng.random()), tuple(rng.random(3)),
                             tuple(0.1 * rng.random(3)), 0.3))
    layers.append(Conductor(*GOLD, alpha=0.2))
    return Stack(tuple(layers))


def test_nbytes_of_counts_arrays_once_and_views_by_their_base() -> None:
    a = np.zeros(100)
    assert nbytes_of(a) == 800
    assert nbytes_of((a, a)) == OBJECT_BYTES + 800  # the same array once
    assert nbytes_of(np.broadcast_to(a, (1000, 100))) == 800  # a view: at most its base
    assert nbytes_of({"x": [a[:10]]}) == 3 * OBJECT_BYTES + 80


@pytest.mark.slow
def test_a_stream_of_distinct_stacks_stays_under_the_budget(budget: None) -> None:
    limit = 2**20
    tm_core.clear_caches()
    tm_core.set_cache_budget(limit)
    for seed in range(6):
        tm_core.lobes(distinct_stack(seed, pairs=1), MU)
        info = tm_core.cache_info()
        assert info.budget == limit
        assert 0 < info.nbytes <= limit
    # without eviction the stream would hold more: one stack's entries are over a third of it
    tm_core.set_cache_budget(2**40)
    tm_core.clear_caches()
    tm_core.lobes(distinct_stack(100, pairs=1), MU)
    assert 6 * tm_core.cache_info().nbytes > 2 * limit


@pytest.mark.parametrize("model", ["tmx", "tm6", "belcour"])
def test_results_do_not_depend_on_the_budget(budget: None, model: str) -> None:
    stacks = [distinct_stack(seed, pairs=1) for seed in range(2)]
    tm_core.set_cache_budget(2**40)
    tm_core.clear_caches()
    big = [tm_core.lobes(s, MU, model=model) for s in stacks + stacks]  # second pass: hits
    assert tm_core.cache_info().hits > 0
    tm_core.set_cache_budget(0)
    assert tm_core.cache_info().nbytes == 0
    tiny = [tm_core.lobes(s, MU, model=model) for s in stacks + stacks]
    assert tm_core.cache_info().entries == 0
    for a, b in zip(big, tiny, strict=True):
        assert a.flux == b.flux and a.normalized == b.normalized
        for name in ("energy", "alpha", "retro", "component"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_lru_order_and_count_bound_per_function(budget: None) -> None:
    calls: list[int] = []

    @bounded_cache(maxsize=2)
    def square(x: int) -> np.ndarray:
        calls.append(x)
        return np.full(1000, x)  # 8000 bytes

    tm_core.set_cache_budget(2**30)
    for x in (1, 2, 1, 3, 1, 2):  # 3 evicts 2 (least recent), then 2 evicts 3
        square(x)
    assert calls == [1, 2, 3, 2]
    assert square.cache_info().currsize == 2
    tm_core.set_cache_budget(8000)  # one entry fits: the most recent, 2, stays
    assert square.cache_info().currsize == 1
    square(2)
    assert calls == [1, 2, 3, 2]
    square.cache_clear()
    assert square.cache_info().currsize == 0


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1"])
def test_set_cache_budget_rejects_non_byte_counts(bad: object) -> None:
    with pytest.raises(ValueError, match="cache budget"):
        tm_core.set_cache_budget(bad)  # type: ignore[arg-type]  # the wrong types on purpose
