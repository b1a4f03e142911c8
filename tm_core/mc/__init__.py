"""Monte Carlo ground truth (``model="mc"``): a position-free random walk through the whole stack.

An estimator in the spirit of Guo, Hasan and Zhao 2018 ("Position-free Monte Carlo simulation for
arbitrary layered BSDFs") and pbrt-v4's ``LayeredBxDF``, generalised to any number of dielectric
interfaces and homogeneous media over a conductor or a Lambertian base (the analytic models
reject the Lambertian base; here it serves validation, through its closed forms).

* Rough dielectric interfaces: GGX (Walter et al. 2007) reflection and refraction, visible-normal
  sampling, exact Fresnel, uncorrelated Smith G2; interfaces with alpha below
  ``tm_core.kernels.ggx.SMOOTH_ALPHA`` are delta events (a Fresnel choice between reflection and
  refraction). Total internal reflection is exact.
* Conductor base: exact conductor Fresnel, GGX single scattering (rough) or a mirror (smooth).
* Media: spectral sigma_s and sigma_a, Henyey-Greenstein phase with any g in (-1, 1); free
  flights sampled on a per-walk hero channel and weighted by spectral MIS over whole paths
  (balance heuristic over the channels; see ``tm_core.mc.walk``).
* Russian roulette from the fourth event on, for walks whose largest channel throughput is
  below 0.25, and a maximum of 10000 events per walk: no truncation bias for absorbing stacks or
  moderate optical depths, but in optically very thick, nearly lossless media (transport depth
  ~100) about 1% of the walks reach the cap and are dropped, a downward bias
  (``WalkStats.capped`` counts them; see ``tm_core.mc.walk.MAX_DEPTH``).
* Deterministic for a seed, per direction: the random numbers are a counter-based hash of
  (seed, the direction's float bits, walk index, event number, dimension; ``tm_core.mc.keys``).
  ``albedo(stack, mu)`` and ``brdf(stack, wi, wo)`` depend only on the stack, the direction(s),
  ``n_samples`` and ``seed``, not on the other directions of the batch or on how the walks are
  chunked; a different seed gives an independent estimate.

``albedo`` starts the walks at the incident direction and scores them when they leave through the
top. ``brdf`` estimates f(wi, wo) (no cosine, the non-delta part of the BSDF: for a fully smooth
stack without media and with a smooth base it is 0) with connections of every non-delta walk
vertex to the exit side, combined with MIS (``tm_core.mc.walk``). Both return an ``Estimate`` of
arrays (..., C) with per-channel standard errors computed from the per-walk contributions.

Memory is bounded by three sizes: at most ``CHUNK`` walks are live in the engine at once, the
engine is handed ``BATCH`` walks per call (``CHUNK_ROUGH_TOP`` for BRDFs under a rough top, where
every walk carries its own exit chain).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import NamedTuple

import numpy as np

from tm_core.kernels.fresnel import fresnel_dielectric
from tm_core.kernels.ggx import GRAZING_COS
from tm_core.mc import kernels as K
from tm_core.mc.keys import EV_CHAIN, EV_ENTRY, direction_key, uniforms, walk_keys
from tm_core.mc.layout import Chain, Layout, build_chain, build_layout
from tm_core.mc.walk import Exit, Starts, WalkStats, power_heuristic, run_walks
from tm_core.stack import Stack

__all__ = ["BATCH", "CHUNK", "CHUNK_ROUGH_TOP", "Estimate", "WalkStats", "albedo", "brdf"]

#: Largest number of walks live in the engine at once (its working arrays are (CHUNK, C) and
#: (CHUNK, 3)); new walks start as others finish.
CHUNK = 1 << 17
#: Walks handed to the engine per call: their initial states, keys and per-walk results are
#: stored, (BATCH, C) arrays.
BATCH = 1 << 20
#: Walks handed to the engine per call for BRDF estimates under a rough top, where every walk
#: carries its own exit chain ((CHUNK_ROUGH_TOP, C, 2R, 2R) linear systems).
CHUNK_ROUGH_TOP = 1 << 15


class Estimate(NamedTuple):
    """A Monte Carlo estimate: ``value`` and its standard error ``stderr``, both (..., C)."""

    value: np.ndarray
    stderr: np.ndarray


def _check_samples(n_samples: int) -> int:
    n = int(n_samples)
    if n < 2:
        raise ValueError(f"n_samples: must be >= 2, got {n_samples}")
    return n


def _finish(s1: np.ndarray, s2: np.ndarray, n: int, shape: tuple[int, ...]) -> Estimate:
    """Mean and standard error of the mean from the per-direction sums of x and x^2 (Q, C)."""
    mean = s1 / n
    var = np.maximum(s2 / n - mean * mean, 0.0) * n / (n - 1)
    err = np.sqrt(var / n)
    C = s1.shape[-1]
    return Estimate(mean.reshape(shape + (C,)), err.reshape(shape + (C,)))


def _chunks(total: int, size: int) -> Iterator[tuple[int, int]]:
    a = 0
    while a < total:
        b = min(total, a + size)
        yield a, b
        a = b


def _sub_progress(progress: Callable[[float], None] | None, a: int, b: int,
                  total: int) -> Callable[[float], None] | None:
    """The progress callback of walks a..b-1 of ``total``, reporting the overall fraction."""
    if progress is None:
        return None
    return lambda f: progress((a + f * (b - a)) / total)


def _accumulate(
    n: int,
    qkey: np.ndarray,
    C: int,
    seed: int,
    size: int,
    batch: Callable[[np.ndarray, np.ndarray, Callable[[float], None] | None], np.ndarray],
    progress: Callable[[float], None] | None,
    stats: WalkStats | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sums of the per-walk contributions and of their squares, (Q, C), over ``n`` walks for each
    of the Q directions with keys ``qkey``. The walks go to ``batch(q, keys, progress)`` at most
    ``size`` at a time; it returns their contributions (m, C) (``q``: direction of each walk)."""
    Q = len(qkey)
    s1 = np.zeros((Q, C))
    s2 = np.zeros((Q, C))
    total = Q * n
    t0 = time.perf_counter()
    for a, b in _chunks(total, size):
        g = np.arange(a, b)
        q = g // n
        acc = batch(q, walk_keys(seed, qkey[q], g % n), _sub_progress(progress, a, b, total))
        np.add.at(s1, q, acc)
        np.add.at(s2, q, acc * acc)
    if stats is not None:
        stats.seconds += time.perf_counter() - t0
    if progress is not None:
        progress(1.0)
    return s1, s2


