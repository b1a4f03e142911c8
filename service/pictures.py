"""Pictures of a material: a sphere preview rendered with a BRDF, and lobe plots.

The renderer is plain vectorised NumPy: an orthographic camera looks down -z at a unit sphere;
every pixel inside the disc is one shading point with its own tangent frame. Each pixel's
radiance is

    L = E_light f(wi, wl) cos(theta_l) + (1/N) sum_k f(wi, wo_k) cos(theta_k) L_env(wo_k) / p(wo_k)

with wo_k drawn by the model's own ``sample`` (so ``weight = f cos / p``), N samples per pixel
from a seeded generator. The exported network is rendered with the *same* samples and pdf (only
its f differs), so the two images share their noise and the difference shows the fit.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from service.operations.defaults import (
    DEFAULT_MAX_LOBES,
    DEFAULT_MODEL,
    DEFAULT_SEED,
    MC_MODEL,
    MODELS,
    PLOT_SAMPLES,
    PREVIEW_ENV,
    PREVIEW_LIGHT,
    PREVIEW_SIZE,
    PREVIEW_SPP,
)
from tm_core import bsdf as core_bsdf
from tm_core import lobes as core_lobes
from tm_core.lobes import Lobes
from tm_core.stack import Stack

__all__ = [
    "ENVIRONMENTS",
    "RenderStats",
    "SphereImage",
    "environment_radiance",
    "light_direction",
    "preview_png",
    "render_sphere",
    "sphere_frames",
    "srgb_encode",
]

ENVIRONMENTS = ("uniform", "sky")
#: Background colour of the picture outside the sphere (linear), a neutral mid-dark grey.
BACKGROUND = 0.05
#: Irradiance of the directional light on a surface facing it (linear units).
LIGHT_IRRADIANCE = 2.5
#: Uniform environment radiance when a directional light is present (the light dominates);
#: alone (light=None) the uniform environment has radiance 1 (a white furnace).
ENV_WITH_LIGHT = 0.25


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Clamp linear values to [0, 1] and apply the sRGB transfer function (IEC 61966-2-1)."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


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


def environment_radiance(env: str, w: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Radiance (..., 3) of the environment in world directions ``w`` (..., 3); +y is up.

    ``uniform``: ``scale`` everywhere (the white furnace). ``sky``: a bright horizon blending into
    a blue zenith above, a dim warm ground below, scaled by ``scale``.
    """
    if env == "uniform":
        return np.full(w.shape[:-1] + (3,), float(scale))
    if env != "sky":
        raise ValueError(f"env: must be one of {ENVIRONMENTS}, got {env!r}")
    up = np.clip(w[..., 1:2], -1.0, 1.0)
    zenith = np.array([0.30, 0.45, 0.85])
    horizon = np.array([1.00, 0.97, 0.92])
    ground = np.array([0.22, 0.19, 0.16])
    sky = horizon + (zenith - horizon) * np.sqrt(np.clip(up, 0.0, 1.0))
    return scale * np.where(up >= 0, sky, ground)


