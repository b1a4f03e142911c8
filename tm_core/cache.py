"""Byte-bounded caches of tm_core's direction-independent work.

The models cache what does not depend on the directions asked: per stack (tmx's lobe shapes,
the ordinate model's grid and component matrices), per parameter set (single-scattering curves,
table rows). A 64-layer stack with many distinct indices costs tens of MB, so an entry count
bounds nothing useful: every cache made with :func:`bounded_cache` shares one budget in bytes,
and the least recently used entries of all of them are dropped to keep the total under it.

Sizes are measured on the cached value: the ``nbytes`` of the NumPy arrays it holds (in tuples,
lists, dicts and tm_core's own dataclasses and NamedTuples, each array counted once per entry;
a view counts at most its base) plus a small constant per object. Arrays shared by two entries
are counted in both, so the measure errs on the safe side. A value larger than the whole budget
is computed and returned but not kept.

Results never depend on the caches: a cached value is returned as computed, and the models do
not modify what they get from a cache (``tests/tm_core/test_cache_budget.py`` compares results
under a tiny and a large budget).

>>> import tm_core
>>> old = tm_core.cache_info().budget
>>> tm_core.set_cache_budget(64 * 2**20)  # 64 MiB for the whole process
>>> tm_core.cache_info().budget
67108864
>>> tm_core.set_cache_budget(old)
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, NamedTuple, ParamSpec, TypeVar

import numpy as np

__all__ = [
    "DEFAULT_BUDGET",
    "BoundedCache",
    "CacheInfo",
    "FunctionCacheInfo",
    "bounded_cache",
    "cache_info",
    "clear_caches",
    "nbytes_of",
    "set_cache_budget",
]

#: Default budget of all caches together, in bytes (256 MiB).
DEFAULT_BUDGET = 256 * 2**20
#: Bytes counted for each Python object of a cached value besides its arrays' data.
OBJECT_BYTES = 64

P = ParamSpec("P")
R = TypeVar("R")


class CacheInfo(NamedTuple):
    """State of all of tm_core's caches together (:func:`cache_info`)."""

    budget: int  #: the budget in bytes (:func:`set_cache_budget`)
    nbytes: int  #: bytes held now (as :func:`nbytes_of` measures them), <= budget
    entries: int  #: entries held now
    hits: int  #: calls answered from a cache since start (or the last :func:`clear_caches`)
    misses: int  #: calls that computed their value


class FunctionCacheInfo(NamedTuple):
    """State of one cached function (``f.cache_info()``, shaped like ``functools``')."""

    hits: int
    misses: int
    maxsize: int | None
    currsize: int
    nbytes: int


class _Store:
    """The shared LRU order and byte count of all caches (guarded by ``lock``)."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.order: OrderedDict[tuple[int, Hashable], int] = OrderedDict()  # key -> bytes
        self.caches: dict[int, BoundedCache] = {}
        self.budget = DEFAULT_BUDGET
        self.nbytes = 0

    def evict(self, budget: int) -> None:
        """Drop least recently used entries until the total is <= ``budget``."""
        while self.nbytes > budget and self.order:
            (owner, key), size = self.order.popitem(last=False)
            self.caches[owner].drop(key)
            self.nbytes -= size


_STORE = _Store()


def _is_own(obj: object) -> bool:
    return type(obj).__module__.split(".")[0] == "tm_core"


def _array_bytes(v: np.ndarray) -> int:
    """An array's bytes; a view's at most its base's (the base's own base followed)."""
    base = v.base
    if not isinstance(base, np.ndarray):
        return v.nbytes
    return min(v.nbytes, _array_bytes(base))


#: The attribute names :func:`nbytes_of` walks, per tm_core type (found once per type).
_FIELDS: dict[type, tuple[str, ...]] = {}


def _fields_of(v: object) -> tuple[str, ...] | None:
    """The names of an object's values for :func:`nbytes_of`: a dataclass's fields, else its
    ``__dict__``'s keys (None: read per object) and ``__slots__``."""
    t = type(v)
    names = _FIELDS.get(t)
    if names is None:
        if dataclasses.is_dataclass(v):
            names = tuple(f.name for f in dataclasses.fields(v))
        elif hasattr(v, "__dict__"):
            return None
        else:
            names = ()
        names += tuple(getattr(t, "__slots__", ()))
        _FIELDS[t] = names
    return names