def albedo(
    stack: Stack,
    cos_theta_i: np.ndarray | float,
    n_samples: int = 100_000,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    stats: WalkStats | None = None,
) -> Estimate:
    """Directional albedo of ``stack``: walks from the incident direction, scored when they
    leave through the top.

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over a Conductor or Diffuse base.
    cos_theta_i : (...) array_like
        Incident cosines in (0, 1].
    n_samples : int
        Walks per incident direction (at least 2).
    seed : int
        Seed of the counter-based random numbers (any integer; taken modulo 2^64).
    progress : callable(float), optional
        Called from time to time with the fraction of walks done (0..1), last with 1.0.
    stats : WalkStats, optional
        Accumulates the number of walks, scattering events, capped walks and seconds spent.

    Returns
    -------
    Estimate
        ``value`` and ``stderr``, (..., C): the fraction of the incident flux reflected into the
        upper hemisphere (specular part included).
    """
    mu = np.asarray(cos_theta_i, dtype=float)
    if not np.all(np.isfinite(mu)) or np.any((mu <= 0) | (mu > 1)):
        raise ValueError("cos_theta_i: must be finite and in (0, 1]")
    n = _check_samples(n_samples)
    mus = mu.reshape(-1)
    lay = build_layout(stack)
    C = lay.n_channels

    def batch(q: np.ndarray, keys: np.ndarray,
              sub: Callable[[float], None] | None) -> np.ndarray:
        m = mus[q]
        w0 = np.stack([-np.sqrt(np.maximum(1.0 - m * m, 0.0)), np.zeros_like(m), -m], axis=-1)
        starts = Starts(w0, np.ones((len(q), C)), np.zeros(len(q), dtype=np.int64),
                        np.zeros(len(q)), keys)
        return run_walks(lay, starts, progress=sub, stats=stats, pool=CHUNK)

    s1, s2 = _accumulate(n, direction_key(mus), C, seed, BATCH, batch, progress, stats)
    return _finish(s1, s2, n, mu.shape)


