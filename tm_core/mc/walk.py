"""The vectorised position-free random walk behind ``tm_core.mc`` (layout, exit chain, engine).

Layout
------
The stack is resolved into non-null components (index-matched interfaces and zero-thickness media
are dropped) and grouped into *regions*: the runs of media between two consecutive surfaces. The
top surface is the first dielectric when the stack starts with one; otherwise the media sit
directly under the ambient (an index-matched, invisible top). Region ``r`` lies below surface
``r`` and above surface ``r + 1``; the last surface is the base.

Walk state
----------
Every walk is (component index ``c``, depth ``z`` inside a medium, travel direction ``w``, spectral
throughput ``beta``). Each iteration applies one event to every live walk: a surface interaction
(reflection or refraction, sampled), or one free flight inside a medium (a collision followed by
HG scattering, or an escape to the neighbouring component). ``c == -1`` means the walk left
through the top. The live walks are kept sorted by component (each component works on a
contiguous slice), finished walks are dropped after every event and new ones start when fewer
than half of the pool remain; there is no per-walk Python loop.

Random numbers
--------------
Counter-based: every uniform is a splitmix64 hash of (walk key, event number, dimension), and a
walk's key hashes the seed, its direction's float bits and its index. A walk's random sequence is
therefore fixed by the key alone, whatever else is in the batch or the pool.

Spectral free flights
---------------------
Hero-channel spectral MIS over whole paths (Wilkie et al. 2014; the balance heuristic over the
channels): each walk draws a hero channel ``h`` uniformly and samples every free flight from
``sigma_t[h]``. Directions do not depend on the channel, so the density of a path under channel
``j`` differs only by its free-flight factors; the walk tracks ``r_j = log(p_j / p_h)`` and the
per-channel throughput ``beta_c`` (surface weights and single-scattering albedos
``sigma_s[c] / sigma_t[c]``). Channel ``c`` scores ``beta_c p_c / mean_j p_j
= beta_c C exp(r_c - logsumexp(r))``: the estimate with the channel-averaged path density, which
is unbiased for every channel (also for channels with sigma_t = 0) and bounded by ``C`` times the
analog weight. (A per-event channel mixture is unbiased too but its weights multiply along long
paths and gave heavy-tailed, useless estimates for channels with very different sigma_t.)
Purely absorbing media are crossed deterministically with the transmittance as weight.

Exit chain (BRDF estimates)
---------------------------
For ``f(wi, wo)`` the walk starts from ``wi``; the exit side is summarised by a *chain*: the
importance arriving from ``wo``, refracted into region 0 (sampled with the GGX transmission of a
rough top, deterministic for a smooth or absent top) and then propagated through every delta
event below it (smooth interfaces, a smooth conductor, media crossed without collision). Smooth
events keep the horizontal direction, so in region ``r`` the chain travels only along
``d_r = (h_r, -mu_r)`` (down) and its mirror (up); the sums over all delta sequences, ``D_r`` (down,
at the top of region r) and ``U_r`` (up, at its bottom), solve a 2R x 2R linear system exactly:
no chain length cap, no Russian roulette on that side.
A walk vertex that is not a delta event (medium collision, rough interface, including the entry
through a rough top (done in ``tm_core.mc.brdf``), rough conductor, Lambertian base) connects to
the chain families of the regions it touches. With
a rough top the walk also evaluates the top BTDF towards ``wo`` whenever it reaches the top from
below; the two strategies are combined with the power heuristic on the pdf of the chain's sampled
exit direction and the pdf of the walk's last non-delta sample (pbrt-v4 LayeredBxDF, generalised
to N layers). With a smooth or absent top only the connection exists (weight 1). The top
reflection lobe is added outside the walk, deterministically.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tm_core.mc import kernels as K
from tm_core.kernels.fresnel import fresnel_dielectric
from tm_core.stack import Stack

#: Dielectric and conductor roughness below which the surface is a delta (pbrt-v4's threshold).
SMOOTH_ALPHA = 1e-3
#: Russian roulette starts after this many events, on walks whose max throughput is below RR_BETA.
RR_DEPTH = 3
RR_BETA = 0.25
#: Largest number of events of one walk. Russian roulette ends absorbing walks long before; in
#: optically very thick, nearly lossless media (transport depth ~100) about 1% of the walks reach
#: it and are dropped, a downward bias (0.98392 exact vs 0.97716 +- 0.0011 for a lossless g = 0.5
#: slab of optical depth 200 over a mirror-like base); ``WalkStats.capped`` counts them.
MAX_DEPTH = 10_000


@dataclass
class _Comp:
    kind: str  # "iface", "medium", "conductor", "diffuse"
    n_above: float = 1.0
    n_below: float = 1.0
    alpha: float = 0.0
    smooth: bool = True
    # medium
    thickness: float = 0.0
    sigma_s: np.ndarray = field(default_factory=lambda: np.zeros(1))
    sigma_t: np.ndarray = field(default_factory=lambda: np.zeros(1))
    g: float = 0.0
    mode: str = "scatter"  # "scatter" | "absorb" | "vacuum"
    region: int = 0
    # optical depths from the region top to the medium top, and from the medium bottom down
    od_top: np.ndarray = field(default_factory=lambda: np.zeros(1))
    od_bot: np.ndarray = field(default_factory=lambda: np.zeros(1))
    # surfaces: region above (-1: the ambient) and below (R: none, for the base)
    above: int = -1
    below: int = 0
    # base
    eta: np.ndarray = field(default_factory=lambda: np.ones(1))
    kappa: np.ndarray = field(default_factory=lambda: np.zeros(1))
    albedo: np.ndarray = field(default_factory=lambda: np.zeros(1))


@dataclass
class Layout:
    """The walk's view of a stack (see the module docstring)."""

    comps: list[_Comp]
    n_channels: int
    n_ambient: float
    region_n: np.ndarray  # (R,) index of each region
    region_od: np.ndarray  # (R, C) total optical depth of each region
    surfaces: list[int | None]  # component index of surface r (None: invisible top), len R + 1
    top: _Comp | None  # the top dielectric, None if the stack starts with a medium

    @property
    def n_regions(self) -> int:
        return len(self.region_n)

    @property
    def rough_top(self) -> bool:
        return self.top is not None and not self.top.smooth


