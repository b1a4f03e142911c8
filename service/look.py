"""The look of the previews: procedural environments, their pre-filtered lobe response, and the
display (view) transform.

Environments
------------
World frame: +y up, +z towards the camera, +x to the right of the image.

* ``studio`` (the default): a photographic studio built from closed-form pieces, no image file.
  A grey cyclorama, ``A + B y + C erf(y / (sqrt 2 s))`` (a floor a little darker than the walls,
  a soft horizon at scene mid-grey 0.18, walls brightening upwards), lit by three rectangular
  softboxes of uniform radiance: a key light (upper left, or where ``light`` puts it), a dim fill
  (right) and a strip light above and behind the sphere (a rim on its top edge). See
  :data:`STUDIO_CYCLORAMA` and :data:`STUDIO_BOXES`.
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
ACES 1.3 studio config (:data:`OCIO_CONFIG`), view "ACES 1.0 - SDR Video" on the "sRGB -
Display": a filmic tone curve (scene 0.18 to display 0.356) that rolls highlights off up to
about scene 16 instead of clipping them at 1. ACES 2.0's SDR view ("ACES 2.0 - SDR 100 nits
(Rec.709)", the newer config's default) was the default before: its path to white takes the
colour out of every bright tone, so gold could not be both bright and saturated (measured on
the Johnson and Christy gold, :data:`REFERENCE_GOLD_F0`: ACES 2.0 keeps 85 % of its CIE 1976
u'v' saturation up to display L* 54, ACES 1.0 up to L* 70, a clamped sRGB encoding up to L* 90;
benchmarks/look_gold.py, docs/previews.md). Without the ``opencolorio`` package the picture
falls back to a clamped sRGB encoding (and says so in its caption).

Measuring the look
------------------
:func:`display_luv` gives CIE 1976 L*, the u'v' saturation s_uv and the hue h_uv of displayed
sRGB values: s_uv and h_uv depend on chromaticity only, so a colour and a darker or brighter copy
of it measure alike, and a view transform's loss of colour is their drop. :func:`sphere_colour`
measures a sphere's brightness and its highlight's colour that way; the tests hold a gold
sphere's highlight to :data:`REFERENCE_GOLD_F0`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "ACES_1_VIEW",
    "ACES_2_VIEW",
    "ENVIRONMENTS",
    "LOBE_MIXTURE",
    "OCIO_CONFIG",
    "OCIO_DISPLAY",
    "OCIO_VIEW",
    "REFERENCE_GOLD_F0",
    "SIGMA_MAX",
    "STUDIO_BOXES",
    "STUDIO_CYCLORAMA",
    "VIEW",
    "Cyclorama",
    "OcioView",
    "Softbox",
    "SphereColour",
    "display_encode",
    "display_luv",
    "environment_radiance",
    "erf",
    "filtered_radiance",
    "lobe_radiance",
    "lobe_sigma",
    "sphere_colour",
    "srgb_encode",
    "view_name",
]

ENVIRONMENTS = ("studio", "sky", "uniform")
OCIO_DISPLAY = "sRGB - Display"
OCIO_SOURCE = "Linear Rec.709 (sRGB)"


class OcioView(NamedTuple):
    """A view of one of OpenColorIO's built-in configs on its "sRGB - Display"; ``caption`` is
    how a picture's caption names it."""

    config: str
    view: str
    caption: str


#: The preview's view: ACES 1.0 SDR of the built-in ACES 1.3 studio config, named by its version
#: (not "-latest", which is now the ACES 2.0 config): the same picture from OpenColorIO >= 2.4.
ACES_1_VIEW = OcioView("ocio://studio-config-v2.2.0_aces-v1.3_ocio-v2.4", "ACES 1.0 - SDR Video",
                       "ACES 1.0 SDR (OCIO)")
#: ACES 2.0 SDR of the ACES 2.1 studio config (OpenColorIO >= 2.6): the default before, kept for
#: comparison (benchmarks/look_gold.py).
ACES_2_VIEW = OcioView("ocio://studio-config-v5.0.0_aces-v2.1_ocio-v2.6",
                       "ACES 2.0 - SDR 100 nits (Rec.709)", "ACES 2.0 SDR (OCIO)")
VIEW = ACES_1_VIEW
OCIO_CONFIG, OCIO_VIEW = VIEW.config, VIEW.view

#: Normal-incidence reflectance of gold in linear Rec.709: the Johnson and Christy (1972) n, k
#: (refractiveindex.info main/Au/nk/Johnson, the ``gold`` preset's source, interpolated linearly
#: in wavelength) turned into F0(lambda) = |(N - 1) / (N + 1)|^2, integrated with the CIE 1931
#: 2-degree observer under D65 (1 nm steps, 360-780 nm) and taken to Rec.709 primaries (the
#: derivation: docs/previews.md). Red is above 1: the Rec.709 red weight is negative in the
#: blue-green, where gold reflects little. The reference the look's tests hold a gold sphere to;
#: the 3-band preset's F0 (0.942, 0.704, 0.403) has 84 % of its u'v' saturation.
REFERENCE_GOLD_F0 = (1.0376, 0.7284, 0.3646)