# --------------------------------------------------------------------------------------------
# BRDF estimates: the entry, the exit chain, the entry connection
# --------------------------------------------------------------------------------------------
def _top_reflection(lay: Layout, wi: np.ndarray, wo: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(Q, C) the rough top's own reflection lobe, added outside the walk (0 for a smooth top,
    whose reflection is a delta)."""
    lobe = np.zeros((len(wi), lay.n_channels))
    top = lay.top
    if top is not None and not top.smooth:
        lobe[:] = K.dielectric_eval(wi, wo, top.n_above, top.n_below, top.alpha)[0][:, None]
    lobe[~valid] = 0.0
    return lobe


def _fixed_chain(lay: Layout, wo: np.ndarray, valid: np.ndarray) -> Chain:
    """Exit chains (one per direction, Q) under a smooth or absent top: ``wo`` refracted
    deterministically, weighted by the top's transmittance in flux form."""
    n0, n_amb = lay.region_n[0], lay.n_ambient
    mu_o = wo[:, 2]
    h0 = -wo[:, :2] * (n_amb / n0)
    s0 = np.sqrt(np.sum(h0 * h0, axis=1))
    mu0 = np.sqrt(np.maximum(1.0 - s0 * s0, K.TINY))
    if lay.top is None:
        d_init = 1.0 / mu0
    else:
        d_init = (1.0 - fresnel_dielectric(mu_o, n0 / n_amb)) * (n_amb / n0) ** 2 / mu0
    d_init = np.where(valid, d_init, 0.0)
    return build_chain(lay, h0, np.repeat(d_init[:, None], lay.n_channels, axis=1), None)


def _sampled_chain(lay: Layout, wo: np.ndarray, valid: np.ndarray, keys: np.ndarray) -> Chain:
    """Exit chains (one per walk) under a rough top: the refraction of ``wo`` into region 0
    sampled from the top's GGX transmission, with its density for MIS."""
    top = lay.top
    assert top is not None
    n0, n_amb = lay.region_n[0], lay.n_ambient
    u = uniforms(keys, EV_CHAIN, 3)
    d1, wgt, pdf, _ = K.dielectric_sample(-wo, top.n_above, top.n_below, top.alpha,
                                          u[:, 0], u[:, 1], u[:, 2], transmit_only=True)
    assert pdf is not None
    ok = (wgt > 0) & valid
    with np.errstate(divide="ignore", invalid="ignore"):
        d_init = np.where(ok, wgt * (n_amb / n0) ** 2 / np.abs(d1[:, 2]), 0.0)
    return build_chain(lay, d1[:, :2], np.repeat(d_init[:, None], lay.n_channels, axis=1),
                       np.where(ok, pdf, 0.0))


def _entry(lay: Layout, wi: np.ndarray, valid: np.ndarray, keys: np.ndarray) -> Starts:
    """Initial states of BRDF walks arriving from ``wi`` (m, 3): through the top (refracted by a
    smooth top with its transmittance as weight, sampled for a rough one), or straight into the
    first medium without a top."""
    m, C = len(wi), lay.n_channels
    top = lay.top
    n0, n_amb = lay.region_n[0], lay.n_ambient
    beta0 = np.repeat(valid[:, None].astype(float), C, axis=1)
    pdf0 = None
    if top is None:
        return Starts(-wi, beta0, np.zeros(m, dtype=np.int64), np.zeros(m), keys)
    if top.smooth:
        w0, _ = K.smooth_refract(-wi, np.full(m, n_amb / n0))
        beta0 *= (1.0 - fresnel_dielectric(wi[:, 2], n0 / n_amb))[:, None]
    else:
        u = uniforms(keys, EV_ENTRY, 3)
        w0, wgt, pdf0, _ = K.dielectric_sample(-wi, top.n_above, top.n_below, top.alpha,
                                               u[:, 0], u[:, 1], u[:, 2], transmit_only=True)
        beta0 *= wgt[:, None]
    return Starts(w0, beta0, np.ones(m, dtype=np.int64), np.zeros(m), keys, pdf0)