def build_layout(stack: Stack) -> Layout:
    """Resolve a stack into non-null components and regions."""
    C = stack.n_channels
    comps: list[_Comp] = []
    for comp in stack.components():
        if comp.is_null:
            continue
        if comp.kind == "interface":
            comps.append(_Comp("iface", n_above=comp.n_above, n_below=comp.n_below,
                               alpha=comp.alpha, smooth=comp.alpha < SMOOTH_ALPHA))
        elif comp.kind == "medium":
            ss = np.asarray(comp.sigma_s, dtype=float)
            st = ss + np.asarray(comp.sigma_a, dtype=float)
            mode = ("vacuum" if not np.any(st > 0)
                    else "absorb" if not np.any(ss > 0) else "scatter")
            alb = np.divide(ss, st, out=np.zeros_like(st), where=st > 0)
            comps.append(_Comp("medium", n_above=comp.n_above, n_below=comp.n_above,
                               thickness=comp.thickness, sigma_s=ss, sigma_t=st, g=comp.g,
                               mode=mode, albedo=alb))
        elif comp.kind == "conductor":
            comps.append(_Comp("conductor", n_above=comp.n_above, alpha=comp.alpha,
                               smooth=comp.alpha < SMOOTH_ALPHA,
                               eta=np.asarray(comp.eta, dtype=float),
                               kappa=np.asarray(comp.kappa, dtype=float)))
        else:
            comps.append(_Comp("diffuse", n_above=comp.n_above, smooth=False,
                               albedo=np.asarray(comp.albedo, dtype=float)))
    top = comps[0] if comps[0].kind == "iface" else None
    surfaces: list[int | None] = [0 if top is not None else None]
    region_n: list[float] = [comps[0].n_below if top is not None else stack.ambient_ior]
    region_od: list[np.ndarray] = [np.zeros(C)]
    r = 0
    for i, cp in enumerate(comps):
        if cp.kind == "medium":
            cp.region = r
            cp.od_top = region_od[r].copy()
            region_od[r] = region_od[r] + cp.sigma_t * cp.thickness
        elif i == 0 and top is not None:
            cp.above, cp.below = -1, 0
        else:
            cp.above = r
            surfaces.append(i)
            if cp.kind == "iface":
                cp.below = r + 1
                r += 1
                region_n.append(cp.n_below)
                region_od.append(np.zeros(C))
            else:
                cp.below = r + 1
    for cp in comps:
        if cp.kind == "medium":
            cp.od_bot = region_od[cp.region] - cp.od_top - cp.sigma_t * cp.thickness
    return Layout(comps, C, stack.ambient_ior, np.asarray(region_n), np.asarray(region_od),
                  surfaces, top)