class Cyclorama(NamedTuple):
    """The studio's backdrop: radiance ``a + b y + c erf(y / (sqrt 2 s))`` in the world
    direction of height y; ``s`` (radians) is the horizon's softness."""

    a: float
    b: float
    c: float
    s: float


#: 0.045 at the floor's nadir, 0.135 just below the horizon, 0.225 just above it (the horizon at
#: scene mid-grey 0.18), 0.315 at the zenith. A metal shows what it reflects: in the darker studio
#: used before (a third of these levels) a gold sphere's body sat at display L* 20-35, brown.
#: Read at each render (a script may set another).
STUDIO_CYCLORAMA = Cyclorama(0.18, 0.09, 0.045, 0.03)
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
    cyc = STUDIO_CYCLORAMA
    s = np.sqrt(2.0 * (cyc.s**2 + sigma * sigma))
    return cyc.a + cyc.b * np.exp(-sigma * sigma) * y + cyc.c * erf(y / s)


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
def _ocio_processor(view: OcioView = VIEW) -> Any | None:
    """OpenColorIO's CPU processor for ``view``, or None without the package."""
    try:
        # optional at run time (a clamped sRGB fallback), so the checker may not find it either
        import PyOpenColorIO as ocio  # type: ignore[import-not-found, unused-ignore]
    except ImportError:
        return None
    config = ocio.Config.CreateFromFile(view.config)
    transform = ocio.DisplayViewTransform(src=OCIO_SOURCE, display=OCIO_DISPLAY, view=view.view)
    return config.getProcessor(transform).getDefaultCPUProcessor()


def view_name(view: OcioView | None = VIEW) -> str:
    """The view transform :func:`display_encode` applies, as a caption names it."""
    if view is None or _ocio_processor(view) is None:
        return "sRGB, clamped"
    return view.caption


def display_encode(
    linear: np.ndarray, exposure: float = 0.0, view: OcioView | None = VIEW
) -> np.ndarray:
    """Display values in [0, 1] (..., 3) of scene-linear Rec.709 ``linear`` times 2**exposure,
    through ``view`` (default: ACES 1.0 SDR of OpenColorIO's ACES 1.3 studio config); ``None``,
    or no OpenColorIO: the clamped sRGB encoding."""
    x = np.asarray(linear, dtype=float) * 2.0**exposure
    proc = None if view is None else _ocio_processor(view)
    if proc is None:
        return srgb_encode(x)
    buf = np.ascontiguousarray(np.maximum(x, 0.0).reshape(-1, 3), dtype=np.float32)
    proc.applyRGB(buf)
    return np.clip(buf.reshape(x.shape).astype(float), 0.0, 1.0)


#: sRGB (Rec.709 primaries, D65) linear RGB to CIE XYZ (IEC 61966-2-1).
_XYZ_FROM_RGB = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                          [0.0193, 0.1192, 0.9505]])
#: u', v' of the D65 white.
_UV_WHITE = (0.1978, 0.4683)


def display_luv(display: np.ndarray) -> np.ndarray:
    """CIE 1976 (L*, s_uv, h_uv) (..., 3) of sRGB-encoded display values (..., 3) in [0, 1].

    L* is the lightness (0-100); s_uv = 13 |(u', v') - (u'_n, v'_n)| the saturation and h_uv the
    hue angle (degrees, [0, 360)) about the D65 white: both depend on the chromaticity alone
    (CIE 15:2004, 8.2.2), so a view's loss of colour at any brightness shows as a drop of s_uv.
    """
    v = np.clip(np.asarray(display, dtype=float), 0.0, 1.0)
    lin = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
    x, y, z = np.moveaxis(lin @ _XYZ_FROM_RGB.T, -1, 0)
    den = np.maximum(x + 15.0 * y + 3.0 * z, 1e-12)
    du, dv = 4.0 * x / den - _UV_WHITE[0], 9.0 * y / den - _UV_WHITE[1]
    lightness = np.where(y > (6 / 29) ** 3, 116.0 * np.cbrt(y) - 16.0, y * (29 / 3) ** 3)
    hue = np.degrees(np.arctan2(dv, du)) % 360.0
    return np.stack([lightness, 13.0 * np.hypot(du, dv), hue], axis=-1)


class SphereColour(NamedTuple):
    """How a sphere's displayed pixels measure (:func:`sphere_colour`): the L* of their mean
    colour, and of the highlight (the brightest quarter of the pixels by L*) the median L*,
    saturation s_uv and hue h_uv (degrees)."""

    mean_lightness: float
    highlight_lightness: float
    highlight_saturation: float
    highlight_hue: float


def sphere_colour(display: np.ndarray) -> SphereColour:
    """:class:`SphereColour` of the display values (P, 3) of a sphere's P pixels."""
    luv = display_luv(display)
    top = luv[:, 0] >= np.percentile(luv[:, 0], 75)
    hl = np.median(luv[top], axis=0)
    return SphereColour(float(display_luv(np.mean(display, axis=0))[0]), float(hl[0]),
                        float(hl[1]), float(hl[2]))
