"""The look of the previews: procedural environments, their pre-filtered lobe response, and the
display (view) transform.

Environments
------------
World frame: +y up, +z towards the camera, +x to the right of the image.

* ``studio`` (the default): a photographic studio built from closed-form pieces, no image file.
  A grey cyclorama, ``A + B y + C erf(y / (sqrt 2 s))`` (a floor a little darker than the walls,
  a soft horizon, walls brightening upwards), lit by three rectangular softboxes of uniform
  radiance: a key light (upper left, or where ``light`` puts it), a dim fill (right) and a strip
  light above and behind the sphere (a rim on its top edge). See :data:`STUDIO_BOXES`.
* ``sky``: a bright horizon blending into a blue zenith, a dim warm ground (the old default).
* ``uniform``: the same radiance everywhere (the white furnace).

Pre-filtered response
---------------------
Every model is a mixture of GGX lobes, each centred on a direction (the mirror direction of the
view, or the view itself for a retro-reflection lobe). The fast preview shades lobe j with the
"split sum" of real-time look development (Karis 2013, "Real shading in Unreal Engine 4"):

    L_j = albedo_j(mu_i) * Lbar(R_j, alpha_j)

where albedo_j is the lobe's exact directional albedo and Lbar the environment averaged over the
lobe's reflected-direction spread about R_j, GGX's heavy-tailed profile written as a mixture of
three Gaussians (:data:`LOBE_MIXTURE`); the lobe's own shape change with the view (its stretch
and its cut at the horizon) is left out. For these environments each Gaussian is closed form:
a rectangle of uniform radiance blurred by a Gaussian is a product of two erf differences in the
box's angular coordinates, the cyclorama's linear term shrinks by the kernel's mean cosine
``exp(-sigma^2)`` and its step widens to ``sqrt(s^2 + sigma^2)``; ``sky`` depends on y alone, so
its blur is a table over (R_y, sigma) made once by quadrature; ``uniform`` is constant, so a
furnace stays exact. An alpha of 0
(a smooth coat) gives the environment's own radiance in the mirror direction: the softboxes'
sharp reflections.

Display
-------
Scene-linear Rec.709 radiance, scaled by ``2**exposure``, goes through OpenColorIO's built-in
ACES studio config (``ocio://studio-config-latest``), view "ACES 2.0 - SDR 100 nits (Rec.709)"
on the "sRGB - Display": a filmic tone curve that rolls highlights off instead of clipping them.
Without the ``opencolorio`` package the picture falls back to a clamped sRGB encoding (and says
so in its caption).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

__all__ = [
    "ENVIRONMENTS",
    "LOBE_MIXTURE",
    "OCIO_CONFIG",
    "OCIO_DISPLAY",
    "OCIO_VIEW",
    "SIGMA_MAX",
    "STUDIO_BOXES",
    "Softbox",
    "display_encode",
    "environment_radiance",
    "erf",
    "filtered_radiance",
    "lobe_radiance",
    "lobe_sigma",
    "srgb_encode",
    "view_name",
]

ENVIRONMENTS = ("studio", "sky", "uniform")
OCIO_CONFIG = "ocio://studio-config-latest"
OCIO_DISPLAY = "sRGB - Display"
OCIO_VIEW = "ACES 2.0 - SDR 100 nits (Rec.709)"
OCIO_SOURCE = "Linear Rec.709 (sRGB)"

#: Cyclorama: radiance ``A + B y + C erf(y / (sqrt 2 S))``: 0.015 at the floor's nadir, 0.045
#: just below the horizon, 0.075 just above it, 0.105 at the zenith. A dark studio: metals read
#: by their reflections of the softboxes, and ACES keeps the chroma of the darker tones.
_CYC_A, _CYC_B, _CYC_C, _CYC_S = 0.06, 0.03, 0.015, 0.03
#: Edge softness (radians) of the softboxes, so that a mirror shows an anti-aliased edge.
_EDGE = 0.01


@dataclass(frozen=True)
class Softbox:
    """A rectangle of uniform ``radiance`` centred on ``direction`` (world, normalised here),
    ``half_width`` x ``half_height`` radians across, its width horizontal."""

    direction: tuple[float, float, float]
    half_width: float
    half_height: float
    radiance: float

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre c, horizontal axis t and vertical axis b (world unit vectors)."""
        c = np.asarray(self.direction, dtype=float)
        c = c / np.linalg.norm(c)
        t = np.cross(np.array([0.0, 1.0, 0.0]), c)
        nt = np.linalg.norm(t)
        t = np.array([1.0, 0.0, 0.0]) if nt < 1e-9 else t / nt
        return c, t, np.cross(c, t)