# --------------------------------------------------------------------------------------------
# exit chain
# --------------------------------------------------------------------------------------------
@dataclass
class Chain:
    """Chain families per region for a batch of K chains (see the module docstring)."""

    hvec: np.ndarray  # (K, R, 2) horizontal part of the downward chain travel direction
    mu: np.ndarray  # (K, R) its |cos|
    D: np.ndarray  # (K, R, C) at the top of region r, travelling down
    U: np.ndarray  # (K, R, C) at the bottom of region r, travelling up
    tau: np.ndarray  # (K, R, C) transmittance across region r along the chain direction
    pdf: np.ndarray | None  # (K,) density of the sampled exit direction (rough top) or None


def build_chain(lay: Layout, h0: np.ndarray, d_init: np.ndarray, pdf: np.ndarray | None) -> Chain:
    """Solve the delta-event sums for chains entering region 0 with horizontal travel ``h0``.

    Parameters
    ----------
    h0 : (K, 2) horizontal component of the chain's travel direction in region 0
    d_init : (K, C) chain weight entering region 0 (0 for failed samples)
    pdf : (K,) or None, density of the sampled region-0 direction (rough top)
    """
    R, C = lay.n_regions, lay.n_channels
    Kn = len(h0)
    n_r = lay.region_n
    s0 = np.sqrt(np.sum(h0 * h0, axis=-1))
    s = s0[:, None] * n_r[0] / n_r[None, :]  # (K, R) sin of the chain direction per region
    reach = np.logical_and.accumulate(s < 1.0 - 1e-12, axis=1)
    mu = np.where(reach, np.sqrt(np.maximum(1.0 - s * s, 0.0)), 1.0)
    hvec = h0[:, None, :] * (n_r[0] / n_r)[None, :, None]
    tau = np.where(reach[..., None], np.exp(-lay.region_od[None] / mu[..., None]), 0.0)
    A = np.zeros((Kn, C, 2 * R, 2 * R))
    b = np.zeros((Kn, C, 2 * R))
    b[:, :, 0] = np.where(reach[:, :1], d_init, 0.0)
    iD = lambda r: r  # noqa: E731
    iU = lambda r: R + r  # noqa: E731
    top = lay.top
    if top is not None and top.smooth:
        f_top = fresnel_dielectric(mu[:, 0], lay.n_ambient / n_r[0])
        A[:, :, iD(0), iU(0)] = f_top[:, None] * tau[:, 0]
    for k in range(1, R):
        cp = lay.comps[lay.surfaces[k]]
        if not cp.smooth:
            continue
        ok = reach[:, k]
        f = fresnel_dielectric(mu[:, k - 1], n_r[k] / n_r[k - 1])
        t_dn = np.where(ok, (1 - f) * (n_r[k - 1] / n_r[k]) ** 2 * mu[:, k - 1] / mu[:, k], 0.0)
        t_up = np.where(ok, (1 - f) * (n_r[k] / n_r[k - 1]) ** 2 * mu[:, k] / mu[:, k - 1], 0.0)
        fr = np.where(ok, f, 0.0)
        A[:, :, iD(k), iD(k - 1)] = t_dn[:, None] * tau[:, k - 1]
        A[:, :, iD(k), iU(k)] = fr[:, None] * tau[:, k]
        A[:, :, iU(k - 1), iD(k - 1)] = f[:, None] * tau[:, k - 1]
        A[:, :, iU(k - 1), iU(k)] = t_up[:, None] * tau[:, k]
    base = lay.comps[-1]
    if base.kind == "conductor" and base.smooth:
        fb = K.conductor_fresnel(mu[:, R - 1][:, None], base.eta, base.kappa)
        A[:, :, iU(R - 1), iD(R - 1)] = np.where(reach[:, R - 1:R], fb, 0.0) * tau[:, R - 1]
    M = np.eye(2 * R) - A
    x = np.linalg.solve(M, b[..., None])[..., 0]  # (K, C, 2R)
    x = np.where(np.isfinite(x), np.maximum(x, 0.0), 0.0)
    D = np.moveaxis(x[..., :R], 1, 2)
    U = np.moveaxis(x[..., R:], 1, 2)
    return Chain(hvec, mu, D, U, tau, pdf)


