"""Random numbers of the Monte Carlo walks: per-walk keys and counter-based uniforms.

Every uniform is a hash (:func:`tm_core.kernels.rng.mix64`) of (walk key, event number,
dimension), and a walk's key hashes the seed, the float bits of its direction(s) and its index
among the walks of that direction. A walk's random sequence is therefore fixed by its key alone,
whatever else is in the batch or the pool of live walks (the same idea as pbrt-v4's hashed
seeds). Event numbers 0, 1, ... are the walk's events; the negative ``EV_*`` numbers are the
samples drawn before the walk starts.
"""

from __future__ import annotations

import numpy as np

from tm_core.kernels.rng import GOLDEN, mix64, splitmix64, unit_interval

__all__ = ["DIM_RR", "EV_CHAIN", "EV_ENTRY", "EV_HERO", "direction_key", "uniforms", "walk_keys"]

#: Event numbers of the samples drawn before the walk starts: its hero channel, its entry
#: through a rough top, the exit direction of its chain.
EV_HERO, EV_ENTRY, EV_CHAIN = -1, -2, -3
#: Dimension of the Russian-roulette number within an event (the events use dimensions 0..2).
DIM_RR = 7
#: Added to the event number before it is hashed (an arbitrary odd 64-bit constant), so that
#: event keys do not coincide with the other hashed counters.
_EVENT_SALT = np.uint64(0x632BE59BD9B4E019)


def walk_keys(seed: int, query_key: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per-walk 64-bit keys (m,) from the seed (taken modulo 2^64), the walk's direction key
    ``query_key`` (m,) uint64 and its index ``index`` (m,) among that direction's walks."""
    s = splitmix64(np.array([int(seed) % (1 << 64)], dtype=np.uint64))
    return mix64(mix64(s ^ query_key) + (index.astype(np.uint64) + np.uint64(1)) * GOLDEN)


def direction_key(*arrays: np.ndarray) -> np.ndarray:
    """A 64-bit key (Q,) per row from the float64 bits of the given (Q, ...) arrays."""
    k = np.zeros(len(arrays[0]), dtype=np.uint64)
    for a in arrays:
        bits = np.ascontiguousarray(a, dtype=np.float64).reshape(len(a), -1).view(np.uint64)
        for j in range(bits.shape[1]):
            k = mix64(k ^ bits[:, j] + GOLDEN)
    return k


def uniforms(keys: np.ndarray, event: np.ndarray | int, k: int, dim0: int = 0) -> np.ndarray:
    """(m, k) uniforms in [0, 1): dimensions ``dim0 .. dim0 + k - 1`` of event ``event`` (an int
    or (m,) ints) for the walks with ``keys`` (m,)."""
    ev = np.array(event, dtype=np.int64, ndmin=1).astype(np.uint64)
    base = mix64(keys ^ mix64((ev + _EVENT_SALT) * GOLDEN))
    dims = np.arange(dim0 + 1, dim0 + k + 1, dtype=np.uint64) * GOLDEN
    return unit_interval(mix64(base[:, None] + dims[None, :]))