#: The studio's softboxes: key (replaced by ``light`` when given), fill, rim strip. The key is
#: small and bright (16 x 21 degrees, radiance 22): a sharp coat's reflection of it stands out
#: inside a rough base's broad highlight, which spreads the same power over a wider lobe.
STUDIO_BOXES = {
    "key": Softbox((-0.5, 0.5, 0.7071), 0.14, 0.18, 22.0),
    "fill": Softbox((0.85, -0.05, 0.52), 0.35, 0.35, 1.0),
    "rim": Softbox((0.0, 0.75, -0.66), 0.65, 0.10, 3.0),
}


def _light_vector(light: tuple[float, float]) -> tuple[float, float, float]:
    t, p = math.radians(light[0]), math.radians(light[1])
    return (math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))


def studio_boxes(light: tuple[float, float] | None) -> list[Softbox]:
    """The softboxes of the studio: the key at ``light`` (theta, phi in degrees, as
    ``pictures.light_direction``) or at its default place; ``None`` leaves the key out."""
    key = STUDIO_BOXES["key"]
    boxes = [STUDIO_BOXES["fill"], STUDIO_BOXES["rim"]]
    if light is not None:
        boxes.insert(0, Softbox(_light_vector(light), key.half_width, key.half_height,
                                key.radiance))
    return boxes


def erf(x: np.ndarray) -> np.ndarray:
    """The error function to 1.5e-7 (Abramowitz and Stegun 7.1.26), in NumPy: importing
    ``scipy.special`` would cost a preview more CPU time than all its erf calls."""
    x = np.asarray(x, dtype=float)
    t = 1.0 / (1.0 + 0.3275911 * np.abs(x))
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741
                                                       + t * (-1.453152027 + t * 1.061405429))))
    return np.sign(x) * (1.0 - poly * np.exp(-x * x))


#: A GGX lobe's spread of reflected directions about its centre, p(theta) = b^2 / (pi (b^2 +
#: theta^2)^2) with b = 2 alpha (the small-angle form of D(h) / 4 with n = v = r), as a mixture of
#: three Gaussians: weights and widths in units of alpha, fitted to its radial mass fraction
#: theta^2 / (b^2 + theta^2) on theta / b in [0, 12] (largest error 0.004), the weights rescaled
#: to sum to 1. Its long tail (the glow of a rough lobe round a bright light) is the third one.
LOBE_MIXTURE = ((0.3879, 1.0202), (0.4649, 2.1152), (0.1472, 5.5616))
#: Widest Gaussian used (radians): a plane Gaussian of width sqrt(2) has the solid angle of the
#: whole sphere, so wider ones stand for a uniform average and are clamped to it.
SIGMA_MAX = float(np.sqrt(2.0))


def lobe_sigma(alpha: np.ndarray | float) -> np.ndarray:
    """Angular widths (K, ...) radians of the :data:`LOBE_MIXTURE` Gaussians for roughness alpha,
    clamped to :data:`SIGMA_MAX`."""
    a = np.asarray(alpha, dtype=float)
    return np.stack([np.minimum(k * a, SIGMA_MAX) for _, k in LOBE_MIXTURE])


def lobe_radiance(
    env: str,
    w: np.ndarray,
    alpha: np.ndarray | float,
    *,
    light: tuple[float, float] | None = None,
    scale: float = 1.0,
) -> np.ndarray:
    """Environment radiance (..., 3) averaged over a GGX lobe of roughness ``alpha`` (...) about
    world directions ``w`` (..., 3): :func:`filtered_radiance` over the :data:`LOBE_MIXTURE`
    Gaussians (alpha 0: the radiance in ``w`` itself, a mirror)."""
    sig = lobe_sigma(alpha)
    total = np.zeros(np.shape(w)[:-1] + (3,))
    for (weight, _), s in zip(LOBE_MIXTURE, sig, strict=True):
        total += weight * filtered_radiance(env, w, s, light=light, scale=scale)
    return total


