"""Pictures of a material: a sphere preview rendered with a BRDF (lobe plots: service.lobe_plot).
(~720 lines: the two sources of a sphere, a stack and a baked material, share its scene.)

The renderer is plain vectorised NumPy: an orthographic camera looks down -z at a unit sphere;
every pixel inside the disc is one shading point with its own tangent frame. Two ways to light
it (the environments and the display transform: :mod:`service.look`):

* **filtered** (the default, ``spp=None``): every lobe of the mixture is shaded with its exact
  directional albedo times the environment pre-filtered over the lobe's spread about its centre
  direction (the "split sum" of real-time look development, :func:`service.look.lobe_radiance`).
  No noise, one environment look-up per lobe and pixel. A smooth top interface (alpha 0) is a
  lobe of width 0: the mirror reflection of the environment with the interface's Fresnel (its
  FGD), which f cannot show.
* **sampled** (``spp=N``): the Monte Carlo reference,

      L = E_light f(wi, wl) cos(theta_l)
          + (1/N) sum_k f(wi, wo_k) cos(theta_k) L_env(wo_k) / p(wo_k)

  with wo_k drawn by the model's own ``sample`` (so ``weight = f cos / p``), N samples per pixel
  from a seeded generator. The exported network is rendered with the *same* samples and pdf
  (only its f differs), so the two images share their noise and the difference shows the fit.
  A baked material has no model: its samples come from its own leaves (:func:`_sampled_baked`).

In the ``studio`` environment the light is the key softbox (``light`` places it); in ``sky`` and
``uniform`` it is a directional light, evaluated exactly with f.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from service import look
from service.lobe_plot import COMPARE_MODELS, PLOT_THETA_I, in_plane_directions, plot_png
from service.look import ENVIRONMENTS, display_encode, environment_radiance, srgb_encode
from service.operations.defaults import (
    DEFAULT_MAX_LOBES,
    DEFAULT_MODEL,
    DEFAULT_SEED,
    PREVIEW_ENV,
    PREVIEW_LIGHT,
    PREVIEW_SIZE,
)
from tm_core import bsdf as core_bsdf
from tm_core import lobes as core_lobes
from tm_core.kernels import tables
from tm_core.lobes import Lobes
from tm_core.stack import Stack

if TYPE_CHECKING:
    from usd_export.bake.read import BakedMaterial

__all__ = [
    "COMPARE_MODELS",
    "ENVIRONMENTS",
    "EXPOSURE",
    "PLOT_THETA_I",
    "LobeParts",
    "Network",
    "RenderStats",
    "SphereImage",
    "baked_preview_png",
    "display_encode",
    "environment_radiance",
    "exported_network",
    "in_plane_directions",
    "light_direction",
    "lobe_parts",
    "network_of",
    "plot_png",
    "preview_png",
    "render_baked",
    "render_sphere",
    "sphere_frames",
    "sphere_uv",
    "srgb_encode",
]

#: Background of the picture outside the sphere (scene-linear), a neutral mid-dark grey.
BACKGROUND = 0.05
#: Irradiance of the directional light (``sky``, ``uniform``) on a surface facing it.
LIGHT_IRRADIANCE = 2.5
#: Uniform / sky environment radiance when a directional light is present (the light dominates);
#: alone (light=None) the uniform environment has radiance 1 (a white furnace).
ENV_WITH_LIGHT = 0.25
#: Exposure (stops) applied before the view transform. At 0, scene-linear 0.18 shows at 0.356
#: (the view's mid-grey), the studio's backdrop at 0.42-0.51 and the key softbox's reflection
#: in a 4 % coat at 0.79: bright, not clipped (``service.look``).
EXPOSURE = 0.0
#: Incident cosines of the table of the network lobes' albedos (interpolated per pixel).
_NET_MU = np.linspace(0.02, 1.0, 25)
#: A baked material's caption gives the range of its albedo at normal incidence over the
#: centres of a SURFACE_GRID x SURFACE_GRID grid of the uv square (the whole surface).
SURFACE_GRID = 48

ProgressFn = Callable[[float], None]


class LobeParts(NamedTuple):
    """The lobes of a BRDF as the filtered renderer needs them, for P pixels and K lobes.

    albedo : (P, K, C) exact directional albedo of each lobe at the pixel's view cosine
    alpha : (P, K) GGX roughness of each lobe (0: a mirror)
    retro : (K,) bool, True: centred on the view direction, False: on its mirror direction
    """

    albedo: np.ndarray
    alpha: np.ndarray
    retro: np.ndarray


def lobe_parts(lob: Lobes) -> LobeParts:
    """:class:`LobeParts` of a model's mixture (batch (P,)): each lobe's integral of f cos.

    A normalised lobe integrates to its energy, a plain one to ``e E_ss(mu, alpha)``; a ``top``
    lobe 0 is the interface itself: its FGD (Fresnel-weighted albedo) with its own alpha.
    """
    mu = np.asarray(lob.cos_theta_i, dtype=float)
    e = np.asarray(lob.energy, dtype=float)
    alpha = np.array(lob.alpha, dtype=float)
    alb = e.copy() if lob.normalized else e * tables.gd(mu[:, None], alpha)[..., None]
    if lob.top is not None:
        top = lob.top
        fgd = tables.fgd(mu[:, None], top.alpha, np.asarray(top.eta), np.asarray(top.kappa))
        alb[:, 0, :] = np.where(e[:, 0, :] != 0, np.asarray(fgd, dtype=float), 0.0)
        alpha[:, 0] = top.alpha
    return LobeParts(alb, alpha, np.asarray(lob.retro, dtype=bool))


def sphere_frames(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shading frames of a unit sphere seen orthographically along -z, one per pixel centre.

    Returns
    -------
    mask : (size, size) bool, True inside the disc
    n, t, b : (P, 3) normal, tangent and bitangent of the P pixels inside the disc (row-major),
        an orthonormal right-handed frame built without a branch at the poles
        (Duff et al. 2017, "Building an orthonormal basis, revisited").
    """
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(c, -c)  # image rows go down, world y goes up
    r2 = x * x + y * y
    mask = r2 < 1.0
    n = np.stack([x[mask], y[mask], np.sqrt(1.0 - r2[mask])], axis=-1)
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    bb = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * bb, -sign * n[:, 0]], axis=-1)
    b = np.stack([bb, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=-1)
    return mask, n, t, b


def light_direction(theta_deg: float, phi_deg: float) -> np.ndarray:
    """World direction towards the light: ``theta`` from the view axis (+z), ``phi`` in the
    image plane counter-clockwise from the right (+x); (45, 135) is upper left."""
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])