@dataclass
class RenderStats:
    """Where the time went: ``brdf_s`` covers lobe computation, evaluation, sampling and pdf."""

    total_s: float = 0.0
    brdf_s: float = 0.0
    samples_per_pixel: int = 0
    pixels: int = 0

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
    """

    label: str
    fcos: Callable[[np.ndarray, np.ndarray], np.ndarray]
    albedo: Callable[[np.ndarray], np.ndarray]


def exported_network(
    stack: Stack, max_lobes: int = DEFAULT_MAX_LOBES, model: str = DEFAULT_MODEL
) -> Network:
    """The network ``usd_export`` writes for ``stack``, evaluated as MaterialX renders it."""
    from usd_export import fit_stack
    from usd_export import network as mx_network

    fit = fit_stack(stack, max_lobes=max_lobes, model=model)
    lobes = fit.lobes
    return Network(
        label=f"exported network ({len(lobes)} lobes of {model})",
        fcos=lambda wi, wo: mx_network.evaluate(lobes, wi, wo),
        albedo=lambda mu: mx_network.albedo(lobes, mu),
    )


def render_sphere(
    stack: Stack,
    *,
    size: int = 256,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int = PREVIEW_SPP,
    seed: int = DEFAULT_SEED,
    model: str = DEFAULT_MODEL,
    network: Network | None = None,
) -> SphereImage:
    """Render ``stack`` on a sphere (and, with ``network``, the same sphere with that BRDF).

    Parameters
    ----------
    size : image side in pixels (>= 8)
    light : (theta, phi) in degrees of a directional light (see ``light_direction``), or None
        for environment light only; with None a uniform environment has radiance 1 (furnace).
    env : "uniform" or "sky"
    spp : environment samples per pixel (>= 1), drawn by the model's ``sample``
    seed : seed of the sample generator; the same arguments give the same image
    network : optional second BRDF (``Network``), rendered with the same samples and pdf

    Returns
    -------
    SphereImage with linear radiance (size, size, 3); pixels outside the sphere are BACKGROUND.
    """
    if size < 8:
        raise ValueError(f"size: must be >= 8, got {size}")
    if spp < 1:
        raise ValueError(f"spp: must be >= 1, got {spp}")
    if env not in ENVIRONMENTS:
        raise ValueError(f"env: must be one of {ENVIRONMENTS}, got {env!r}")
    stats = RenderStats(samples_per_pixel=spp)
    t0 = time.perf_counter()
    mask, n, t, b = sphere_frames(size)
    stats.pixels = int(mask.sum())
    view = np.array([0.0, 0.0, 1.0])
    frame = np.stack([t, b, n], axis=-2)  # (P, 3, 3): rows are the local axes in world space
    wi = np.clip(frame @ view, -1.0, 1.0)
    wi[:, 2] = np.maximum(wi[:, 2], 1e-4)  # the silhouette pixels: keep the view just above
    wi /= np.linalg.norm(wi, axis=-1, keepdims=True)

    tb = time.perf_counter()
    lob: Lobes = core_lobes(stack, wi[:, 2], model=model)
    stats.brdf_s += time.perf_counter() - tb

    env_scale = 1.0 if light is None else ENV_WITH_LIGHT
    direct_model = np.zeros((stats.pixels, 3))
    direct_net = np.zeros((stats.pixels, 3))
    if light is not None:
        wl = frame @ light_direction(*light)
        cos_l = np.maximum(wl[:, 2], 0.0)[:, None]
        tb = time.perf_counter()
        direct_model = LIGHT_IRRADIANCE * core_bsdf.evaluate(lob, wi, wl) * cos_l
        stats.brdf_s += time.perf_counter() - tb
        if network is not None:
            direct_net = LIGHT_IRRADIANCE * network.fcos(wi, wl)

    env_model = np.zeros((stats.pixels, 3))
    env_net = np.zeros((stats.pixels, 3))
    rng = np.random.default_rng(seed)
    for _ in range(spp):  # a loop over samples per pixel; every pixel is in each array op
        u = rng.random((stats.pixels, 3))
        tb = time.perf_counter()
        s = core_bsdf.sample(lob, wi, u)
        stats.brdf_s += time.perf_counter() - tb
        valid = (s.pdf > 0)[:, None]
        radiance = environment_radiance(env, np.einsum("pk,pkj->pj", s.wo, frame), env_scale)
        env_model += np.where(valid, s.weight * radiance, 0.0)
        if network is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                w_net = np.where(valid, network.fcos(wi, s.wo) / s.pdf[:, None], 0.0)
            env_net += w_net * radiance

    def to_image(values: np.ndarray) -> np.ndarray:
        img = np.full((size, size, 3), BACKGROUND)
        img[mask] = values
        return img

    stats.total_s = time.perf_counter() - t0
    return SphereImage(
        model=to_image(direct_model + env_model / spp),
        network=to_image(direct_net + env_net / spp) if network is not None else None,
        mask=mask,
        stats=stats,
    )


def _caption_height(size: int) -> int:
    return max(24, size // 12)


def preview_png(
    stack: Stack,
    *,
    size: int = PREVIEW_SIZE,
    light: tuple[float, float] | None = PREVIEW_LIGHT,
    env: str = PREVIEW_ENV,
    spp: int = PREVIEW_SPP,
    seed: int = DEFAULT_SEED,
    model: str = DEFAULT_MODEL,
    network: Network | None = None,
) -> tuple[bytes, SphereImage]:
    """The preview picture as PNG bytes: the model's sphere, and beside it the network's.

    The picture is ``size`` pixels high plus a caption strip (stack name, albedo at normal
    incidence), and ``size`` wide per sphere (two spheres with ``network``). Deterministic for a
    seed (PNG written without a timestamp or software tag).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    img = render_sphere(
        stack, size=size, light=light, env=env, spp=spp, seed=seed, model=model, network=network
    )
    panels = [(img.model, model)]
    if img.network is not None and network is not None:
        panels.append((img.network, network.label))
    cap = _caption_height(size)
    width, height = size * len(panels), size + cap
    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="black")
    font = max(6.0, cap * 0.42 * 72 / dpi)
    for k, (linear, label) in enumerate(panels):
        ax = fig.add_axes((k * size / width, cap / height, size / width, size / height))
        ax.imshow(srgb_encode(linear), interpolation="nearest", aspect="auto")
        ax.set_axis_off()
        ax.text(0.02, 0.98, label, color="white", fontsize=font * 0.9, va="top", ha="left",
                transform=ax.transAxes)
    a0 = core_bsdf.albedo(core_lobes(stack, np.array([1.0]), model=model))[0]
    from usd_export.names import sanitize

    # sanitised as in the export: no font or mathtext surprises from a user-given name
    name = sanitize(stack.name, "material")
    text = f"{name}   albedo(0\u00b0) = ({', '.join(f'{v:.3f}' for v in a0)})   {model}"
    fig.text(0.01, cap / height / 2, text, color="white", fontsize=font, va="center", ha="left")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue(), img