def _entry_connection(lay: Layout, wi: np.ndarray, chain: Chain, valid: np.ndarray) -> np.ndarray:
    """(m, C) under a rough top: the connection at the entry vertex, from ``wi`` through the top
    into the chain's upward family of region 0 (after delta events below), MIS against the walk's
    own entry sample (evaluated at the top)."""
    top = lay.top
    assert top is not None and chain.pdf is not None
    rows = np.arange(len(wi))
    f, _, p_e = K.dielectric_eval(wi, chain.away(0, rows, False), top.n_above, top.n_below,
                                  top.alpha)
    wa = power_heuristic(chain.pdf, p_e)
    mu0 = chain.mu[:, 0]
    return (f * mu0 * wa)[:, None] * chain.U[:, 0] * chain.tau[:, 0] * valid[:, None]


def brdf(
    stack: Stack,
    wi: np.ndarray,
    wo: np.ndarray,
    n_samples: int = 100_000,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    stats: WalkStats | None = None,
) -> Estimate:
    """BRDF value f(wi, wo) (no cosine) of ``stack``, per channel, by a walk with connections.

    Parameters
    ----------
    stack : Stack
    wi, wo : (..., 3) array_like
        Directions pointing away from the surface (broadcast against each other; normalised
        here).
    n_samples, seed, progress, stats
        As in ``albedo``; ``n_samples`` walks per direction pair.

    Returns
    -------
    Estimate
        (..., C). The non-delta part of the BSDF: delta lobes (a smooth top's mirror reflection,
        purely specular paths) are not included. 0 where either direction is at or below the
        horizon (cosine <= 1e-7).
    """
    wi = np.asarray(wi, dtype=float)
    wo = np.asarray(wo, dtype=float)
    wi, wo = np.broadcast_arrays(wi, wo)
    if wi.shape[-1:] != (3,):
        raise ValueError(f"wi, wo: expected shape (..., 3), got {wi.shape}")
    n = _check_samples(n_samples)
    shape = wi.shape[:-1]
    wi_f = K.unit(wi.reshape(-1, 3).copy())
    wo_f = K.unit(wo.reshape(-1, 3).copy())
    lay = build_layout(stack)
    C = lay.n_channels
    valid = (wi_f[:, 2] > GRAZING_COS) & (wo_f[:, 2] > GRAZING_COS)
    lobe = _top_reflection(lay, wi_f, wo_f, valid)
    chain_q = None if lay.rough_top else _fixed_chain(lay, wo_f, valid)

    def batch(q: np.ndarray, keys: np.ndarray,
              sub: Callable[[float], None] | None) -> np.ndarray:
        starts = _entry(lay, wi_f[q], valid[q], keys)
        if chain_q is None:
            exit_side = Exit(_sampled_chain(lay, wo_f[q], valid[q], keys), np.arange(len(q)),
                             wo_f[q])
        else:
            exit_side = Exit(chain_q, q, wo_f[q])
        acc = run_walks(lay, starts, exit_side, progress=sub, stats=stats, pool=CHUNK)
        if chain_q is None:
            acc += _entry_connection(lay, wi_f[q], exit_side.chain, valid[q])
        return acc

    size = CHUNK_ROUGH_TOP if lay.rough_top else BATCH
    s1, s2 = _accumulate(n, direction_key(wi_f, wo_f), C, seed, size, batch, progress, stats)
    est = _finish(s1, s2, n, (len(wi_f),))
    return Estimate((est.value + lobe).reshape(shape + (C,)), est.stderr.reshape(shape + (C,)))