@dataclass
class RenderStats:
    """Where the time went: ``brdf_s`` covers the model's lobes (and, sampled, its evaluation,
    sampling and pdf); ``method`` is "filtered" or "sampled" (0 samples when filtered)."""

    total_s: float = 0.0
    brdf_s: float = 0.0
    samples_per_pixel: int = 0
    pixels: int = 0
    method: str = "filtered"

    @property
    def brdf_share(self) -> float:
        return self.brdf_s / self.total_s if self.total_s > 0 else 0.0


@dataclass
class SphereImage:
    """Linear radiance images (size, size, 3) of the sphere, model and (optional) network."""

    model: np.ndarray
    network: np.ndarray | None
    mask: np.ndarray
    stats: RenderStats = field(default_factory=RenderStats)


@dataclass(frozen=True)
class Network:
    """A second BRDF to show beside the model's (the exported lobe network).

    fcos(wi, wo) -> (..., 3): f cos(theta_o) for local directions (..., 3), 0 below the horizon.
    albedo(cos_theta) -> (..., 3): its directional albedo.
    parts(cos_theta (P,)) -> LobeParts: its lobes for the filtered renderer; without it the
    network can only be rendered sampled.
    """

    label: str
    fcos: Callable[[np.ndarray, np.ndarray], np.ndarray]
    albedo: Callable[[np.ndarray], np.ndarray]
    parts: Callable[[np.ndarray], LobeParts] | None = None