@cache
def _box_mass_table(n: int = 65) -> tuple[np.ndarray, np.ndarray]:
    """Solid angle caught by a unit plane Gaussian of width sigma in the box's (u, v) angles:
    the integral of N(u) N(v) cos(v) over u in [-pi, pi], v in [-pi/2, pi/2], on a sigma grid."""
    sig = np.linspace(0.0, SIGMA_MAX, n)
    v = np.linspace(-np.pi / 2, np.pi / 2, 2001)
    dv = v[1] - v[0]
    mass = np.ones(n)
    for i, sg in enumerate(sig[1:], start=1):
        s = np.sqrt(sg * sg + _EDGE * _EDGE)
        pv = np.exp(-0.5 * (v / s) ** 2) / (np.sqrt(2 * np.pi) * s)
        mass[i] = float(np.sum(pv * np.cos(v)) * dv) * float(erf(np.pi / (np.sqrt(2.0) * s)))
    mass /= mass[0] if mass[0] > 0 else 1.0
    return sig, mass


def _box_response(box: Softbox, w: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The box's radiance blurred by a Gaussian of width sigma (N,) about directions w (N, 3).

    The Gaussian lives in the box's angles (u, v), where a solid angle is cos(v) du dv; it is
    divided by the solid angle it covers (:func:`_box_mass_table`), so that the blur moves the
    box's power about without losing any."""
    c, t, b = box.frame()
    x, y, z = w @ t, w @ b, w @ c
    u = np.arctan2(x, z)  # azimuth about the box's centre, in the box's horizontal plane
    v = np.arcsin(np.clip(y, -1.0, 1.0))  # elevation above that plane
    s = np.sqrt(2.0) * np.sqrt(sigma * sigma + _EDGE * _EDGE)
    mu_ = 0.5 * (erf((u + box.half_width) / s) - erf((u - box.half_width) / s))
    mv = 0.5 * (erf((v + box.half_height) / s) - erf((v - box.half_height) / s))
    grid, mass = _box_mass_table()
    return box.radiance * mu_ * mv / np.interp(sigma, grid, mass)


def _cyclorama(w: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    y = w[..., 1]
    s = np.sqrt(2.0 * (_CYC_S**2 + sigma * sigma))
    return _CYC_A + _CYC_B * np.exp(-sigma * sigma) * y + _CYC_C * erf(y / s)


def _sky(y: np.ndarray) -> np.ndarray:
    up = np.clip(y, -1.0, 1.0)[..., None]
    zenith = np.array([0.30, 0.45, 0.85])
    horizon = np.array([1.00, 0.97, 0.92])
    ground = np.array([0.22, 0.19, 0.16])
    sky = horizon + (zenith - horizon) * np.sqrt(np.clip(up, 0.0, 1.0))
    return np.where(up >= 0, sky, ground)


@cache
def _sky_table(n_y: int = 129, n_s: int = 33, n_q: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Blurred sky on a grid of (R_y, sigma): zonal Gaussian kernel by a polar quadrature."""
    ys = np.linspace(-1.0, 1.0, n_y)
    sig = np.linspace(0.0, 1.6, n_s)
    # quadrature of a 2-D Gaussian in the tangent plane of R: radius r (Gauss-Laguerre-like
    # midpoints in the Rayleigh CDF) and angle phi
    q = (np.arange(n_q) + 0.5) / n_q
    r_unit = np.sqrt(-2.0 * np.log(1.0 - q))  # Rayleigh quantiles
    phi = (np.arange(16) + 0.5) / 16 * 2 * np.pi
    out = np.empty((n_y, n_s, 3))
    for j, sg in enumerate(sig):
        th = np.minimum(sg * r_unit, np.pi)[:, None]  # (n_q, 1) angle from R
        # y of the rotated direction: R_y cos th + sin th cos(phi) sqrt(1 - R_y^2)
        yy = (ys[:, None, None] * np.cos(th)[None]
              + np.sqrt(1 - ys * ys)[:, None, None] * np.sin(th)[None] * np.cos(phi)[None, None])
        out[:, j] = _sky(yy).mean(axis=(1, 2))
    return ys, out


def _sky_filtered(w: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    _, tab = _sky_table()
    n_y, n_s = tab.shape[:2]
    fy = np.clip((w[..., 1] + 1.0) / 2.0 * (n_y - 1), 0, n_y - 1 - 1e-9)
    fs = np.clip(sigma / 1.6 * (n_s - 1), 0, n_s - 1 - 1e-9)
    iy, is_ = fy.astype(int), fs.astype(int)
    ty, ts = (fy - iy)[..., None], (fs - is_)[..., None]
    return ((1 - ty) * ((1 - ts) * tab[iy, is_] + ts * tab[iy, is_ + 1])
            + ty * ((1 - ts) * tab[iy + 1, is_] + ts * tab[iy + 1, is_ + 1]))


def filtered_radiance(
    env: str,
    w: np.ndarray,
    sigma: np.ndarray | float,
    *,
    light: tuple[float, float] | None = None,
    scale: float = 1.0,
) -> np.ndarray:
    """Environment radiance (..., 3) averaged over a Gaussian lobe of angular width ``sigma``
    (...) radians about world directions ``w`` (..., 3); ``sigma = 0`` is the radiance itself.

    ``light`` places the studio's key softbox (None: no key); ``scale`` multiplies the ``sky``
    and ``uniform`` environments (the studio is in absolute units).
    """
    w = np.asarray(w, dtype=float)
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), w.shape[:-1])
    if env == "uniform":
        return np.full(w.shape[:-1] + (3,), float(scale))
    if env == "sky":
        return scale * _sky_filtered(w, sig)
    if env != "studio":
        raise ValueError(f"env: must be one of {ENVIRONMENTS}, got {env!r}")
    total = _cyclorama(w, sig)
    for box in studio_boxes(light):
        total = total + _box_response(box, w, sig)
    return np.repeat(total[..., None], 3, axis=-1)


def environment_radiance(
    env: str, w: np.ndarray, scale: float = 1.0, light: tuple[float, float] | None = None
) -> np.ndarray:
    """Radiance (..., 3) of the environment in world directions ``w`` (..., 3); +y is up.

    ``uniform``: ``scale`` everywhere (the white furnace). ``sky``: a bright horizon blending into
    a blue zenith above, a dim warm ground below, scaled by ``scale``. ``studio``: the cyclorama
    and softboxes (module docstring), with the key at ``light``.
    """
    w = np.asarray(w, dtype=float)
    if env == "sky":
        return scale * _sky(w[..., 1])
    return filtered_radiance(env, w, 0.0, light=light, scale=scale)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Clamp linear values to [0, 1] and apply the sRGB transfer function (IEC 61966-2-1)."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


@cache
def _ocio_processor() -> Any | None:
    """OpenColorIO's CPU processor for the view transform, or None without the package."""
    try:
        # optional at run time (a clamped sRGB fallback), so the checker may not find it either
        import PyOpenColorIO as ocio  # type: ignore[import-not-found, unused-ignore]
    except ImportError:
        return None
    config = ocio.Config.CreateFromFile(OCIO_CONFIG)
    transform = ocio.DisplayViewTransform(src=OCIO_SOURCE, display=OCIO_DISPLAY, view=OCIO_VIEW)
    return config.getProcessor(transform).getDefaultCPUProcessor()


def view_name() -> str:
    """The view transform :func:`display_encode` applies, as a caption names it."""
    return "ACES 2.0 SDR (OCIO)" if _ocio_processor() is not None else "sRGB, clamped"


def display_encode(linear: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Display values in [0, 1] (..., 3) of scene-linear Rec.709 ``linear`` times 2**exposure,
    through the ACES 2.0 SDR view of OpenColorIO's studio config (clamped sRGB without OCIO)."""
    x = np.asarray(linear, dtype=float) * 2.0**exposure
    proc = _ocio_processor()
    if proc is None:
        return srgb_encode(x)
    buf = np.ascontiguousarray(np.maximum(x, 0.0).reshape(-1, 3), dtype=np.float32)
    proc.applyRGB(buf)
    return np.clip(buf.reshape(x.shape).astype(float), 0.0, 1.0)