# --------------------------------------------------------------------------------------------
# engine
# --------------------------------------------------------------------------------------------
@dataclass
class WalkStats:
    """Counters of a run: walks, scattering events, seconds, and the walks dropped at
    ``MAX_DEPTH`` events (``capped``: their remaining contribution is lost, a downward bias)."""

    walks: int = 0
    events: int = 0
    seconds: float = 0.0
    capped: int = 0


def _power(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Power-heuristic weight of strategy a: pa^2 / (pa^2 + pb^2) (1 where both vanish)."""
    a2, b2 = pa * pa, pb * pb
    s = a2 + b2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > 0, a2 / s, 1.0)


# --------------------------------------------------------------------------------------------
# counter-based random numbers
# --------------------------------------------------------------------------------------------
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def mix64(z: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser (a bijective 64-bit hash), on uint64 arrays (wrapping)."""
    z = np.array(z, dtype=np.uint64, ndmin=1)  # arrays wrap silently; numpy scalars would warn
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def walk_keys(seed: int, query_key: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per-walk 64-bit keys from the seed, the walk's query (direction) key and its index."""
    s = mix64(np.array([int(seed) % (1 << 64)], dtype=np.uint64) + _GOLDEN)
    return mix64(mix64(s ^ query_key) + (index.astype(np.uint64) + np.uint64(1)) * _GOLDEN)


def direction_key(*arrays: np.ndarray) -> np.ndarray:
    """A 64-bit key per row from the float64 bits of the given (Q, ...) arrays."""
    k = np.zeros(len(arrays[0]), dtype=np.uint64)
    for a in arrays:
        bits = np.ascontiguousarray(a, dtype=np.float64).reshape(len(a), -1).view(np.uint64)
        for j in range(bits.shape[1]):
            k = mix64(k ^ bits[:, j] + _GOLDEN)
    return k


def uniforms(keys: np.ndarray, event: np.ndarray | int, k: int, dim0: int = 0) -> np.ndarray:
    """(m, k) uniforms in [0, 1) for walks with ``keys`` (m,) at event number ``event``.

    A counter-based generator: the numbers are a hash of (walk key, event, dimension), so every
    walk's random sequence is fixed by its key alone, whatever else is in the batch.
    """
    ev = np.array(event, dtype=np.int64, ndmin=1).astype(np.uint64)
    base = mix64(keys ^ mix64((ev + np.uint64(0x632BE59BD9B4E019)) * _GOLDEN))
    dims = (np.arange(dim0 + 1, dim0 + k + 1, dtype=np.uint64) * _GOLDEN)
    z = mix64(base[:, None] + dims[None, :])
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


#: Event numbers of the samples drawn before the walk starts (the walk's events are 0, 1, ...).
EV_HERO, EV_ENTRY, EV_CHAIN = -1, -2, -3
#: Dimension of the Russian-roulette number within an event (the event itself uses 0..2).
DIM_RR = 7


def _spectral_scale(r_log: np.ndarray) -> np.ndarray:
    """Spectral-MIS factor p_c / mean_j p_j = C exp(r_c - logsumexp(r)), (n, C)."""
    C = r_log.shape[-1]
    m = r_log[:, 0]
    for j in range(1, C):
        m = np.maximum(m, r_log[:, j])  # r_hero = 0, so m >= 0 is finite
    e = np.exp(r_log - m[:, None])
    s = e[:, 0].copy()
    for j in range(1, C):
        s += e[:, j]
    return e * (C / s)[:, None]


def _rowmax(a: np.ndarray) -> np.ndarray:
    m = a[:, 0]
    for j in range(1, a.shape[1]):
        m = np.maximum(m, a[:, j])
    return m


def run_walks(
    lay: Layout,
    w0: np.ndarray,
    beta0: np.ndarray,
    c0: np.ndarray,
    z0: np.ndarray,
    keys: np.ndarray,
    chain: Chain | None = None,
    chain_idx: np.ndarray | None = None,
    wo: np.ndarray | None = None,
    pdf0: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
    stats: WalkStats | None = None,
    pool: int | None = None,
) -> np.ndarray:
    """Run walks to completion; returns the per-walk contribution (n, C).

    Albedo mode (``chain is None``): the contribution is the throughput of walks leaving through
    the top. BRDF mode: the sum of the chain connections (and, with a rough top, of the BTDF
    evaluations towards ``wo``, which is (n, 3) per walk); leaving walks contribute nothing.
    ``pdf0`` (n,) is the density of the walks' first sampled direction (the entry through a rough
    top), used by the MIS weight of a top evaluation that follows only delta events.

    The live walks are kept sorted by component, so that every component works on a contiguous
    slice (views); finished walks are dropped when the arrays are re-sorted after each event. At
    most ``pool`` walks (default: all) are live at once: whenever fewer than half remain, the next
    ones start, so long walks do not leave the engine iterating over a handful of arrays.
    """
    n_tot, C = len(w0), lay.n_channels
    acc = np.zeros((n_tot, C))
    nee = chain is not None
    comps = lay.comps
    ncomp = len(comps)
    spectral = C > 1 and any(cp.kind == "medium" and cp.mode == "scatter" for cp in comps)
    take = np.take
    # state, sorted by component
    pool = max(1, int(pool)) if pool else n_tot

    def activate(lo: int, hi: int) -> dict[str, np.ndarray]:
        """Initial state of walks lo..hi-1; each draws its hero channel when it starts."""
        m = hi - lo
        return {
            "w": w0[lo:hi], "beta": beta0[lo:hi], "c": c0[lo:hi].astype(np.int16),
            "z": z0[lo:hi], "depth": np.zeros(m, dtype=np.int32),
            "wid": np.arange(lo, hi, dtype=np.int64),
            # hero channel, log ratios r_j = log(p_j / p_hero) of the free-flight densities and
            # the spectral-MIS factor ew = p_c / mean_j p_j derived from them
            "hero": (np.minimum((uniforms(keys[lo:hi], EV_HERO, 1)[:, 0] * C).astype(np.int64),
                                C - 1) if spectral else np.zeros(m, dtype=np.int64)),
            "r_log": np.zeros((m, C)), "ew": np.ones((m, C)),
            "pdf_last": np.zeros(m) if pdf0 is None else pdf0[lo:hi],
            "fresh": np.full(m, pdf0 is None),
        }

    def sort_state(st: dict[str, np.ndarray], keep: np.ndarray | None) -> dict[str, np.ndarray]:
        """Keep the walks ``keep`` (all if None) and order them by component."""
        cc = st["c"] if keep is None else st["c"][keep]
        order = np.concatenate([np.flatnonzero(cc == k) for k in range(ncomp)])
        if keep is not None:
            order = keep[order]
        return {k: take(v, order, axis=0) for k, v in st.items()}

    started = min(pool, n_tot)
    S = sort_state(activate(0, started), None)
    events = 0
    capped = 0
    last_report = -1.0
    rough_top = lay.rough_top
    flip_z = np.array([1.0, 1.0, -1.0])
    # depth at which a walk enters component k from below (its thickness if a medium)
    z_from_below = [cp.thickness if cp.kind == "medium" else 0.0 for cp in comps]

    cidx = chain_idx if chain_idx is not None else np.zeros(n_tot, dtype=np.int64)
    wo_w = wo if wo is not None else np.zeros((n_tot, 3))
    ch: Chain = chain if chain is not None else build_chain(
        lay, np.zeros((0, 2)), np.zeros((0, C)), None)

    def chain_out(r: int, ci: np.ndarray, up: bool) -> np.ndarray:
        """Leaving travel direction towards the chain family of region r (down family if up)."""
        hv = ch.hvec[ci, r]
        mu = ch.mu[ci, r]
        return np.concatenate([-hv, (mu if up else -mu)[:, None]], axis=1)

    def mis_a(ci: np.ndarray, p_b: np.ndarray) -> np.ndarray:
        if not rough_top:
            return np.ones(len(ci))
        assert ch.pdf is not None
        return _power(ch.pdf[ci], p_b)

    def eff(sl: slice | np.ndarray) -> np.ndarray:
        return beta[sl] * ew[sl] if spectral else beta[sl]

    while True:
        w, beta, c, z, depth, wid = S["w"], S["beta"], S["c"], S["z"], S["depth"], S["wid"]
        hero, r_log, ew, pdf_last, fresh = (S["hero"], S["r_log"], S["ew"], S["pdf_last"],
                                            S["fresh"])
        n = len(w)
        if n == 0:
            break
        bounds = np.concatenate([[0], np.cumsum(np.bincount(c, minlength=ncomp))])
        events += n
        for k in range(ncomp):
            a, b = int(bounds[k]), int(bounds[k + 1])
            if a == b:
                continue
            sl = slice(a, b)
            m = b - a
            cp = comps[k]
            ws = w[sl]
            bs = beta[sl]
            if cp.kind == "medium":
                zs = z[sl]
                wz = ws[:, 2]
                down = wz < 0
                t_b = np.where(down, cp.thickness - zs, zs) / np.maximum(np.abs(wz), 1e-300)
                if cp.mode == "scatter":
                    u = uniforms(keys[wid[sl]], depth[sl], 3)
                    sh = cp.sigma_t[hero[sl]] if spectral else np.full(m, cp.sigma_t[0])
                    with np.errstate(divide="ignore"):
                        t = -np.log1p(-u[:, 0]) / sh
                    coll = t < t_b
                    ie = np.flatnonzero(~coll)
                else:
                    coll = None
                    ie = np.arange(m)
                events -= ie.size  # a crossing is not a scattering event
                # escapes: to the neighbouring component
                if ie.size:
                    if cp.mode == "absorb":
                        bs[ie] *= np.exp(-cp.sigma_t * t_b[ie, None])
                    de = down[ie]
                    c[a + ie] = np.where(de, k + 1, k - 1)
                    zs[ie] = np.where(de, 0.0, z_from_below[k - 1] if k > 0 else 0.0)
                if coll is None:
                    continue
                if spectral:
                    rs = r_log[sl]
                    t_ev = np.where(coll, t, t_b)
                    rs -= (cp.sigma_t[None, :] - sh[:, None]) * t_ev[:, None]
                ic = np.flatnonzero(coll)
                if ic.size:
                    gi = ic + a  # absolute positions of the colliding walks
                    if spectral:
                        with np.errstate(divide="ignore"):
                            rs[ic] += np.log(cp.sigma_t[None, :] / sh[ic, None])
                    ew[sl] = _spectral_scale(rs) if spectral else 1.0
                    beta[gi] *= cp.albedo
                    zc = np.clip(zs[ic] - t[ic] * wz[ic], 0.0, cp.thickness)
                    zs[ic] = zc
                    wc = take(ws, ic, axis=0)
                    if nee:
                        ci = cidx[wid[gi]]
                        r = cp.region
                        contrib = np.zeros((ic.size, C))
                        for up in (True, False):
                            out = chain_out(r, ci, up)
                            ph = K.phase_eval(wc, out, cp.g)
                            mu = ch.mu[ci, r][:, None]
                            if up:
                                od = cp.od_top + cp.sigma_t * zc[:, None]
                                fam = ch.D[ci, r]
                            else:
                                od = cp.od_bot + cp.sigma_t * (cp.thickness - zc[:, None])
                                fam = ch.U[ci, r]
                            contrib += (ph * mis_a(ci, ph))[:, None] * fam * np.exp(-od / mu)
                        acc[wid[gi]] += eff(gi) * contrib
                    wn = K.hg_scatter(wc, cp.g, u[ic, 1], u[ic, 2])
                    if nee:
                        pdf_last[gi] = K.phase_eval(wc, wn, cp.g)
                        fresh[gi] = False
                    w[gi] = wn
                elif spectral:
                    ew[sl] = _spectral_scale(rs)
                continue

            if cp.kind == "iface":
                from_above = ws[:, 2] < 0
                if nee and not cp.smooth:
                    ci = cidx[wid[sl]]
                    x = -ws
                    contrib = np.zeros((m, C))
                    if k == 0:
                        # B strategy: evaluate the top BTDF towards wo (walks from below)
                        wo_s = wo_w[wid[sl]]
                        fb, _, _ = K.dielectric_eval(x, wo_s, cp.n_above, cp.n_below, cp.alpha)
                        pa = K.dielectric_trans_pdf(wo_s, x, cp.n_above, cp.n_below, cp.alpha)
                        wb = np.where(fresh[sl], 1.0, _power(pdf_last[sl], pa))
                        contrib += np.where(from_above, 0.0, fb * wb)[:, None]
                    # A strategy: chain families of the regions on both sides
                    for r, up in ((cp.above, True), (cp.below, False)):
                        if r < 0 or r >= lay.n_regions:
                            continue
                        out = chain_out(r, ci, up)
                        f, pb, _ = K.dielectric_eval(x, out, cp.n_above, cp.n_below, cp.alpha)
                        fam = ch.D[ci, r] if up else ch.U[ci, r]
                        contrib += ((f * ch.mu[ci, r] * mis_a(ci, pb))[:, None]
                                    * fam * ch.tau[ci, r])
                    acc[wid[sl]] += eff(sl) * contrib
                u = uniforms(keys[wid[sl]], depth[sl], 3)
                if cp.smooth:
                    n_from = np.where(from_above, cp.n_above, cp.n_below)
                    n_to = np.where(from_above, cp.n_below, cp.n_above)
                    fr = fresnel_dielectric(np.abs(ws[:, 2]), n_to / n_from)
                    refl = u[:, 0] < fr
                    wt, _ = K.smooth_refract(ws, n_from / n_to)
                    wn = np.where(refl[:, None], ws * flip_z, wt)
                else:
                    wn, wgt, pdf, _ = K.dielectric_sample(ws, cp.n_above, cp.n_below, cp.alpha,
                                                          u[:, 0], u[:, 1], u[:, 2], need_pdf=nee)
                    bs *= wgt[:, None]
                    if nee:
                        pdf_last[sl] = pdf
                        fresh[sl] = False
            elif cp.kind == "conductor":
                if nee and not cp.smooth:
                    ci = cidx[wid[sl]]
                    r = cp.above
                    out = chain_out(r, ci, True)
                    f, pb = K.conductor_eval(-ws, out, cp.eta, cp.kappa, cp.alpha)
                    acc[wid[sl]] += (eff(sl) * f * (ch.mu[ci, r] * mis_a(ci, pb))[:, None]
                                     * ch.D[ci, r] * ch.tau[ci, r])
                if cp.smooth:
                    wn = ws * flip_z
                    bs *= K.conductor_fresnel(np.abs(ws[:, 2:3]), cp.eta, cp.kappa)
                else:
                    u = uniforms(keys[wid[sl]], depth[sl], 2)
                    wn, wgt, pdf = K.conductor_sample(ws, cp.eta, cp.kappa, cp.alpha,
                                                      u[:, 0], u[:, 1])
                    bs *= wgt
                    if nee:
                        pdf_last[sl] = pdf
                        fresh[sl] = False
            else:  # diffuse
                if nee:
                    ci = cidx[wid[sl]]
                    r = cp.above
                    out = chain_out(r, ci, True)
                    f, pb = K.diffuse_eval(out)
                    acc[wid[sl]] += (eff(sl) * cp.albedo
                                     * (f * ch.mu[ci, r] * mis_a(ci, pb))[:, None]
                                     * ch.D[ci, r] * ch.tau[ci, r])
                u = uniforms(keys[wid[sl]], depth[sl], 2)
                wn, pdf = K.diffuse_sample(u[:, 0], u[:, 1])
                bs *= cp.albedo
                if nee:
                    pdf_last[sl] = pdf
                    fresh[sl] = False
            # leave the surface
            going_down = wn[:, 2] < 0
            w[sl] = wn
            c[sl] = np.where(going_down, k + 1, k - 1)
            z[sl] = np.where(going_down, 0.0, z_from_below[k - 1] if k > 0 else 0.0)
        # walks that left through the top
        exited = c < 0
        if not nee:
            ix = np.flatnonzero(exited)
            if ix.size:
                gain = take(beta, ix, axis=0)
                if spectral:
                    gain *= take(ew, ix, axis=0)
                acc[take(wid, ix)] += gain
        depth += 1
        # Russian roulette on the largest channel of the (spectral-MIS) throughput
        mb = _rowmax(beta * ew) if spectral else _rowmax(beta)
        alive = (mb > 0) & (c >= 0) & (c < ncomp)
        rr = np.flatnonzero(alive & (depth > RR_DEPTH) & (mb < RR_BETA))
        if rr.size:
            q = np.maximum(mb[rr], 1e-3)  # survival probability
            surv = uniforms(keys[wid[rr]], depth[rr], 1, DIM_RR)[:, 0] < q
            beta[rr[surv]] /= q[surv][:, None]
            alive[rr[~surv]] = False
        capped += int(np.count_nonzero(alive & (depth >= MAX_DEPTH)))
        alive &= depth < MAX_DEPTH
        # drop finished walks, start new ones while the pool is less than half full, re-sort
        keep = np.flatnonzero(alive)
        if keep.size < pool // 2 and started < n_tot:
            hi = min(n_tot, started + pool - keep.size)
            new = activate(started, hi)
            started = hi
            merged = {k: np.concatenate([take(v, keep, axis=0), new[k]]) for k, v in S.items()}
            S = sort_state(merged, None)
        else:
            S = sort_state(S, keep)
        if progress is not None:
            frac = (started - len(S["w"])) / n_tot
            if frac - last_report >= 0.02:
                progress(frac)
                last_report = frac
    if stats is not None:
        stats.walks += n_tot
        stats.events += events
        stats.capped += capped
    return acc