def _network_parts(net: Any) -> Callable[[np.ndarray], LobeParts]:
    """Per-leaf albedo of an exported ``usd_export.network.Network`` (each leaf as it reaches
    the viewer, under the layers above it), tabulated in mu once and interpolated per pixel.

    The filtered renderer spreads each leaf as a GGX lobe of its roughness; a diffuse leaf
    (Oren-Nayar) is spread as alpha 1.
    """
    from usd_export import network as mx_network

    table = np.moveaxis(mx_network.leaf_albedos(net, _NET_MU), 0, 1)             # (M, K, C)
    if table.shape[-1] == 1:
        table = np.repeat(table, 3, axis=-1)
    leaves = net.leaves
    alpha = np.array([getattr(lf, "alpha", 1.0) for lf in leaves], dtype=float)
    retro = np.array([bool(getattr(lf, "retro", False)) for lf in leaves], dtype=bool)

    def parts(mu: np.ndarray) -> LobeParts:
        m = np.clip(np.asarray(mu, dtype=float), _NET_MU[0], _NET_MU[-1])
        pos = np.interp(m, _NET_MU, np.arange(_NET_MU.size))
        i = np.minimum(pos.astype(int), _NET_MU.size - 2)
        t = (pos - i)[:, None, None]
        alb = (1 - t) * table[i] + t * table[i + 1]
        return LobeParts(alb, np.broadcast_to(alpha, alb.shape[:2]), retro)

    return parts


def exported_network(
    stack: Stack, max_lobes: int = DEFAULT_MAX_LOBES, model: str = DEFAULT_MODEL
) -> Network:
    """The network ``usd_export`` writes for ``stack``, evaluated as MaterialX renders it."""
    from usd_export import fit_stack

    fit = fit_stack(stack, max_lobes=max_lobes, model=model)
    return network_of(fit.network, f"exported network ({len(fit.network.leaves)} nodes of "
                      f"{model})")


def network_of(net: Any, label: str) -> Network:
    """A ``usd_export.network.Network`` as the second BRDF of a preview, evaluated as MaterialX
    renders it (``parts`` tabulated in the view cosine once, :data:`_NET_MU`)."""
    from usd_export import network as mx_network

    return Network(
        label=label,
        fcos=lambda wi, wo: mx_network.evaluate(net, wi, wo),
        albedo=lambda mu: mx_network.albedo(net, mu),
        parts=_network_parts(net),
    )