#: Incident angles of the in-plane slices of ``plot_png``.
PLOT_THETA_I = (0.0, 30.0, 60.0)
#: Models that ``plot_png`` can overlay: every analytic model (the default first) and "mc"
#: (drawn with error bars).
COMPARE_MODELS = MODELS
#: A matplotlib line style: a name ("-", "--") or an (offset, dash pattern) pair.
LineStyle = str | tuple[int, tuple[int, ...]]
#: Line styles of the overlaid analytic models, in the order given.
_COMPARE_STYLES: tuple[LineStyle, ...] = (
    "-.", (0, (5, 2)), (0, (1, 1)), (0, (3, 1, 1, 1, 1, 1)),
)  # fmt: skip


def in_plane_directions(
    theta_i_deg: float, theta_o_deg: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """wi = (sin ti, 0, cos ti) and in-plane wo: theta_o < 0 is the mirror side (phi = 180)."""
    ti = np.radians(theta_i_deg)
    to = np.radians(np.asarray(theta_o_deg, dtype=float))
    wo = np.stack([np.sin(to), np.zeros_like(to), np.cos(to)], axis=-1)
    wi = np.broadcast_to(np.array([np.sin(ti), 0.0, np.cos(ti)]), wo.shape).copy()
    return wi, wo


#: Colours of the R, G and B channels in the plots.
_CHANNEL_COLORS = ("tab:red", "tab:green", "tab:blue")


class _Curve(NamedTuple):
    """One series of a plot: ``values`` (N, C), and standard errors (N, C) for Monte Carlo."""

    label: str
    values: np.ndarray
    style: LineStyle
    err: np.ndarray | None = None


@dataclass(frozen=True)
class _Overlay:
    """What ``plot_png`` draws in every panel: the model, the network, the compared models."""

    stack: Stack
    model: str
    network: Network | None
    compare: tuple[str, ...]
    styles: dict[str, LineStyle]
    mc_samples: int
    seed: int

    def slice(self, theta_i: float, theta_o: np.ndarray, tick: Callable[[], None]) -> list[_Curve]:
        """In-plane f cos(theta_o) at incidence ``theta_i`` (degrees); ticks after each mc run."""
        from tm_core import brdf as core_brdf

        wi, wo = in_plane_directions(theta_i, theta_o)
        cos_o = wo[:, 2:3]
        curves = [_Curve(self.model, core_brdf(self.stack, wi, wo, model=self.model) * cos_o, "-")]
        if self.network is not None:
            curves.append(_Curve(self.network.label, self.network.fcos(wi, wo), "--"))
        for name in self.compare:
            if name == MC_MODEL:
                from tm_core import mc

                est = mc.brdf(self.stack, wi, wo, n_samples=self.mc_samples, seed=self.seed)
                curves.append(_Curve(MC_MODEL, est.value * cos_o, ":", est.stderr * cos_o))
                tick()
            else:
                f = core_brdf(self.stack, wi, wo, model=name)
                curves.append(_Curve(name, f * cos_o, self.styles[name]))
        return curves

    def albedo(self, mu: np.ndarray) -> list[_Curve]:
        """Directional albedo at incident cosines ``mu``."""
        from tm_core import albedo as core_albedo

        curves = [_Curve(self.model, core_albedo(self.stack, mu, model=self.model), "-")]
        if self.network is not None:
            curves.append(_Curve(self.network.label, self.network.albedo(mu), "--"))
        for name in self.compare:
            if name == MC_MODEL:
                from tm_core import mc

                est = mc.albedo(self.stack, mu, n_samples=self.mc_samples, seed=self.seed)
                curves.append(_Curve(MC_MODEL, est.value, ":", est.stderr))
            else:
                curves.append(_Curve(name, core_albedo(self.stack, mu, model=name),
                                     self.styles[name]))
        return curves


def _draw(
    ax: Any, x: np.ndarray, curves: list[_Curve], line: dict[str, Any], bars: dict[str, Any]
) -> None:
    """Draw each channel of each curve: a line (``line`` options) or error bars (``bars``)."""
    for curve in curves:
        for c in range(curve.values.shape[-1]):
            color = _CHANNEL_COLORS[c % 3]
            label = curve.label if c == 0 else None
            if curve.err is None:
                ax.plot(x, curve.values[:, c], linestyle=curve.style, color=color, label=label,
                        **line)
            else:
                ax.errorbar(x, curve.values[:, c], yerr=curve.err[:, c], color=color, label=label,
                            **bars)


def plot_png(
    stack: Stack,
    *,
    model: str = DEFAULT_MODEL,
    network: Network | None = None,
    compare: tuple[str, ...] = (),
    mc_samples: int = PLOT_SAMPLES,
    seed: int = DEFAULT_SEED,
    progress: Callable[[float], None] | None = None,
) -> bytes:
    """Lobe plots as PNG bytes: in-plane f cos(theta_o) at theta_i = 0, 30, 60 degrees, and
    albedo against theta_i, for ``model``, the exported ``network`` and the ``compare`` models.

    Slices are drawn on a symmetric-log axis so that sharp peaks and the broad lobes both show.
    Monte Carlo curves carry +-1 standard error bars (``mc_samples`` walks per point).
    ``progress`` receives the fraction of the panels done.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    for name in compare:
        if name not in COMPARE_MODELS:
            raise ValueError(f"compare: must be among {COMPARE_MODELS}, got {name!r}")
    analytic = [name for name in compare if name != MC_MODEL]
    styles = {n: _COMPARE_STYLES[i % len(_COMPARE_STYLES)] for i, n in enumerate(analytic)}
    overlay = _Overlay(stack, model, network, compare, styles, mc_samples, seed)
    theta_o = np.linspace(-85.0, 85.0, 69)
    theta_a = np.linspace(0.0, 85.0, 18)
    steps = len(PLOT_THETA_I) * (1 + (MC_MODEL in compare)) + 1
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done / steps)

    fig = Figure(figsize=(14, 4), dpi=100)
    axes = fig.subplots(1, len(PLOT_THETA_I) + 1)
    slice_bars = {"fmt": ".", "ms": 2, "elinewidth": 0.6, "alpha": 0.8}
    for ax, ti in zip(axes[:-1], PLOT_THETA_I, strict=False):
        _draw(ax, theta_o, overlay.slice(ti, theta_o, tick), {"lw": 1.2}, slice_bars)
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.set_title(f"f cos\u03b8o, \u03b8i = {ti:g}\u00b0 (mirror side < 0)")
        ax.set_xlabel("\u03b8o (deg)")
        ax.axvline(-ti, color="0.7", lw=0.6)
        ax.grid(alpha=0.3)
        tick()
    axes[0].legend(fontsize=7, loc="upper left")

    ax = axes[-1]
    _draw(ax, theta_a, overlay.albedo(np.cos(np.radians(theta_a))), {}, {"fmt": "o", "ms": 2})
    ax.set_title("albedo")
    ax.set_xlabel("\u03b8i (deg)")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    tick()
    from usd_export.names import sanitize

    fig.suptitle(f"{sanitize(stack.name, 'material')}: lobes of {model}", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()