def nbytes_of(value: object) -> int:
    """Bytes a cached ``value`` holds: its arrays' ``nbytes`` plus ``OBJECT_BYTES`` per object.

    Walks tuples, lists, sets, dicts, and the dataclasses and other objects defined in tm_core
    (by their ``__dict__`` or ``__slots__``). Each object counts once per value; a view counts at
    most its base array.

    >>> nbytes_of((np.zeros(10), [np.ones((2, 2))]))
    240
    """
    if type(value) is np.ndarray:  # the commonest value: no walk
        return _array_bytes(value)
    seen: set[int] = set()
    todo: list[object] = [value]
    total = 0
    while todo:
        v = todo.pop()
        if id(v) in seen:
            continue
        seen.add(id(v))
        if isinstance(v, np.ndarray):
            total += _array_bytes(v)
            continue
        total += OBJECT_BYTES
        if isinstance(v, (tuple, list, set, frozenset)):
            todo.extend(v)
        elif isinstance(v, dict):
            todo.extend(v.keys())
            todo.extend(v.values())
        elif _is_own(v) and not isinstance(v, type):
            names = _fields_of(v)
            if names is None:
                todo.extend(vars(v).values())
                names = tuple(getattr(type(v), "__slots__", ()))
            todo.extend(getattr(v, n) for n in names if hasattr(v, n))
    return total


class BoundedCache(Generic[P, R]):
    """A function with an LRU cache under the shared byte budget (made by :func:`bounded_cache`).

    Called like the function; arguments must be hashable (as for ``functools.lru_cache``; a
    keyword argument makes a different key from the same value given by position).
    ``cache_clear()`` and ``cache_info()`` work as ``functools``'.
    """

    def __init__(self, fn: Callable[P, R], maxsize: int | None) -> None:
        self.__wrapped__ = fn
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__
        self.__qualname__ = fn.__qualname__
        self.__module__ = fn.__module__
        self.maxsize = maxsize
        self._values: OrderedDict[Hashable, tuple[R, int]] = OrderedDict()
        self._hits = 0
        self._misses = 0
        with _STORE.lock:
            _STORE.caches[id(self)] = self

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        key: Hashable = (args, tuple(sorted(kwargs.items()))) if kwargs else args
        with _STORE.lock:
            hit = self._values.get(key)
            if hit is not None:
                self._values.move_to_end(key)
                _STORE.order.move_to_end((id(self), key))
                self._hits += 1
                return hit[0]
            self._misses += 1
        value = self.__wrapped__(*args, **kwargs)  # computed outside the lock
        size = nbytes_of(value)
        with _STORE.lock:
            if size > _STORE.budget or self.maxsize == 0 or key in self._values:
                return value
            if self.maxsize is not None and len(self._values) >= self.maxsize:
                old, (_, old_size) = next(iter(self._values.items()))
                self.drop(old)
                del _STORE.order[(id(self), old)]
                _STORE.nbytes -= old_size
            self._values[key] = (value, size)
            _STORE.order[(id(self), key)] = size
            _STORE.nbytes += size
            _STORE.evict(_STORE.budget)
        return value

    def drop(self, key: Hashable) -> None:
        """Forget one entry (the store's lock held; the store's own count is the caller's)."""
        del self._values[key]

    def cache_clear(self) -> None:
        """Forget this function's entries."""
        with _STORE.lock:
            for key, (_, size) in self._values.items():
                del _STORE.order[(id(self), key)]
                _STORE.nbytes -= size
            self._values.clear()
            self._hits = self._misses = 0

    def cache_info(self) -> FunctionCacheInfo:
        """Hits, misses, maxsize, entries and bytes of this function's cache."""
        with _STORE.lock:
            held = sum(size for _, size in self._values.values())
            return FunctionCacheInfo(self._hits, self._misses, self.maxsize, len(self._values),
                                     held)


def bounded_cache(maxsize: int | None = None) -> Callable[[Callable[P, R]], BoundedCache[P, R]]:
    """Decorator: cache a function's results under the shared byte budget (LRU across all
    caches), and also at most ``maxsize`` entries of this function (None: no count bound)."""

    def wrap(fn: Callable[P, R]) -> BoundedCache[P, R]:
        return BoundedCache(fn, maxsize)

    return wrap


def set_cache_budget(max_bytes: int) -> None:
    """Set the byte budget of all tm_core caches together (default ``DEFAULT_BUDGET``, 256 MiB);
    entries beyond a smaller budget are dropped at once. 0 disables caching (every call
    computes; results are the same, only slower).

    Raises ``ValueError`` for a negative or non-integer budget.
    """
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, np.integer)):
        raise ValueError(f"cache budget must be an integer number of bytes, got {max_bytes!r}")
    if max_bytes < 0:
        raise ValueError(f"cache budget must be >= 0 bytes, got {max_bytes}")
    with _STORE.lock:
        _STORE.budget = int(max_bytes)
        _STORE.evict(_STORE.budget)


def cache_info() -> CacheInfo:
    """Budget, bytes and entries held, hits and misses of all tm_core caches together."""
    with _STORE.lock:
        caches = list(_STORE.caches.values())
        return CacheInfo(_STORE.budget, _STORE.nbytes, len(_STORE.order),
                         sum(c._hits for c in caches), sum(c._misses for c in caches))


def clear_caches() -> None:
    """Empty every tm_core cache (results do not depend on them; for memory and benchmarks)."""
    with _STORE.lock:
        for c in list(_STORE.caches.values()):
            c.cache_clear()