class _Scene(NamedTuple):
    """The sphere's geometry and lighting, shared by the model and the network."""

    size: int
    mask: np.ndarray
    frame: np.ndarray  # (P, 3, 3): rows are the local axes in world space
    wi: np.ndarray  # (P, 3) local view directions
    mirror: np.ndarray  # (P, 3) world mirror directions of the view
    env: str
    light: tuple[float, float] | None
    env_scale: float

    @staticmethod
    def check(size: int, env: str) -> None:
        """ValueError naming ``size`` (< 8) or ``env`` (not one of ``ENVIRONMENTS``)."""
        if size < 8:
            raise ValueError(f"size: must be >= 8, got {size}")
        if env not in ENVIRONMENTS:
            raise ValueError(f"env: must be one of {ENVIRONMENTS}, got {env!r}")

    @classmethod
    def of(cls, size: int, env: str, light: tuple[float, float] | None) -> _Scene:
        mask, n, t, b = sphere_frames(size)
        view = np.array([0.0, 0.0, 1.0])
        frame = np.stack([t, b, n], axis=-2)
        wi = np.clip(frame @ view, -1.0, 1.0)
        wi[:, 2] = np.maximum(wi[:, 2], 1e-4)  # the silhouette pixels: keep the view just above
        wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
        mirror = 2.0 * n[:, 2:3] * n - view
        scale = 1.0 if light is None or env == "studio" else ENV_WITH_LIGHT
        return cls(size, mask, frame, wi, mirror, env, light, scale)

    def image(self, values: np.ndarray) -> np.ndarray:
        img = np.full((self.size, self.size, 3), BACKGROUND)
        img[self.mask] = values
        return img

    def directional(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Local light directions and their cosines, or None (no light, or the studio's key is
        a softbox of the environment)."""
        if self.light is None or self.env == "studio":
            return None
        wl = self.frame @ light_direction(*self.light)
        return wl, np.maximum(wl[:, 2], 0.0)[:, None]

    def filtered(self, parts: LobeParts, tick: Callable[[], None]) -> np.ndarray:
        """Environment light of a lobe mixture: sum of albedo_j times the filtered radiance.

        Lobe j is looked up in its centre direction (the mirror of the view, or the view for a
        retro lobe) bent towards the normal by 1 - s(alpha), s = 1 - alpha^1.5: a rough lobe cut
        by the horizon has its mass nearer the normal (the "dominant direction" of split-sum
        shading, Lagarde and de Rousiers 2014; this s was chosen against the ``--spp``
        reference in the studio: image means within 9 % of it for alpha 0.05 to 0.5)."""
        view = np.array([0.0, 0.0, 1.0])
        normal = self.frame[:, 2]
        out = np.zeros(parts.albedo.shape[:1] + (3,))
        for j in range(parts.albedo.shape[1]):
            alb = parts.albedo[:, j, :]
            live = np.flatnonzero(alb.max(axis=-1) > 0)
            if live.size:
                a = parts.alpha[live, j]
                r = np.broadcast_to(view, (live.size, 3)) if parts.retro[j] else self.mirror[live]
                s = (1.0 - np.power(np.clip(a, 0.0, 1.0), 1.5))[:, None]
                w = normal[live] + s * (r - normal[live])
                w /= np.linalg.norm(w, axis=-1, keepdims=True)
                rad = look.lobe_radiance(self.env, w, a, light=self.light, scale=self.env_scale)
                out[live] += alb[live] * rad
            tick()
        return out


def render_sphere(
    stack: Stack,
    *,
    size: int = 256,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int | None = None,
    seed: int = DEFAULT_SEED,
    model: str = DEFAULT_MODEL,
    network: Network | None = None,
    progress: ProgressFn | None = None,
) -> SphereImage:
    """Render ``stack`` on a sphere (and, with ``network``, the same sphere with that BRDF).

    Parameters
    ----------
    size : image side in pixels (>= 8)
    light : (theta, phi) in degrees (see ``light_direction``) of the studio's key softbox or of
        the directional light (``sky``, ``uniform``); None: no key / environment light only, and
        a uniform environment then has radiance 1 (furnace).
    env : "studio", "sky" or "uniform" (:mod:`service.look`)
    spp : None: the filtered render; N >= 1: the Monte Carlo reference with N environment
        samples per pixel drawn by the model's ``sample``
    seed : seed of the sample generator (sampled); the same arguments give the same image
    network : optional second BRDF (``Network``), rendered alike (sampled: with the same samples
        and pdf); a network without ``parts`` needs ``spp``
    progress : receives the fraction of the work done

    Returns
    -------
    SphereImage with linear radiance (size, size, 3); pixels outside the sphere are BACKGROUND.
    """
    if spp is not None and spp < 1:
        raise ValueError(f"spp: must be >= 1, got {spp}")
    _Scene.check(size, env)
    if spp is None and network is not None and network.parts is None:
        raise ValueError("spp: a network without lobe parts can only be rendered sampled")
    stats = RenderStats(samples_per_pixel=spp or 0, method="filtered" if spp is None else "sampled")
    t0 = time.perf_counter()
    scene = _Scene.of(size, env, light)
    stats.pixels = int(scene.mask.sum())
    tb = time.perf_counter()
    lob: Lobes = core_lobes(stack, scene.wi[:, 2], model=model)
    stats.brdf_s += time.perf_counter() - tb

    model_px = np.zeros((stats.pixels, 3))
    net_px = np.zeros((stats.pixels, 3))
    lit = scene.directional()
    if lit is not None:
        wl, cos_l = lit
        tb = time.perf_counter()
        model_px += LIGHT_IRRADIANCE * core_bsdf.evaluate(lob, scene.wi, wl) * cos_l
        stats.brdf_s += time.perf_counter() - tb
        if network is not None:
            net_px += LIGHT_IRRADIANCE * network.fcos(scene.wi, wl)

    if spp is None:
        parts = lobe_parts(lob)
        net_parts = None
        if network is not None and network.parts is not None:
            net_parts = network.parts(scene.wi[:, 2])
        steps = parts.albedo.shape[1] + (0 if net_parts is None else net_parts.albedo.shape[1])
        done = [0]

        def tick() -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0] / steps)

        model_px += scene.filtered(parts, tick)
        if net_parts is not None:
            net_px += scene.filtered(net_parts, tick)
    else:
        env_m, env_n, brdf_s = _sampled(scene, lob, spp, seed, network, progress)
        stats.brdf_s += brdf_s
        model_px += env_m
        net_px += env_n

    stats.total_s = time.perf_counter() - t0
    return SphereImage(
        model=scene.image(model_px),
        network=scene.image(net_px) if network is not None else None,
        mask=scene.mask,
        stats=stats,
    )


def sphere_uv(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Texture coordinates of a UV sphere at its unit normals ``n`` (P, 3) (+z towards the
    viewer, +y up): ``u = 0.5 + atan2(x, z) / (2 pi)`` around the equator (0.5 facing the
    viewer, growing to the right, the seam u = 0 | 1 at the back) and ``v = 0.5 + asin(y) / pi``
    from the south pole (0) to the north pole (1): the top of a map is at the top."""
    u = 0.5 + np.arctan2(n[:, 0], n[:, 2]) / (2.0 * np.pi)
    v = 0.5 + np.arcsin(np.clip(n[:, 1], -1.0, 1.0)) / np.pi
    return u, v


def render_baked(
    material: BakedMaterial,
    *,
    size: int = 256,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int | None = None,
    seed: int = DEFAULT_SEED,
    progress: ProgressFn | None = None,
) -> tuple[SphereImage, np.ndarray]:
    """Render a baked material on a UV sphere (:func:`sphere_uv`): every pixel shaded with the
    network at its own (u, v) (the ``model`` image is the material's).

    Every input read from a map is looked up per pixel as MaterialX's image node does
    (:mod:`usd_export.bake.read`). The directional light of ``sky`` / ``uniform`` is f cos of
    the pixel's own network (:func:`usd_export.bake.pointwise.network_at`,
    :func:`usd_export.network.evaluate`). The environment (the studio's key softbox included):
    ``spp=None`` filtered, each leaf's albedo per pixel
    (:func:`usd_export.bake.pointwise.leaf_albedos`) spread like an exported network's; ``spp=N``
    the Monte Carlo reference with N samples per pixel from the pixel's own leaves
    (:func:`_sampled_baked`).

    Returns the image and the (N, 3) albedo at normal incidence of the material at the
    centres of a ``SURFACE_GRID`` x ``SURFACE_GRID`` grid over the whole uv square.
    """
    from usd_export.bake import pointwise
    from usd_export.network import evaluate as mx_evaluate

    if spp is not None and spp < 1:
        raise ValueError(f"spp: must be >= 1, got {spp}")
    _Scene.check(size, env)
    stats = RenderStats(samples_per_pixel=spp or 0, method="filtered" if spp is None else "sampled")
    t0 = time.perf_counter()
    scene = _Scene.of(size, env, light)
    stats.pixels = n_px = int(scene.mask.sum())
    u, v = sphere_uv(scene.frame[:, 2])
    tb = time.perf_counter()
    g = (np.arange(SURFACE_GRID) + 0.5) / SURFACE_GRID
    gu, gv = (a.reshape(-1) for a in np.meshgrid(g, g))
    pts = material.points(np.concatenate([u, gu]), np.concatenate([v, gv]))
    cos = np.concatenate([scene.wi[:, 2], np.ones(gu.size)])
    alb = pointwise.leaf_albedos(material.network, pts, cos, _NET_MU)
    parts = LobeParts(alb.albedo[:n_px], alb.alpha[:n_px], alb.retro)
    px = np.zeros((n_px, 3))
    lit = scene.directional()
    net = None
    if lit is not None or spp is not None:
        net = pointwise.network_at(material.network, material.points(u, v))
    if lit is not None and net is not None:
        px += LIGHT_IRRADIANCE * mx_evaluate(net, scene.wi, lit[0])
    stats.brdf_s = time.perf_counter() - tb
    if progress is not None:
        progress(0.5)  # the maps and the per-pixel albedos: about half of the time

    def part_done(fraction: float) -> None:
        if progress is not None:
            progress(0.5 + 0.5 * fraction)

    if spp is None:
        steps, done = parts.albedo.shape[1], [0]

        def tick() -> None:
            done[0] += 1
            part_done(done[0] / steps)

        px += scene.filtered(parts, tick)
    elif net is not None:
        px += _sampled_baked(scene, net, parts, spp, seed, part_done)
    stats.total_s = time.perf_counter() - t0
    img = SphereImage(model=scene.image(px), network=None, mask=scene.mask, stats=stats)
    return img, alb.albedo[n_px:].sum(axis=1)


#: Share of a baked material's samples drawn cosine-weighted whatever its leaves (a defensive
#: floor: a pixel's leaves may all be dim, or a glossy lobe's VNDF miss its diffuse neighbour).
BAKED_COSINE_SHARE = 0.1


def _sampled_baked(scene: _Scene, net: Any, parts: LobeParts, spp: int, seed: int,
                   progress: ProgressFn) -> np.ndarray:
    """Monte Carlo environment light (P, 3) of a baked material's per-pixel network ``net``.

    The sampler is the stack preview's on the network's own leaves: per pixel, leaf j is picked
    with probability proportional to its albedo there (channel mean, ``parts``) and a reflected
    direction drawn from its GGX visible normals (:func:`tm_core.kernels.ggx.sample_vndf`; a
    retroreflective leaf about the mirrored view; a diffuse leaf cosine-weighted), mixed with a
    ``BAKED_COSINE_SHARE`` of cosine-weighted draws. The estimate is f cos L_env / p with p the
    mixture's density (one-sample multiple importance sampling, unbiased); a draw below the
    horizon counts 0. N samples per pixel from a generator seeded with ``seed``.
    """
    from tm_core.kernels import ggx
    from usd_export.network import evaluate as mx_evaluate

    n_px, k = parts.alpha.shape
    share = parts.albedo.mean(axis=-1)                                       # (P, K)
    total = share.sum(axis=1, keepdims=True)
    share = np.where(total > 0, share / np.where(total > 0, total, 1.0), 1.0 / k)
    share = (1.0 - BAKED_COSINE_SHARE) * share
    glossy = parts.alpha < 1.0            # leaves spread as GGX (a diffuse leaf has alpha 1)
    cosine = BAKED_COSINE_SHARE + np.where(glossy, 0.0, share).sum(axis=1)   # (P,)
    share = np.where(glossy, share, 0.0)
    views = [ggx.flip(scene.wi) if parts.retro[j] else scene.wi for j in range(k)]
    cdf = np.cumsum(np.concatenate([share, cosine[:, None]], axis=1), axis=1)
    out = np.zeros((n_px, 3))
    rng = np.random.default_rng(seed)
    for s in range(spp):  # a loop over samples per pixel; every pixel is in each array op
        u = rng.random((n_px, 3))
        pick = np.minimum((u[:, :1] > cdf).sum(axis=1), k)                 # k: cosine
        r, phi = np.sqrt(u[:, 1]), 2.0 * np.pi * u[:, 2]
        wo = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1.0 - u[:, 1])], axis=-1)
        for j in range(k):
            rows = np.flatnonzero(pick == j)
            if rows.size:
                h = ggx.sample_vndf(views[j][rows], parts.alpha[rows, j], u[rows, 1], u[rows, 2])
                wo[rows] = ggx.reflect(views[j][rows], h)
        pdf = cosine * np.maximum(wo[:, 2], 0.0) / np.pi
        for j in range(k):
            pdf = pdf + share[:, j] * ggx.reflection_pdf(views[j], wo, parts.alpha[:, j])
        radiance = environment_radiance(scene.env, np.einsum("pk,pkj->pj", wo, scene.frame),
                                        scene.env_scale, scene.light)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where((pdf > 0)[:, None], mx_evaluate(net, scene.wi, wo) / pdf[:, None], 0.0)
        out += w * radiance
        progress((s + 1) / spp)
    return out / spp


