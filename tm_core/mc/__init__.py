"""Monte Carlo ground truth (``model="mc"``): a position-free random walk through the whole stack.

An unbiased estimator in the spirit of Guo, Hasan and Zhao 2018 and pbrt-v4's ``LayeredBxDF``,
generalised to any number of dielectric interfaces and homogeneous media over a conductor or a
Lambertian base (the Lambertian base exists for validation only; tm6 rejects it).

* Rough dielectric interfaces: GGX (Walter et al. 2007) reflection and refraction, visible-normal
  sampling, exact Fresnel, uncorrelated Smith G2; interfaces with alpha < 1e-3 are delta events
  (Fresnel choice between reflection and refraction). Total internal reflection is exact.
* Conductor base: complex-IOR Fresnel, GGX single scattering (rough) or a mirror (smooth).
* Media: spectral sigma_s and sigma_a, Henyey-Greenstein phase with any g in (-1, 1); free
  flights sampled on a per-walk hero channel and weighted by spectral MIS over whole paths
  (balance heuristic over the channels; see ``tm_core.mc.walk``).
* Russian roulette after 3 events on the largest channel throughput, and a maximum of 10000
  events per walk: no truncation bias for absorbing stacks or moderate optical depths, but in
  optically very thick, nearly lossless media (transport depth ~100) about 1% of the walks reach
  the cap and are dropped, a downward bias (``WalkStats.capped`` counts them; see
  ``tm_core.mc.walk.MAX_DEPTH``).
* Deterministic for a seed, per direction: the random numbers are a counter-based hash of
  (seed, the direction's float bits, walk index, event number, dimension), as pbrt-v4 hashes its
  seeds. ``albedo(stack, mu)`` and ``brdf(stack, wi, wo)`` depend only on the stack, the
  direction(s), ``n_samples`` and ``seed``, not on the other directions of the batch or on how
  the walks are chunked; a different seed gives an independent estimate.

``albedo`` runs an analog walk from the incident direction until the light leaves through the
top. ``brdf`` estimates f(wi, wo) (no cosine, the non-delta part of the BSDF: for a fully smooth
stack without media and with a smooth base it is 0) with next-event connections through the exit
side combined with MIS (``tm_core.mc.walk``). Both return an ``Estimate`` of arrays (..., C) with
per-channel standard errors computed from the per-walk contributions.

Implementation notes: all walks of a batch advance together (masks per component, compaction of
finished walks, new walks started as others finish, at most ``CHUNK`` live at once); the engine
is handed ``BATCH`` walks at a time (``CHUNK_ROUGH_TOP`` for BRDFs under a rough top, which
carry one exit chain per walk) to bound memory.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from tm_core.mc import kernels as K
from tm_core.kernels.fresnel import fresnel_dielectric
from tm_core.mc.walk import (
    EV_CHAIN,
    EV_ENTRY,
    WalkStats,
    _power,
    build_chain,
    build_layout,
    direction_key,
    run_walks,
    uniforms,
    walk_keys,
)
from tm_core.stack import Stack

__all__ = ["CHUNK", "Estimate", "WalkStats", "albedo", "brdf"]

#: Largest number of walks advanced together (memory bound); new walks start as others finish.
CHUNK = 1 << 17
#: Walks handed to the engine at once (their initial states and per-walk results are stored).
BATCH = 1 << 20
#: Chunk size for BRDF estimates under a rough top (one exit chain per walk).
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
    mean = s1 / n
    var = np.maximum(s2 / n - mean * mean, 0.0) * n / (n - 1)
    err = np.sqrt(var / n)
    C = s1.shape[-1]
    return Estimate(mean.reshape(shape + (C,)), err.reshape(shape + (C,)))


def _chunks(total: int, size: int):
    a = 0
    while a < total:
        b = min(total, a + size)
        yield a, b
        a = b


def albedo(
    stack: Stack,
    cos_theta_i: np.ndarray | float,
    n_samples: int = 100_000,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    stats: WalkStats | None = None,
) -> Estimate:
    """Directional albedo of ``stack`` by an analog random walk.

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over a Conductor or Diffuse base.
    cos_theta_i : (...) array_like
        Incident cosines in (0, 1].
    n_samples : int
        Walks per incident direction.
    seed : int
        Seed of the counter-based random numbers (any integer; taken modulo 2^64).
    progress : callable(float), optional
        Called from time to time with the fraction of walks done (0..1).
    stats : WalkStats, optional
        Accumulates the number of walks, scattering events and seconds spent.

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
    shape = mu.shape
    mus = mu.reshape(-1)
    Q = mus.size
    lay = build_layout(stack)
    C = lay.n_channels
    qkey = direction_key(mus)
    s1 = np.zeros((Q, C))
    s2 = np.zeros((Q, C))
    total = Q * n
    t0 = time.perf_counter()
    for a, b in _chunks(total, BATCH):
        g = np.arange(a, b)
        q = g // n
        keys = walk_keys(seed, qkey[q], g % n)
        m = mus[q]
        w0 = np.stack([-np.sqrt(np.maximum(1.0 - m * m, 0.0)), np.zeros_like(m), -m], axis=-1)
        sub = None
        if progress is not None:
            sub = lambda f, a=a, b=b: progress((a + f * (b - a)) / total)  # noqa: E731
        acc = run_walks(lay, w0, np.ones((b - a, C)), np.zeros(b - a, dtype=np.int64),
                        np.zeros(b - a), keys, progress=sub, stats=stats, pool=CHUNK)
        np.add.at(s1, q, acc)
        np.add.at(s2, q, acc * acc)
    if stats is not None:
        stats.seconds += time.perf_counter() - t0
    if progress is not None:
        progress(1.0)
    return _finish(s1, s2, n, shape)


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
        Unit directions pointing away from the surface (broadcast against each other).
    n_samples, seed, progress, stats
        As in ``albedo``; ``n_samples`` walks per direction pair.

    Returns
    -------
    Estimate
        (..., C). The non-delta part of the BSDF: delta lobes (a smooth top's mirror reflection,
        purely specular paths) are not included. 0 where either direction is below the horizon.
    """
    wi = np.asarray(wi, dtype=float)
    wo = np.asarray(wo, dtype=float)
    wi, wo = np.broadcast_arrays(wi, wo)
    if wi.shape[-1:] != (3,):
        raise ValueError(f"wi, wo: expected shape (..., 3), got {wi.shape}")
    n = _check_samples(n_samples)
    shape = wi.shape[:-1]
    wi_f = K._unit(wi.reshape(-1, 3).copy())
    wo_f = K._unit(wo.reshape(-1, 3).copy())
    Q = len(wi_f)
    lay = build_layout(stack)
    C = lay.n_channels
    qkey = direction_key(wi_f, wo_f)
    valid = (wi_f[:, 2] > 1e-7) & (wo_f[:, 2] > 1e-7)
    s1 = np.zeros((Q, C))
    s2 = np.zeros((Q, C))
    top = lay.top
    n0 = lay.region_n[0]
    n_amb = lay.n_ambient
    lobe = np.zeros((Q, C))
    if top is not None and not top.smooth:
        lobe[:] = K.dielectric_eval(wi_f, wo_f, top.n_above, top.n_below, top.alpha)[0][:, None]
    lobe[~valid] = 0.0
    chain_q = None
    if not lay.rough_top:
        mu_o = wo_f[:, 2]
        h0 = -wo_f[:, :2] * (n_amb / n0)
        s0 = np.sqrt(np.sum(h0 * h0, axis=1))
        mu0 = np.sqrt(np.maximum(1.0 - s0 * s0, 1e-300))
        if top is None:
            d_init = 1.0 / mu0
        else:
            d_init = (1.0 - fresnel_dielectric(mu_o, n0 / n_amb)) * (n_amb / n0) ** 2 / mu0
        d_init = np.where(valid, d_init, 0.0)
        chain_q = build_chain(lay, h0, np.repeat(d_init[:, None], C, axis=1), None)
    total = Q * n
    size = CHUNK_ROUGH_TOP if lay.rough_top else BATCH
    t0 = time.perf_counter()
    for a, b in _chunks(total, size):
        g = np.arange(a, b)
        q = g // n
        keys = walk_keys(seed, qkey[q], g % n)
        m = b - a
        wi_w = wi_f[q]
        wo_w = wo_f[q]
        beta0 = np.repeat(valid[q][:, None].astype(float), C, axis=1)
        if top is None:
            w0 = -wi_w
            c0 = np.zeros(m, dtype=np.int64)
        else:
            c0 = np.ones(m, dtype=np.int64)
            if top.smooth:
                w0, _ = K.smooth_refract(-wi_w, np.full(m, n_amb / n0))
                beta0 *= (1.0 - fresnel_dielectric(wi_w[:, 2], n0 / n_amb))[:, None]
            else:
                u = uniforms(keys, EV_ENTRY, 3)
                w0, wgt, pdf0, _ = K.dielectric_sample(-wi_w, top.n_above, top.n_below,
                                                       top.alpha, u[:, 0], u[:, 1], u[:, 2],
                                                       transmit_only=True)
                beta0 *= wgt[:, None]
        if lay.rough_top:
            u = uniforms(keys, EV_CHAIN, 3)
            d1, wgt, pdf, _ = K.dielectric_sample(-wo_w, top.n_above, top.n_below, top.alpha,
                                                  u[:, 0], u[:, 1], u[:, 2], transmit_only=True)
            ok = (wgt > 0) & valid[q]
            with np.errstate(divide="ignore", invalid="ignore"):
                d_init = np.where(ok, wgt * (n_amb / n0) ** 2 / np.abs(d1[:, 2]), 0.0)
            chain = build_chain(lay, d1[:, :2], np.repeat(d_init[:, None], C, axis=1),
                                np.where(ok, pdf, 0.0))
            cidx = np.arange(m)
        else:
            chain = chain_q
            cidx = q
        sub = None
        if progress is not None:
            sub = lambda f, a=a, b=b: progress((a + f * (b - a)) / total)  # noqa: E731
        acc = run_walks(lay, w0, beta0, c0, np.zeros(m), keys, chain=chain, chain_idx=cidx,
                        wo=wo_w, pdf0=pdf0 if lay.rough_top else None, progress=sub,
                        stats=stats, pool=CHUNK)
        if lay.rough_top:
            # connection at the entry vertex: the chain's upward family of region 0 (after delta
            # events below), MIS against the walk's own entry sample (evaluated at the top)
            hv, mu0 = chain.hvec[:, 0], chain.mu[:, 0]
            out = np.concatenate([-hv, -mu0[:, None]], axis=1)
            f, _, p_e = K.dielectric_eval(wi_w, out, top.n_above, top.n_below, top.alpha)
            wa = _power(chain.pdf, p_e)  # type: ignore[arg-type]
            acc += ((f * mu0 * wa)[:, None] * chain.U[:, 0] * chain.tau[:, 0]
                    * valid[q][:, None])
        np.add.at(s1, q, acc)
        np.add.at(s2, q, acc * acc)
    if stats is not None:
        stats.seconds += time.perf_counter() - t0
    if progress is not None:
        progress(1.0)
    est = _finish(s1, s2, n, (Q,))
    return Estimate((est.value + lobe).reshape(shape + (C,)), est.stderr.reshape(shape + (C,)))
