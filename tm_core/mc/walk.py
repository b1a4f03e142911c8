"""The vectorised position-free random walk behind ``tm_core.mc``.

Walk state
----------
Every walk is (component index ``c``, depth ``z`` inside a medium, travel direction ``w``, spectral
throughput ``beta``), held with its bookkeeping in :class:`Walks`. Each iteration applies one
event to every live walk: a surface interaction (reflection or refraction, sampled), or one free
flight inside a medium (a collision followed by HG scattering, or an escape to the neighbouring
component). ``c == -1`` means the walk left through the top. The live walks are kept sorted by
component (each component works on a contiguous slice), finished walks are dropped after every
event and new ones start when fewer than half of the pool remain; there is no per-walk Python
loop. The random numbers are counter-based (:mod:`tm_core.mc.keys`).

Spectral free flights
---------------------
Hero-channel spectral MIS over whole paths (Wilkie et al. 2014, "Hero wavelength spectral
sampling"; the balance heuristic over the channels): each walk draws a hero channel ``h``
uniformly and samples every free flight from ``sigma_t[h]``. Directions do not depend on the
channel, so the density of a path under channel ``j`` differs only by its free-flight factors;
the walk tracks ``r_j = log(p_j / p_h)`` and the per-channel throughput ``beta_c`` (surface
weights and single-scattering albedos ``sigma_s[c] / sigma_t[c]``). Channel ``c`` scores
``beta_c p_c / mean_j p_j = beta_c C exp(r_c - logsumexp(r))``: the estimate with the
channel-averaged path density, which is unbiased for every channel (also for channels with
sigma_t = 0) and bounded by ``C`` times the analog weight. (A per-event channel mixture is
unbiased too but its weights multiply along long paths and gave heavy-tailed, useless estimates
for channels with very different sigma_t.) Purely absorbing media are crossed deterministically
with the transmittance as weight.

Connections (BRDF estimates)
----------------------------
The exit side is a :class:`~tm_core.mc.layout.Chain`. A walk vertex that is not a delta event
(medium collision, rough interface, rough conductor, Lambertian base; the entry through a rough
top is done in :func:`tm_core.mc.brdf`) connects to the chain families of the regions it touches.
With a rough top the walk also evaluates the top BTDF towards ``wo`` whenever it reaches the top
from below; the two strategies are combined with the power heuristic on the pdf of the chain's
sampled exit direction and the pdf of the walk's last non-delta sample (pbrt-v4's
``LayeredBxDF``, generalised to N layers). With a smooth or absent top only the connection exists
(weight 1). The top reflection lobe is added outside the walk, deterministically.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tm_core.kernels.fresnel import fresnel_conductor_real, fresnel_dielectric
from tm_core.mc import kernels as K
from tm_core.mc.keys import DIM_RR, EV_HERO, uniforms
from tm_core.mc.layout import Chain, Layout, WalkComponent

__all__ = ["MAX_DEPTH", "Exit", "Starts", "WalkStats", "power_heuristic", "run_walks"]

#: Russian roulette is played after every event from event RR_DEPTH + 1 on, by walks whose largest
#: channel throughput is below RR_BETA; they survive with that throughput as probability (at least
#: RR_Q_MIN) and are reweighted by its inverse.
RR_DEPTH = 3
RR_BETA = 0.25
RR_Q_MIN = 1e-3
#: Largest number of events of one walk. Russian roulette ends absorbing walks long before; in
#: optically very thick, nearly lossless media (transport depth ~100) about 1% of the walks reach
#: it and are dropped, a downward bias (0.98392 exact vs 0.97716 +- 0.0011 for a lossless g = 0.5
#: slab of optical depth 200 over a mirror-like base); ``WalkStats.capped`` counts them.
MAX_DEPTH = 10_000


@dataclass
class WalkStats:
    """Counters of a run: walks, scattering events, seconds, and the walks dropped at
    ``MAX_DEPTH`` events (``capped``: their remaining contribution is lost, a downward bias)."""

    walks: int = 0
    events: int = 0
    seconds: float = 0.0
    capped: int = 0


class Starts(NamedTuple):
    """Initial states of the n walks of a run (row i: walk i)."""

    w: np.ndarray  # (n, 3) travel direction
    beta: np.ndarray  # (n, C) throughput
    c: np.ndarray  # (n,) component index
    z: np.ndarray  # (n,) depth inside that component (0 for surfaces)
    keys: np.ndarray  # (n,) uint64 random-number keys (tm_core.mc.keys.walk_keys)
    #: (n,) density of the first sampled direction (the entry through a rough top), else None.
    pdf: np.ndarray | None = None


class Exit(NamedTuple):
    """BRDF mode: the exit side the walks connect to."""

    chain: Chain
    rows: np.ndarray  # (n,) chain row of each walk
    wo: np.ndarray  # (n, 3) exit direction of each walk (for the top BTDF, rough top)


class Walks(NamedTuple):
    """The live walks, sorted by component (row i of every array belongs to one walk)."""

    w: np.ndarray  # (m, 3) travel direction
    beta: np.ndarray  # (m, C) throughput
    c: np.ndarray  # (m,) int16 component index (-1: left through the top)
    z: np.ndarray  # (m,) depth inside the current medium, from its top
    depth: np.ndarray  # (m,) int32 number of events so far
    wid: np.ndarray  # (m,) int64 walk index into the run's arrays
    hero: np.ndarray  # (m,) int64 hero channel (0 without spectral MIS)
    r_log: np.ndarray  # (m, C) log(p_j / p_hero) of the free-flight densities of the path
    ew: np.ndarray  # (m, C) spectral-MIS factor p_c / mean_j p_j derived from r_log
    pdf_last: np.ndarray  # (m,) density of the last non-delta sample (BRDF mode)

    def take(self, rows: np.ndarray) -> Walks:
        """The walks at ``rows``, in that order (copies)."""
        return Walks(*(np.take(a, rows, axis=0) for a in self))


@dataclass(frozen=True, slots=True)
class _Run:
    """What every event of a run reads: the layout, the walks' keys, the per-walk result."""

    lay: Layout
    keys: np.ndarray  # (n,) uint64
    acc: np.ndarray  # (n, C) per-walk contribution, accumulated in place
    spectral: bool  # hero-channel MIS is on (C > 1 and some medium scatters)
    exit: Exit | None  # BRDF mode
    z_from_below: list[float]  # depth at which a walk enters component k from below

    def eff(self, S: Walks, rows: slice | np.ndarray) -> np.ndarray:
        """Effective throughput (throughput times the spectral-MIS factor) of ``rows``."""
        return S.beta[rows] * S.ew[rows] if self.spectral else S.beta[rows]

    def mis(self, rows: np.ndarray, p_b: np.ndarray) -> np.ndarray:
        """Weight of a connection to chain rows ``rows`` against the walk's own sample (p_b)."""
        assert self.exit is not None
        if not self.lay.rough_top:
            return np.ones(len(rows))
        assert self.exit.chain.pdf is not None
        return power_heuristic(self.exit.chain.pdf[rows], p_b)

    def move(self, S: Walks, rows: slice | np.ndarray, k: int, down: np.ndarray) -> None:
        """Walks ``rows`` leave component k downwards (``down``) or upwards."""
        S.c[rows] = np.where(down, k + 1, k - 1)
        S.z[rows] = np.where(down, 0.0, self.z_from_below[k - 1] if k > 0 else 0.0)