def baked_preview_png(
    material: BakedMaterial,
    *,
    size: int = PREVIEW_SIZE,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int | None = None,
    seed: int = DEFAULT_SEED,
    exposure: float = EXPOSURE,
    progress: ProgressFn | None = None,
) -> tuple[bytes, SphereImage]:
    """The preview picture of a baked material (:func:`render_baked`) as PNG bytes: one sphere
    and the caption of :func:`preview_png` (name, maps; the range of the albedo at normal
    incidence over the surface, environment, view transform)."""
    import json

    from usd_export.names import sanitize

    img, a0 = render_baked(material, size=size, light=light, env=env, spp=spp, seed=seed,
                           progress=progress)
    try:
        model = str(json.loads(material.provenance).get("model", ""))
    except (ValueError, AttributeError):
        model = ""
    shape = material.map_size
    maps = len({m.lookup.path for m in material.inputs})
    what = f"{maps} maps of {shape[1]} x {shape[0]}" if shape else "no maps"
    label = f"baked network ({len(material.network.leaves)} nodes{', ' + model if model else ''})"
    lo, hi = a0[np.argmin(a0.mean(axis=1))], a0[np.argmax(a0.mean(axis=1))]

    def rgb(c: np.ndarray) -> str:
        return f"({', '.join(f'{x:.3f}' for x in c)})"

    lines = (
        f"{sanitize(material.name, 'material')}   {what}",
        f"albedo(0\u00b0) {rgb(lo)} to {rgb(hi)}   {env}, "
        f"{'filtered' if spp is None else f'{spp} spp'}, {look.view_name()}",
    )
    return _compose_png([(img.model, label)], lines, size, exposure), img


