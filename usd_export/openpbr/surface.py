"""The parts of MaterialX's ``open_pbr_surface`` the OpenPBR target writes, and their evaluator.

The target writes a metal base (``base_metalness`` 1) under an optional coat and an optional
fuzz layer. With transmission, subsurface, thin film and emission at zero and no anisotropy,
the node graph ``NG_open_pbr_surface_surfaceshader`` of MaterialX 1.39.5
(``libraries/bxdf/open_pbr_surface.mtlx``) reduces, for direct light, to::

    fuzz_layer = layer(sheen_bsdf(zeltner), coat_layer)
    coat_layer = layer(dielectric_bsdf(R, weight = coat_weight), metal * tint)
    metal      = generalized_schlick_bsdf(color0 = base_weight base_color,
                                          color82 = specular_color, color90 = 1, exponent 5,
                                          weight = specular_weight, roughness = main alpha)
    tint       = clamp(mix(1, darkening, coat_weight coat_darkening), 0, 1)
                 * clamp(mix(1, coat_color, coat_weight), 0, 1)

with ``layer(top, base) = top + base * throughput(top)`` (``mx_layer_bsdf``), and, from the
graph's float nodes and the pbrlib GLSL functions (``mx_generalized_schlick_bsdf``,
``mx_dielectric_bsdf``, ``mx_sheen_bsdf``, ``lib/mx_microfacet_specular.glsl``,
``lib/mx_microfacet_sheen.glsl``):

* roughness -> alpha: ``open_pbr_anisotropy`` gives alpha = roughness^2; the coat roughens the
  base: r_eff = mix(r_s, min(1, 2 r_c^4 + r_s^4)^(1/4), coat_weight).
* metal Fresnel (Hoffman's F82 form of the generalized Schlick curve), x = V.H:
  F = F0 + (1 - F0) (1 - x)^5 - a x (1 - x)^6,
  a = (F0 + (1 - F0) (6/7)^5) (1 - F82) 7^7 / 6^6.
* coat: exact dielectric Fresnel of ``coat_ior`` at V.H; throughput
  1 - coat_weight (F0 A + B) comp, with (A, B) MaterialX's analytic split-sum fit of the GGX
  albedo at (N.V, alpha_c), F0 = ((n - 1) / (n + 1))^2 and comp the energy compensation at the
  coat's Fresnel (so the throughput depends on V.H, as in GLSL).
* darkening = (1 - K) / (1 - E K), K = 1 - (1 - F0) / n^2, E = base_color specular_weight.
* fuzz (``sheen_bsdf`` mode zeltner, roughness clamped to [0.01, 1]): response
  fuzz_weight E_s(N.V) fuzz_color D_ltc(L), throughput 1 - fuzz_weight E_s(N.V) (grey).

Each microfacet lobe is ``D G2 F comp / (4 N.V)`` (f cos(theta_o), the form of
:func:`usd_export.network.evaluate`), with the NDF and Lambda of :mod:`tm_core.kernels.ggx`
(MaterialX's G2 is the height-correlated 1 / (1 + Lambda_V + Lambda_L)), MaterialX's Ess fit and
compensation from :mod:`usd_export.network`, and the dielectric Fresnel of
:mod:`tm_core.kernels.fresnel`. Directional albedos integrate the same expressions with
:func:`usd_export.network.vndf_quadrature` (the coat's throughput depends only on V.H and N.V,
so it rides on the metal lobe's nodes; the LTC of the fuzz integrates to 1 on the hemisphere).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from tm_core.kernels import ggx
from tm_core.kernels.fresnel import fresnel_dielectric
from usd_export import network

__all__ = [
    "FUZZ_ROUGHNESS_MIN",
    "METAL_EXPONENT",
    "OpenPBRSurface",
    "albedo",
    "coat_alpha",
    "evaluate",
    "f82_tint",
    "hoffman_schlick",
    "main_alpha",
    "part_albedos",
    "zeltner_albedo",
]

#: ``generalized_schlick_bsdf``'s default exponent, which the graph's metal lobe keeps.
METAL_EXPONENT = 5.0
#: ``mx_sheen_bsdf`` clamps the zeltner roughness to [0.01, 1] ("range of original impl.").
FUZZ_ROUGHNESS_MIN = 0.01
#: Hoffman's F82 form: the tint is applied at cos = 1/7 (about 81.8 deg).
_COS_82 = 1.0 / 7.0
_F82_FACTOR = 1.0 / (_COS_82 * (1.0 - _COS_82) ** 6)


@dataclass(frozen=True, slots=True)
class OpenPBRSurface:
    """The ``open_pbr_surface`` inputs the OpenPBR target writes (the others keep defaults).

    base_color : (3,) in [0, 1]        metal reflectance at normal incidence (F0)
    specular_color : (3,) in [0, 1]    metal edge tint: F at ~82 deg over the Schlick curve's
    specular_roughness : [0, 1]        alpha = roughness^2 (before the coat's roughening)
    coat_weight : [0, 1]               0 (no coat) or 1 in the fits
    coat_color : (3,) in [0, 1]        tint of everything under the coat (its absorption)
    coat_roughness : [0, 1]            alpha_c = roughness^2
    coat_ior : > 0                     the coat's index relative to the ambient medium
    coat_darkening : [0, 1]            weight of the graph's internal-reflection darkening
    fuzz_weight, fuzz_color, fuzz_roughness : the sheen layer on top (weight 0: none)
    base_weight = specular_weight = base_metalness = 1 are written as such.
    """

    base_color: tuple[float, float, float]
    specular_color: tuple[float, float, float]
    specular_roughness: float
    coat_weight: float = 0.0
    coat_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    coat_roughness: float = 0.0
    coat_ior: float = 1.5
    coat_darkening: float = 1.0
    fuzz_weight: float = 0.0
    fuzz_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    fuzz_roughness: float = 0.5

    def inputs(self) -> tuple[tuple[str, str, float | tuple[float, ...]], ...]:
        """(MaterialX input name, MaterialX type, value) of every input written, in order.

        The coat's and the fuzz's inputs are written only when their weight is not 0, so that a
        bare metal carries no inputs without effect."""
        out: list[tuple[str, str, float | tuple[float, ...]]] = [
            ("base_weight", "float", 1.0),
            ("base_color", "color3", tuple(self.base_color)),
            ("base_metalness", "float", 1.0),
            ("specular_weight", "float", 1.0),
            ("specular_color", "color3", tuple(self.specular_color)),
            ("specular_roughness", "float", float(self.specular_roughness)),
        ]
        if self.coat_weight > 0:
            out += [("coat_weight", "float", float(self.coat_weight)),
                    ("coat_color", "color3", tuple(self.coat_color)),
                    ("coat_roughness", "float", float(self.coat_roughness)),
                    ("coat_ior", "float", float(self.coat_ior)),
                    ("coat_darkening", "float", float(self.coat_darkening))]
        if self.fuzz_weight > 0:
            out += [("fuzz_weight", "float", float(self.fuzz_weight)),
                    ("fuzz_color", "color3", tuple(self.fuzz_color)),
                    ("fuzz_roughness", "float", float(self.fuzz_roughness))]
        return tuple(out)

    def to_dict(self) -> dict[str, float | list[float]]:
        """The inputs as a JSON-able mapping (the CLI's ``--json`` report)."""
        return {name: (list(v) if isinstance(v, tuple) else v) for name, _, v in self.inputs()}


def hoffman_schlick(x: np.ndarray, f0: np.ndarray, f82: np.ndarray) -> np.ndarray:
    """``mx_fresnel_hoffman_schlick`` with F90 = 1 and exponent 5 (the graph's metal lobe).

    x : (...) V.H, clamped to [0, 1]; f0, f82 : (C,) or broadcasting (..., C). Returns (..., C).
    """
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)[..., None]
    s82 = (1.0 - _COS_82) ** METAL_EXPONENT
    a = (f0 + (1.0 - f0) * s82) * (1.0 - f82) * _F82_FACTOR
    m = 1.0 - x
    m5 = m * m * m * m * m            # (1 - x)^METAL_EXPONENT, multiplied out (a third the time)
    return f0 + (1.0 - f0) * m5 - a * (x * m5 * m)


def f82_tint(f0: np.ndarray, f_82: np.ndarray) -> np.ndarray:
    """The ``specular_color`` (F82 tint) that makes :func:`hoffman_schlick` pass through
    ``f_82`` at cos = 1/7: the curve there is (F0 + (1 - F0) (6/7)^5) F82."""
    return np.asarray(f_82, dtype=float) / (f0 + (1.0 - f0) * (1.0 - _COS_82) ** METAL_EXPONENT)


def zeltner_albedo(cos_v: np.ndarray, roughness: float) -> np.ndarray:
    """``mx_zeltner_sheen_dir_albedo``: Gaussian fit of the zeltner sheen's directional albedo."""
    x = np.asarray(cos_v, dtype=float)
    y = float(np.clip(roughness, FUZZ_ROUGHNESS_MIN, 1.0))
    s = y * (0.0206607 + 1.58491 * y) / (0.0379424 + y * (1.32227 + y))
    m = y * (-0.193854 + y * (-1.14885 + y * (1.7932 - 0.95943 * y * y))) / (0.046391 + y)
    o = y * (0.000654023 + (-0.0207818 + 0.119681 * y) * y) / (1.26264 + y * (-1.92021 + y))
    return np.exp(-0.5 * np.square((x - m) / s)) / (s * np.sqrt(2.0 * np.pi)) + o


def _zeltner_ltc(wi: np.ndarray, wo: np.ndarray, cos_v: np.ndarray, roughness: float
                 ) -> np.ndarray:
    """``mx_zeltner_sheen_brdf``: the LTC density of L (it integrates to 1 over the hemisphere)."""
    y = float(np.clip(roughness, FUZZ_ROUGHNESS_MIN, 1.0))
    x = cos_v
    a_inv = (2.58126 * x + 0.813703 * y) * y / (1.0 + 0.310327 * x * x + 2.60994 * x * y)
    b_inv = (np.sqrt(1.0 - x) * (y - 1.0) * y**3
             / (0.0000254053 + 1.71228 * x - 1.71506 * x * y + 1.34174 * y * y))
    # Basis with X in the plane of V and N (any X at normal incidence: b_inv = 0 there).
    tx = wi[..., :2]
    tn = np.linalg.norm(tx, axis=-1, keepdims=True)
    ex = np.where(tn > 0, tx / np.where(tn > 0, tn, 1.0), np.array([1.0, 0.0]))
    lx = np.sum(wo[..., :2] * ex, axis=-1)
    ly = wo[..., 1] * ex[..., 0] - wo[..., 0] * ex[..., 1]
    lz = wo[..., 2]
    w = np.stack([a_inv * lx + b_inv * lz, a_inv * ly, lz], axis=-1)
    len2 = np.sum(w * w, axis=-1)
    return np.maximum(lz, 0.0) / np.pi * np.square(a_inv / len2)


def main_alpha(s: OpenPBRSurface) -> float:
    """The metal's alpha: the graph's coat-roughened roughness, squared."""
    rs, rc, wc = s.specular_roughness, s.coat_roughness, s.coat_weight
    coated = min(1.0, 2.0 * rc**4 + rs**4) ** 0.25
    return float(np.clip((rs + (coated - rs) * wc) ** 2, network.EPS, 1.0))


def coat_alpha(s: OpenPBRSurface) -> float:
    return float(np.clip(s.coat_roughness**2, network.EPS, 1.0))


def _f0(ior: float) -> float:
    return ((ior - 1.0) / (ior + 1.0)) ** 2


def _tint(s: OpenPBRSurface) -> np.ndarray:
    """The colour the graph multiplies the metal's response by (darkening and coat colour)."""
    base = np.asarray(s.base_color, dtype=float)
    f0 = _f0(s.coat_ior)
    k = 1.0 - (1.0 - f0) / s.coat_ior**2
    dark = (1.0 - k) / (1.0 - base * k)
    mod = 1.0 + (dark - 1.0) * (s.coat_weight * s.coat_darkening)
    att = 1.0 + (np.asarray(s.coat_color, dtype=float) - 1.0) * s.coat_weight
    return np.clip(mod, 0.0, 1.0) * np.clip(att, 0.0, 1.0)


def _coat_throughput(s: OpenPBRSurface, vdh: np.ndarray, cos_v: np.ndarray) -> np.ndarray:
    """``bsdf.throughput`` of the coat's dielectric_bsdf at V.H and N.V (...) -> (...)."""
    if s.coat_weight < network.EPS:
        return np.ones_like(np.asarray(vdh, dtype=float))
    a = coat_alpha(s)
    fc = fresnel_dielectric(vdh, np.asarray(s.coat_ior))
    e = network.ess_analytic(cos_v, a)
    comp = 1.0 + fc * (1.0 - e) / e
    ab = _split_sum(cos_v, a)
    return 1.0 - s.coat_weight * (_f0(s.coat_ior) * ab[..., 0] + ab[..., 1]) * comp


def _split_sum(cos_v: np.ndarray, alpha: float) -> np.ndarray:
    """(A, B) of MaterialX's GGX albedo fit ``mx_ggx_dir_albedo_analytic``, E = F0 A + F90 B,
    each clipped to [0, 1] as in GLSL; A + B is :func:`usd_export.network.ess_analytic`.

    Restated from MaterialX's GLSL until ``usd_export.network`` makes its split-sum terms public
    (its ``ess_analytic`` returns only their sum); a test checks A + B against it."""
    x = np.clip(np.asarray(cos_v, dtype=float), network.EPS, 1.0)
    y = float(np.clip(alpha, network.EPS, 1.0))
    x2, y2 = x * x, y * y
    num_a = (0.1003 - 0.6303 * x + 9.748 * y - 2.038 * x * y + 29.34 * x2 - 8.245 * y2
             - 26.44 * x2 * y + 19.99 * x * y2 - 5.448 * x2 * y2)
    num_b = (0.9345 - 2.323 * x + 2.229 * y - 3.748 * x * y + 1.424 * x2 - 0.7684 * y2
             + 1.436 * x2 * y + 0.2913 * x * y2 + 0.6286 * x2 * y2)
    den_a = (1.0 - 1.765 * x + 8.263 * y + 11.53 * x * y + 28.96 * x2 - 7.507 * y2
             - 36.11 * x2 * y + 15.86 * x * y2 + 33.37 * x2 * y2)
    den_b = (1.0 + 0.2281 * x + 15.94 * y - 55.83 * x * y + 13.08 * x2 + 41.26 * y2
             + 54.9 * x2 * y + 300.2 * x * y2 - 285.1 * x2 * y2)
    return np.stack([np.clip(num_a / den_a, 0.0, 1.0), np.clip(num_b / den_b, 0.0, 1.0)], axis=-1)


def _lobe_terms(v: np.ndarray, wo: np.ndarray, alpha: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """V.H, N.V and D G2 / (4 N.V) of a GGX lobe (cosines clamped as in GLSL)."""
    h = ggx.normalize(v + wo)
    cos_v = np.clip(v[..., 2], network.EPS, 1.0)
    cos_l = np.clip(wo[..., 2], network.EPS, 1.0)
    vdh = np.clip(np.sum(v * h, axis=-1), network.EPS, 1.0)
    a = np.asarray(alpha)
    g2 = 1.0 / (1.0 + ggx.smith_lambda(cos_v, a) + ggx.smith_lambda(cos_l, a))
    return vdh, cos_v, ggx.ndf(h[..., 2], a) * g2 / (4.0 * cos_v)


def evaluate(s: OpenPBRSurface, wi: np.ndarray, wo: np.ndarray, coat_reflection: bool = True
             ) -> np.ndarray:
    """f cos(theta_o) of ``s`` under direct light, as MaterialX 1.39.5's GLSL computes it.

    Parameters
    ----------
    s : OpenPBRSurface
    wi : (..., 3) unit vectors   direction to the viewer (V), local frame, z = normal
    wo : (..., 3) unit vectors   direction to the light (L); broadcasts with ``wi``
    coat_reflection : bool       False: leave out the coat's own reflection (its throughput,
                                 tint and roughening stay), the part the fit does not vary

    Returns
    -------
    (..., 3) ndarray   0 where either direction is below the horizon.
    """
    wi, wo = np.broadcast_arrays(np.asarray(wi, dtype=float), np.asarray(wo, dtype=float))
    f0 = np.asarray(s.base_color, dtype=float)
    f82 = np.asarray(s.specular_color, dtype=float)
    vdh, cos_v, dg = _lobe_terms(wi, wo, main_alpha(s))
    fm = hoffman_schlick(vdh, f0, f82)
    metal = (dg[..., None] * fm * network.compensation(cos_v, main_alpha(s), fm)) * _tint(s)
    out = metal * _coat_throughput(s, vdh, cos_v)[..., None]
    if coat_reflection and s.coat_weight >= network.EPS:
        a = coat_alpha(s)
        _, _, dgc = _lobe_terms(wi, wo, a)
        fc = fresnel_dielectric(vdh, np.asarray(s.coat_ior))
        coat = dgc * fc * network.compensation(cos_v, a, fc[..., None])[..., 0] * s.coat_weight
        out = out + coat[..., None]
    if s.fuzz_weight >= network.EPS:
        es = zeltner_albedo(cos_v, s.fuzz_roughness) * s.fuzz_weight
        ltc = _zeltner_ltc(wi, wo, cos_v, s.fuzz_roughness)
        out = (es * ltc)[..., None] * np.asarray(s.fuzz_color) + (1.0 - es)[..., None] * out
    up = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    return np.where(up[..., None], out, 0.0)


@functools.lru_cache(maxsize=64)
def _quadrature(mu: bytes, alpha: float, n_phi: int, n_t: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`usd_export.network.vndf_quadrature` of one alpha at the cosines ``mu`` (float64
    bytes), cached: a fit varies the other parameters far more often than the roughness."""
    x, w, _ = network.vndf_quadrature(np.frombuffer(mu, dtype=float), alpha, n_phi, n_t)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def albedo(s: OpenPBRSurface, cos_theta: np.ndarray, n_phi: int = 16, n_t: int = 16
           ) -> np.ndarray:
    """Directional albedo (..., 3) of ``s`` at view cosines ``cos_theta`` (...), in (0, 1].

    The integral over light directions of :func:`evaluate`, by the VNDF quadrature of each
    microfacet lobe (:func:`usd_export.network.vndf_quadrature`; the same accuracy).
    """
    return np.sum(part_albedos(s, cos_theta, n_phi, n_t), axis=0)


def part_albedos(s: OpenPBRSurface, cos_theta: np.ndarray, n_phi: int = 16, n_t: int = 16
                 ) -> np.ndarray:
    """The albedo of each part as it reaches the viewer, (3, ..., 3): the metal (under the
    coat's throughput and tint and the fuzz's throughput), the coat's reflection (under the
    fuzz's throughput) and the fuzz; they sum to :func:`albedo`."""
    mu = np.asarray(cos_theta, dtype=float)
    flat = np.clip(mu.reshape(-1), network.EPS, 1.0)
    am = main_alpha(s)
    x, w = _quadrature(flat.tobytes(), am, n_phi, n_t)                  # (M, Q)
    f0 = np.asarray(s.base_color, dtype=float)
    fm = hoffman_schlick(x, f0, np.asarray(s.specular_color, dtype=float))   # (M, Q, 3)
    comp = network.compensation(flat[:, None], am, fm)
    thr = _coat_throughput(s, x, flat[:, None])[..., None]
    metal = np.sum(w[..., None] * fm * comp * thr, axis=1) * _tint(s)    # (M, 3)
    coat = np.zeros_like(metal)
    fuzz = np.zeros_like(metal)
    if s.coat_weight >= network.EPS:
        a = coat_alpha(s)
        xc, wc = _quadrature(flat.tobytes(), a, n_phi, n_t)
        fc = fresnel_dielectric(xc, np.asarray(s.coat_ior))
        comp_c = network.compensation(flat[:, None], a, fc[..., None])[..., 0]
        coat = coat + (s.coat_weight * np.sum(wc * fc * comp_c, axis=1))[:, None]
    if s.fuzz_weight >= network.EPS:
        es = (zeltner_albedo(flat, s.fuzz_roughness) * s.fuzz_weight)[:, None]
        fuzz = es * np.asarray(s.fuzz_color, dtype=float)
        metal, coat = (1.0 - es) * metal, (1.0 - es) * coat
    return np.stack([metal, coat, fuzz]).reshape((3,) + mu.shape + (3,))