def power_heuristic(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Power-heuristic weight of strategy a: pa^2 / (pa^2 + pb^2) (1 where both vanish)."""
    a2, b2 = pa * pa, pb * pb
    s = a2 + b2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > 0, a2 / s, 1.0)


def _rowmax(a: np.ndarray) -> np.ndarray:
    """Largest entry of each row of ``a`` (n, C) (a loop over the few channels: faster than
    ``a.max(axis=1)`` on (n, 3) arrays)."""
    m = a[:, 0]
    for j in range(1, a.shape[1]):
        m = np.maximum(m, a[:, j])
    return m


def _spectral_scale(r_log: np.ndarray) -> np.ndarray:
    """Spectral-MIS factor p_c / mean_j p_j = C exp(r_c - logsumexp(r)), (n, C)."""
    C = r_log.shape[-1]
    m = _rowmax(r_log)  # r_hero = 0, so m >= 0 is finite
    e = np.exp(r_log - m[:, None])
    s = e[:, 0].copy()
    for j in range(1, C):
        s += e[:, j]
    return e * (C / s)[:, None]


# --------------------------------------------------------------------------------------------
# media: free flight, escape, collision
# --------------------------------------------------------------------------------------------
def _medium_event(run: _Run, S: Walks, k: int, a: int, b: int) -> int:
    """One free flight of the walks a..b-1 in medium k; returns how many only crossed it."""
    cp = run.lay.comps[k]
    sl = slice(a, b)
    zs, wz = S.z[sl], S.w[sl, 2]
    down = wz < 0
    t_b = np.where(down, cp.thickness - zs, zs) / np.maximum(np.abs(wz), K.TINY)
    if cp.mode != "scatter":
        if cp.mode == "absorb":
            S.beta[sl] *= np.exp(-cp.sigma_t * t_b[:, None])
        run.move(S, sl, k, down)
        return b - a
    u = uniforms(run.keys[S.wid[sl]], S.depth[sl], 3)
    sh = cp.sigma_t[S.hero[sl]] if run.spectral else np.full(b - a, cp.sigma_t[0])
    with np.errstate(divide="ignore"):
        t = -np.log1p(-u[:, 0]) / sh
    coll = t < t_b
    ie = np.flatnonzero(~coll)
    if ie.size:
        run.move(S, a + ie, k, down[ie])
    if run.spectral:
        _spectral_update(cp, S, sl, coll, t, t_b, sh)
    ic = np.flatnonzero(coll)
    if ic.size:
        _collide(run, S, k, a + ic, t[ic], u[ic, 1:])
    return ie.size


def _spectral_update(cp: WalkComponent, S: Walks, sl: slice, coll: np.ndarray, t: np.ndarray,
                     t_b: np.ndarray, sh: np.ndarray) -> None:
    """Hero-channel MIS: the free-flight density ratios of the flights just sampled in ``sl``
    (transmittance to ``t_b`` for escapes, density at ``t`` for collisions) and the new factor."""
    rs = S.r_log[sl]
    t_ev = np.where(coll, t, t_b)
    rs -= (cp.sigma_t[None, :] - sh[:, None]) * t_ev[:, None]
    ic = np.flatnonzero(coll)
    if ic.size:
        with np.errstate(divide="ignore"):
            rs[ic] += np.log(cp.sigma_t[None, :] / sh[ic, None])
    S.ew[sl] = _spectral_scale(rs)


def _collide(run: _Run, S: Walks, k: int, gi: np.ndarray, t: np.ndarray, u: np.ndarray) -> None:
    """Walks ``gi`` collide in medium k after a flight of length ``t``: albedo, new depth,
    connections to the chain, HG scattering with the uniforms ``u`` (m, 2)."""
    cp = run.lay.comps[k]
    S.beta[gi] *= cp.albedo
    wc = S.w[gi]
    zc = np.clip(S.z[gi] - t * wc[:, 2], 0.0, cp.thickness)
    S.z[gi] = zc
    if run.exit is not None:
        _connect_medium(run, S, cp, gi, wc, zc)
    wn = K.hg_scatter(wc, cp.g, u[:, 0], u[:, 1])
    if run.exit is not None:
        S.pdf_last[gi] = K.phase_eval(wc, wn, cp.g)
    S.w[gi] = wn


def _connect_medium(run: _Run, S: Walks, cp: WalkComponent, gi: np.ndarray, wc: np.ndarray,
                    zc: np.ndarray) -> None:
    """Connections of the collisions ``gi`` at depth ``zc`` to both chain families of the
    region, through the optical depth between the collision and the region's boundary."""
    assert run.exit is not None
    ch = run.exit.chain
    ci = run.exit.rows[S.wid[gi]]
    r = cp.region
    contrib = np.zeros((gi.size, run.lay.n_channels))
    for up in (True, False):
        ph = K.phase_eval(wc, ch.away(r, ci, up), cp.g)
        mu = ch.mu[ci, r][:, None]
        if up:
            od = cp.od_top + cp.sigma_t * zc[:, None]
            fam = ch.D[ci, r]
        else:
            od = cp.od_bot + cp.sigma_t * (cp.thickness - zc[:, None])
            fam = ch.U[ci, r]
        contrib += (ph * run.mis(ci, ph))[:, None] * fam * np.exp(-od / mu)
    run.acc[S.wid[gi]] += run.eff(S, gi) * contrib


# --------------------------------------------------------------------------------------------
# surfaces
# --------------------------------------------------------------------------------------------
def _interface_event(run: _Run, S: Walks, k: int, a: int, b: int) -> int:
    """Reflection or refraction of the walks a..b-1 at dielectric interface k."""
    cp = run.lay.comps[k]
    sl = slice(a, b)
    ws = S.w[sl]
    if run.exit is not None and not cp.smooth:
        _connect_interface(run, S, k, sl)
    u = uniforms(run.keys[S.wid[sl]], S.depth[sl], 3)
    if cp.smooth:
        from_above = ws[:, 2] < 0
        n_from = np.where(from_above, cp.n_above, cp.n_below)
        n_to = np.where(from_above, cp.n_below, cp.n_above)
        fr = fresnel_dielectric(np.abs(ws[:, 2]), n_to / n_from)
        refl = u[:, 0] < fr
        wt, _ = K.smooth_refract(ws, n_from / n_to)
        wn = np.where(refl[:, None], ws * K.FLIP_Z, wt)
    else:
        wn, wgt, pdf, _ = K.dielectric_sample(ws, cp.n_above, cp.n_below, cp.alpha,
                                              u[:, 0], u[:, 1], u[:, 2],
                                              need_pdf=run.exit is not None)
        S.beta[sl] *= wgt[:, None]
        if pdf is not None:
            S.pdf_last[sl] = pdf
    _leave_surface(run, S, k, sl, wn)
    return 0


def _connect_interface(run: _Run, S: Walks, k: int, sl: slice) -> None:
    """Connections of the walks ``sl`` at rough interface k: to the chain families of the regions
    on both sides and, at the top reached from below, the top BTDF towards ``wo``."""
    assert run.exit is not None
    cp = run.lay.comps[k]
    ch = run.exit.chain
    ci = run.exit.rows[S.wid[sl]]
    x = -S.w[sl]
    contrib = np.zeros((len(x), run.lay.n_channels))
    if k == 0:
        from_above = S.w[sl, 2] < 0
        wo_s = run.exit.wo[S.wid[sl]]
        fb, _, _ = K.dielectric_eval(x, wo_s, cp.n_above, cp.n_below, cp.alpha)
        pa = K.dielectric_trans_pdf(wo_s, x, cp.n_above, cp.n_below, cp.alpha)
        wb = power_heuristic(S.pdf_last[sl], pa)
        contrib += np.where(from_above, 0.0, fb * wb)[:, None]
    for r, up in ((cp.above, True), (cp.below, False)):
        if r < 0 or r >= run.lay.n_regions:
            continue
        f, pb, _ = K.dielectric_eval(x, ch.away(r, ci, up), cp.n_above, cp.n_below, cp.alpha)
        fam = ch.D[ci, r] if up else ch.U[ci, r]
        contrib += (f * ch.mu[ci, r] * run.mis(ci, pb))[:, None] * fam * ch.tau[ci, r]
    run.acc[S.wid[sl]] += run.eff(S, sl) * contrib


def _conductor_event(run: _Run, S: Walks, k: int, a: int, b: int) -> int:
    """Reflection of the walks a..b-1 at the conductor base k."""
    cp = run.lay.comps[k]
    sl = slice(a, b)
    ws = S.w[sl]
    if run.exit is not None and not cp.smooth:
        ci, out = _base_connection(run, S, cp, sl)
        f, pb = K.conductor_eval(-ws, out, cp.eta, cp.kappa, cp.alpha)
        _score_base(run, S, cp, sl, ci, f, run.exit.chain.mu[ci, cp.above] * run.mis(ci, pb))
    if cp.smooth:
        wn = ws * K.FLIP_Z
        S.beta[sl] *= fresnel_conductor_real(np.abs(ws[:, 2:3]), cp.eta, cp.kappa)
    else:
        u = uniforms(run.keys[S.wid[sl]], S.depth[sl], 2)
        wn, wgt, pdf = K.conductor_sample(ws, cp.eta, cp.kappa, cp.alpha, u[:, 0], u[:, 1])
        S.beta[sl] *= wgt
        if run.exit is not None:
            S.pdf_last[sl] = pdf
    _leave_surface(run, S, k, sl, wn)
    return 0


def _diffuse_event(run: _Run, S: Walks, k: int, a: int, b: int) -> int:
    """Lambertian reflection of the walks a..b-1 at the diffuse base k."""
    cp = run.lay.comps[k]
    sl = slice(a, b)
    if run.exit is not None:
        ci, out = _base_connection(run, S, cp, sl)
        f, pb = K.diffuse_eval(out)
        _score_base(run, S, cp, sl, ci, cp.albedo,
                    f * run.exit.chain.mu[ci, cp.above] * run.mis(ci, pb))
    u = uniforms(run.keys[S.wid[sl]], S.depth[sl], 2)
    wn, pdf = K.diffuse_sample(u[:, 0], u[:, 1])
    S.beta[sl] *= cp.albedo
    if run.exit is not None:
        S.pdf_last[sl] = pdf
    _leave_surface(run, S, k, sl, wn)
    return 0


def _base_connection(run: _Run, S: Walks, cp: WalkComponent,
                     sl: slice) -> tuple[np.ndarray, np.ndarray]:
    """Chain rows of the walks ``sl`` at the base and the directions up into their chains."""
    assert run.exit is not None
    ci = run.exit.rows[S.wid[sl]]
    return ci, run.exit.chain.away(cp.above, ci, True)


def _score_base(run: _Run, S: Walks, cp: WalkComponent, sl: slice, ci: np.ndarray,
                f_c: np.ndarray, f_w: np.ndarray) -> None:
    """Add the connection of the base to the down family of the region above: the base's
    spectral factor ``f_c`` ((m, C) or (C,)) times the per-walk factor ``f_w`` (m,)."""
    assert run.exit is not None
    ch = run.exit.chain
    r = cp.above
    run.acc[S.wid[sl]] += run.eff(S, sl) * f_c * f_w[:, None] * ch.D[ci, r] * ch.tau[ci, r]


def _leave_surface(run: _Run, S: Walks, k: int, sl: slice, wn: np.ndarray) -> None:
    S.w[sl] = wn
    run.move(S, sl, k, wn[:, 2] < 0)


# --------------------------------------------------------------------------------------------
# after every event: scores of the walks that left, Russian roulette, the pool
# --------------------------------------------------------------------------------------------
def _score_exits(run: _Run, S: Walks) -> None:
    """Albedo mode: walks that left through the top score their effective throughput."""
    ix = np.flatnonzero(S.c < 0)
    if ix.size:
        gain = np.take(S.beta, ix, axis=0)
        if run.spectral:
            gain *= np.take(S.ew, ix, axis=0)
        run.acc[np.take(S.wid, ix)] += gain


def _survivors(run: _Run, S: Walks) -> tuple[np.ndarray, int]:
    """Rows of the walks that go on (Russian roulette on the largest channel of the effective
    throughput; the event cap) and the number of walks dropped at the cap."""
    mb = _rowmax(S.beta * S.ew) if run.spectral else _rowmax(S.beta)
    alive = (mb > 0) & (S.c >= 0) & (S.c < len(run.lay.comps))
    rr = np.flatnonzero(alive & (S.depth > RR_DEPTH) & (mb < RR_BETA))
    if rr.size:
        q = np.maximum(mb[rr], RR_Q_MIN)  # survival probability
        surv = uniforms(run.keys[S.wid[rr]], S.depth[rr], 1, DIM_RR)[:, 0] < q
        S.beta[rr[surv]] /= q[surv][:, None]
        alive[rr[~surv]] = False
    capped = int(np.count_nonzero(alive & (S.depth >= MAX_DEPTH)))
    alive &= S.depth < MAX_DEPTH
    return np.flatnonzero(alive), capped


def _start(run: _Run, starts: Starts, lo: int, hi: int) -> Walks:
    """The walks lo..hi-1 as they start; each draws its hero channel."""
    m, C = hi - lo, run.lay.n_channels
    if run.spectral:
        hero = np.minimum((uniforms(run.keys[lo:hi], EV_HERO, 1)[:, 0] * C).astype(np.int64), C - 1)
    else:
        hero = np.zeros(m, dtype=np.int64)
    return Walks(w=starts.w[lo:hi], beta=starts.beta[lo:hi], c=starts.c[lo:hi].astype(np.int16),
                 z=starts.z[lo:hi], depth=np.zeros(m, dtype=np.int32),
                 wid=np.arange(lo, hi, dtype=np.int64), hero=hero, r_log=np.zeros((m, C)),
                 ew=np.ones((m, C)),
                 pdf_last=np.zeros(m) if starts.pdf is None else starts.pdf[lo:hi])


def _by_component(S: Walks, n_comps: int, keep: np.ndarray | None = None) -> Walks:
    """The walks ``keep`` (all if None), ordered by component."""
    cc = S.c if keep is None else S.c[keep]
    order = np.concatenate([np.flatnonzero(cc == k) for k in range(n_comps)])
    if keep is not None:
        order = keep[order]
    return S.take(order)


_EVENTS: dict[str, Callable[[_Run, Walks, int, int, int], int]] = {
    "medium": _medium_event,
    "iface": _interface_event,
    "conductor": _conductor_event,
    "diffuse": _diffuse_event,
}


def run_walks(
    lay: Layout,
    starts: Starts,
    exit_side: Exit | None = None,
    progress: Callable[[float], None] | None = None,
    stats: WalkStats | None = None,
    pool: int | None = None,
) -> np.ndarray:
    """Run walks to completion; returns the per-walk contribution (n, C).

    Albedo mode (``exit_side`` None): the contribution is the effective throughput of the walks
    that leave through the top. BRDF mode: the sum of the chain connections (and, with a rough
    top, of the top BTDF evaluations towards ``exit_side.wo``); leaving walks contribute nothing.
    With a rough top ``starts.pdf`` (the density of the entry sample) is required: it is the MIS
    weight's density of a top evaluation that follows only delta events.

    At most ``pool`` walks (default: all) are live at once: whenever fewer than half remain, the
    next ones start, so long walks do not leave the engine iterating over a handful of arrays.
    ``progress`` is called with the fraction of finished walks, in steps of at least 0.02.
    """
    n_tot, C = len(starts.w), lay.n_channels
    comps = lay.comps
    if exit_side is not None and lay.rough_top and starts.pdf is None:
        raise ValueError("starts.pdf: required for BRDF walks under a rough top")
    run = _Run(lay=lay, keys=starts.keys, acc=np.zeros((n_tot, C)),
               spectral=C > 1 and any(cp.kind == "medium" and cp.mode == "scatter"
                                      for cp in comps),
               exit=exit_side, z_from_below=[cp.thickness if cp.kind == "medium" else 0.0
                                        for cp in comps])
    handlers = [_EVENTS[cp.kind] for cp in comps]
    pool = max(1, int(pool)) if pool else n_tot
    started = min(pool, n_tot)
    S = _by_component(_start(run, starts, 0, started), len(comps))
    events = capped = 0
    last_report = -1.0
    while len(S.w):
        bounds = np.concatenate([[0], np.cumsum(np.bincount(S.c, minlength=len(comps)))])
        events += len(S.w)
        for k, event in enumerate(handlers):
            a, b = int(bounds[k]), int(bounds[k + 1])
            if a < b:
                events -= event(run, S, k, a, b)  # a crossing is not a scattering event
        if exit_side is None:
            _score_exits(run, S)
        S.depth[:] += 1
        keep, n_capped = _survivors(run, S)
        capped += n_capped
        if keep.size < pool // 2 and started < n_tot:
            hi = min(n_tot, started + pool - keep.size)
            new = _start(run, starts, started, hi)
            started = hi
            S = _by_component(Walks(*(np.concatenate([np.take(v, keep, axis=0), nv])
                                      for v, nv in zip(S, new, strict=True))), len(comps))
        else:
            S = _by_component(S, len(comps), keep)
        if progress is not None and (started - len(S.w)) / n_tot - last_report >= 0.02:
            last_report = (started - len(S.w)) / n_tot
            progress(last_report)
    if stats is not None:
        stats.walks += n_tot
        stats.events += events
        stats.capped += capped
    return run.acc