def _sampled(
    scene: _Scene,
    lob: Lobes,
    spp: int,
    seed: int,
    network: Network | None,
    progress: ProgressFn | None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Monte Carlo environment light (model, network) and the seconds spent in the BRDF."""
    n_px = scene.wi.shape[0]
    env_model = np.zeros((n_px, 3))
    env_net = np.zeros((n_px, 3))
    brdf_s = 0.0
    rng = np.random.default_rng(seed)
    for k in range(spp):  # a loop over samples per pixel; every pixel is in each array op
        u = rng.random((n_px, 3))
        tb = time.perf_counter()
        s = core_bsdf.sample(lob, scene.wi, u)
        brdf_s += time.perf_counter() - tb
        valid = (s.pdf > 0)[:, None]
        radiance = environment_radiance(
            scene.env, np.einsum("pk,pkj->pj", s.wo, scene.frame), scene.env_scale, scene.light
        )
        env_model += np.where(valid, s.weight * radiance, 0.0)
        if network is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                w_net = np.where(valid, network.fcos(scene.wi, s.wo) / s.pdf[:, None], 0.0)
            env_net += w_net * radiance
        if progress is not None:
            progress((k + 1) / spp)
    return env_model / spp, env_net / spp, brdf_s


def _caption_height(size: int) -> int:
    """Pixels of the caption strip under the spheres: two lines of text."""
    return max(28, size // 7)


def _fit_text(text: Any, width_px: float, renderer: Any, smallest: float = 4.0) -> None:
    """Fit a matplotlib ``text`` in ``width_px``: shrink it, down to ``smallest`` points, then cut
    its end with an ellipsis (a caption is never clipped by the picture's edge)."""
    for _ in range(12):
        w = text.get_window_extent(renderer=renderer).width
        if w <= width_px or text.get_fontsize() <= smallest:
            break
        text.set_fontsize(max(smallest, text.get_fontsize() * width_px / w * 0.97))
    full = text.get_text()
    keep = len(full)
    while keep > 1 and text.get_window_extent(renderer=renderer).width > width_px:
        keep -= 1
        text.set_text(full[:keep].rstrip() + "\u2026")


def _compose_png(panels: list[tuple[np.ndarray, str]], lines: tuple[str, str], size: int,
                 exposure: float) -> bytes:
    """The picture: ``panels`` (linear image, label) side by side, ``size`` pixels each, over a
    two-line caption strip, every text shrunk to fit its width (PNG without a timestamp)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cap = _caption_height(size)
    width, height = size * len(panels), size + cap
    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="black")
    renderer = FigureCanvasAgg(fig).get_renderer()
    font = max(4.0, cap * 0.30 * 72 / dpi)
    for k, (linear, label) in enumerate(panels):
        ax = fig.add_axes((k * size / width, cap / height, size / width, size / height))
        ax.imshow(display_encode(linear, exposure), interpolation="nearest", aspect="auto")
        ax.set_axis_off()
        t = ax.text(0.02, 0.98, label, color="white", fontsize=font * 0.9, va="top", ha="left",
                    transform=ax.transAxes)
        _fit_text(t, 0.96 * size, renderer)
    for i, line in enumerate(lines):
        t = fig.text(0.01, cap / height * (0.72 - 0.46 * i), line, color="white", fontsize=font,
                     va="center", ha="left")
        _fit_text(t, 0.98 * width, renderer)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


def preview_png(
    stack: Stack,
    *,
    size: int = PREVIEW_SIZE,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int | None = None,
    seed: int = DEFAULT_SEED,
    model: str = DEFAULT_MODEL,
    network: Network | None = None,
    exposure: float = EXPOSURE,
    progress: ProgressFn | None = None,
) -> tuple[bytes, SphereImage]:
    """The preview picture as PNG bytes: the model's sphere, and beside it the network's.

    The picture is ``size`` pixels high plus a two-line caption strip (stack name and model;
    albedo at normal incidence, environment and view transform), every text shrunk to fit its
    width, and ``size`` wide per sphere (two spheres with ``network``). Pixels are scene-linear
    radiance times ``2**exposure`` through :func:`service.look.display_encode`. Deterministic
    for a seed (PNG written without a timestamp or software tag).
    """
    img = render_sphere(
        stack, size=size, light=light, env=env, spp=spp, seed=seed, model=model, network=network,
        progress=progress,
    )
    panels = [(img.model, model)]
    if img.network is not None and network is not None:
        panels.append((img.network, network.label))
    a0 = core_bsdf.albedo(core_lobes(stack, np.array([1.0]), model=model))[0]
    from usd_export.names import sanitize

    # sanitised as in the export: no font or mathtext surprises from a user-given name
    name = sanitize(stack.name, "material")
    how = "filtered" if spp is None else f"{spp} spp"
    lines = (
        f"{name}   {model}",
        f"albedo(0\u00b0) = ({', '.join(f'{v:.3f}' for v in a0)})   {env}, {how}, "
        f"{look.view_name()}",
    )
    return _compose_png(panels, lines, size, exposure), img
