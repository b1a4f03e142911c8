"""Counter-based 64-bit hashing: the one home of the splitmix64 mixer and its constants.

Both users draw their random numbers as hashes of counters, not from a stateful generator, so a
result depends only on its own inputs and never on the batch it is part of:
:func:`tm_core.bsdf.sample` re-draws rejected samples from the bits of the caller's uniforms, and
the Monte Carlo engine (:mod:`tm_core.mc`) hashes a walk key, an event number and a dimension.

The mixer is Steele, Lea and Flood's splitmix64 (2014, "Fast splittable pseudorandom number
generators"), with the finaliser constants of Stafford's "variant 13". All arithmetic is on
``np.uint64`` arrays and wraps modulo 2**64.

>>> import numpy as np
>>> hex(int(splitmix64(np.zeros(1, dtype=np.uint64))[0]))  # first output of seed 0
'0xe220a8397b1dcdaf'
>>> float(unit_interval(np.array([2**64 - 1], dtype=np.uint64))[0]) < 1.0
True
"""

from __future__ import annotations

import numpy as np

__all__ = ["GOLDEN", "mix64", "splitmix64", "unit_interval"]

#: The splitmix64 increment, 2**64 / phi rounded to odd (the golden-ratio Weyl step).
GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
#: 2**-53: the spacing of the doubles in [0.5, 1), so 53 random bits map exactly onto [0, 1).
_UNIT = 2.0**-53


def mix64(z: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser: a bijective avalanche mix of 64-bit words.

    ``z`` : array_like of uint64 (a scalar is made a 1-d array: arrays wrap silently, NumPy
    scalars would warn on overflow). Returns a uint64 array of the same shape (at least 1-d).
    """
    z = np.array(z, dtype=np.uint64, ndmin=1)
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def splitmix64(z: np.ndarray) -> np.ndarray:
    """One splitmix64 step from state ``z``: ``mix64(z + GOLDEN)`` (uint64, at least 1-d)."""
    return mix64(np.array(z, dtype=np.uint64, ndmin=1) + GOLDEN)


def unit_interval(z: np.ndarray) -> np.ndarray:
    """Uniform doubles in [0, 1) from the top 53 bits of uint64 hashes (same shape)."""
    return (np.asarray(z, dtype=np.uint64) >> _S11).astype(np.float64) * _UNIT
