"""The NumPy evaluator of the exported network against first principles and MaterialX's source."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from usd_export import network as nw
from usd_export.network import GSLobe


def _hemisphere(n: int = 500):
    """Midpoint grid over the upper hemisphere: directions (n, 2n, 3) and solid angles (n, 2n)."""
    t = (np.arange(n) + 0.5) / n * np.pi / 2
    p = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * np.pi
    T, P = np.meshgrid(t, p, indexing="ij")
    wo = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    return wo, np.sin(T) * (np.pi / 2 / n) * (np.pi / n)


def _brute_albedo(lobes, mu, n=500):
    wo, dw = _hemisphere(n)
    wi = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    return np.einsum("ijc,ij->c", nw.evaluate(lobes, wi, wo), dw)


def _true_ess(mu, alpha, n=500):
    """Albedo of D G2 / (4 mu) (height-correlated G2, F = 1, no compensation) by brute force."""
    wo, dw = _hemisphere(n)
    wi = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    h = wi + wo
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    a2 = alpha**2
    d = a2 / (np.pi * (h[..., 2] ** 2 * (a2 - 1) + 1) ** 2)
    def lam(c):
        return 0.5 * (np.sqrt(1 + a2 * (1 - c * c) / (c * c)) - 1)

    g2 = 1 / (1 + lam(mu) + lam(wo[..., 2]))
    return float(np.sum(d * g2 / (4 * mu) * dw))


@pytest.mark.parametrize(("alpha", "comp"), [(0.2, 1.02), (0.5, 1.22), (1.0, 2.1)])
def test_compensation_at_normal_incidence_is_as_documented(alpha, comp):
    # docs/export.md, section 9: about 1.02, 1.22 and 2.1 for F = 0.5
    assert nw.compensation(1.0, alpha, np.array([0.5]))[0] == pytest.approx(comp, abs=0.035)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 1.0])
@pytest.mark.parametrize("mu", [1.0, 0.5, 0.2])
def test_materialx_ess_fit_is_the_true_single_scattering_albedo(alpha, mu):
    # the rational fit MaterialX uses for Ess approximates the exact integral to within 0.03
    # (e.g. mu 0.2, alpha 0.1: fit 0.931, exact 0.905; mu 1, alpha 0.1: fit 1.002 > 1). We
    # reproduce the fit, not the exact value, because MaterialX's compensation uses the fit.
    assert nw.ess_analytic(mu, alpha) == pytest.approx(_true_ess(mu, alpha), abs=0.03)


@pytest.mark.parametrize("alpha", [0.2, 0.6, 1.0])
@pytest.mark.parametrize("c", [0.3, 1.0])
def test_constant_colour_lobe_integrates_to_c_ess_plus_compensation(alpha, c):
    # F = c everywhere: albedo = c Ess + c^2 (1 - Ess_fit) / Ess_fit * Ess (Turquin compensation)
    mu = 0.6
    lobe = [GSLobe((c,) * 3, (c,) * 3, 5.0, alpha)]
    ess, fit = _true_ess(mu, alpha), float(nw.ess_analytic(mu, alpha))
    expected = c * ess + c * c * (1 - fit) / fit * ess
    got = _brute_albedo(lobe, mu)
    np.testing.assert_allclose(got, expected, rtol=2e-3)
    if c == 1.0:   # white furnace: the compensated white lobe keeps all but ~2 % of the energy
        np.testing.assert_allclose(got, 1.0, atol=0.02)


@pytest.mark.parametrize(("alpha", "retro"), [(0.05, False), (0.3, True), (1.0, False)])
def test_vndf_quadrature_albedo_matches_brute_force(alpha, retro):
    lobe = [GSLobe((0.5, 0.2, 1.0), (0.9, 0.6, 1.0), 3.0, alpha, retro, 0.7)]
    for mu in (1.0, 0.5, 0.2):
        tol = 3e-3 if alpha == 0.05 else 6e-4   # the brute-force grid under-resolves alpha 0.05
        np.testing.assert_allclose(nw.albedo(lobe, np.array([mu]))[0], _brute_albedo(lobe, mu),
                                   atol=tol)


def test_quadrature_converges():
    mu = np.cos(np.radians([0.0, 30.0, 60.0, 75.0, 85.0]))
    for alpha in (1e-4, 0.05, 0.3, 1.0):
        ref = nw.schlick_moments(*nw.vndf_quadrature(mu, alpha, 128, 128)[:2], 3.0)
        got = nw.schlick_moments(*nw.vndf_quadrature(mu, alpha)[:2], 3.0)
        np.testing.assert_allclose(got, ref, atol=1e-3)


def test_retro_lobe_is_the_mirror_lobe_seen_from_the_flipped_viewer():
    wi = np.array([np.sin(0.7), 0.0, np.cos(0.7)])
    wo = np.array([[0.3, 0.2, np.sqrt(1 - 0.13)], [-0.5, 0.1, np.sqrt(1 - 0.26)]])
    mirror = GSLobe((0.5,) * 3, (0.9,) * 3, 2.0, 0.4)
    retro = GSLobe((0.5,) * 3, (0.9,) * 3, 2.0, 0.4, True)
    flip = wi * np.array([-1, -1, 1])
    np.testing.assert_allclose(nw.evaluate([retro], wi, wo), nw.evaluate([mirror], flip, wo))
    # its peak is at the retro direction: the viewer's own direction
    assert nw.evaluate([retro], wi, wi)[0] > nw.evaluate([retro], wi, flip)[0]


def test_schlick_endpoints_and_sum_and_horizon():
    c0, c90 = np.array([0.2, 0.3, 0.4]), np.array([0.9, 0.8, 0.7])
    np.testing.assert_allclose(nw.schlick(np.array(1.0), c0, c90, 5.0), c0)
    np.testing.assert_allclose(nw.schlick(np.array(0.0), c0, c90, 5.0), c90)
    a, b = GSLobe((0.2,) * 3, (0.5,) * 3, 4.0, 0.3), GSLobe((0.1,) * 3, (0.1,) * 3, 5.0, 0.8, True)
    wi = np.array([0.5, 0.0, np.sqrt(0.75)])
    wo = np.array([[-0.4, 0.1, np.sqrt(0.83)], [0.3, 0.0, -np.sqrt(0.91)]])
    np.testing.assert_allclose(nw.evaluate([a, b], wi, wo),
                               nw.evaluate([a], wi, wo) + nw.evaluate([b], wi, wo))
    assert np.all(nw.evaluate([a, b], wi, wo)[1] == 0.0)


def test_ess_coefficients_are_the_installed_materialx_ones():
    import MaterialX

    src = (Path(MaterialX.__file__).parent / "libraries/pbrlib/genglsl/lib/"
           "mx_microfacet_specular.glsl").read_text()
    body = src[src.index("mx_ggx_dir_albedo_analytic"):]
    body = body[: body.index("vec2 AB")]
    rows = [[float(v) for v in m.split(",")] for m in re.findall(r"vec4\(([^)]*)\)", body)]
    np.testing.assert_array_equal(np.array(rows), nw._ESS_COEFFS)
    # and the compensation / Fresnel forms we restate
    assert "return 1.0 + Fss * (1.0 - Ess) / Ess;" in src
    assert "mix(fd.F0, fd.F90, pow(1.0 - x, fd.exponent)) - a * x * mx_pow6(1.0 - x)" in src
    assert "(vec3(1.0) - fd.F82)" in src   # so the F82 term vanishes for color82 = 1


# --- the node tree --------------------------------------------------------------------------

_COAT = nw.DielectricBsdf(1.5, 0.3)
_BASE = nw.Add((GSLobe((0.5,), (1.0,), 5.0, 0.2), nw.OrenNayarBsdf((0.3, 0.2, 0.1), 0.5)))


def test_topology_depends_on_categories_and_input_names_only():
    a = nw.Network(nw.Layer(_COAT, _BASE))
    b = nw.Network(nw.Layer(nw.DielectricBsdf(1.3, 0.01, 0.5), nw.Add((
        GSLobe((0.1, 0.2, 0.3), (0.9, 0.8, 0.7), 2.0, 0.7, weight=0.4),
        nw.OrenNayarBsdf((0.0,), 0.0)))))
    assert a.topology == b.topology and hash(a.topology) == hash(b.topology)
    retro = nw.Network(nw.Layer(_COAT, nw.Add((GSLobe((0.5,), (1.0,), 5.0, 0.2, True),
                                               nw.OrenNayarBsdf((0.3,), 0.5)))))
    swapped = nw.Network(nw.Layer(_COAT, nw.Add(tuple(reversed(_BASE.parts)))))
    assert len({a.topology, retro.topology, swapped.topology,
                nw.Network(_BASE).topology}) == 4
    assert [lf.category for lf in a.leaves] == ["dielectric_bsdf", "generalized_schlick_bsdf",
                                                "oren_nayar_diffuse_bsdf"]


def test_leaf_inputs_are_materialx_names_types_and_values():
    gs = {n: (t, v) for n, t, v in GSLobe((0.5,), (1.0,), 5.0, 0.2, weight=0.3).inputs()}
    assert gs == {"weight": ("float", 0.3), "color0": ("color3", (0.5, 0.5, 0.5)),
                  "color90": ("color3", (1.0, 1.0, 1.0)), "exponent": ("float", 5.0),
                  "roughness": ("vector2", (0.2, 0.2))}
    assert ("retroreflective", "boolean", True) in GSLobe((0.5,), (1.0,), 5.0, 0.2, True).inputs()
    assert ("scatter_mode", "string", "R") in _COAT.inputs()


def test_sum_network_evaluates_like_the_lobes():
    lobes = [GSLobe((0.5, 0.4, 0.3), (1.0, 1.0, 1.0), 5.0, 0.3),
             GSLobe((0.1, 0.2, 0.3), (0.2, 0.3, 0.4), 2.0, 0.6, True, 0.7)]
    rng = np.random.default_rng(3)
    wo = rng.normal(size=(64, 3))
    wo[:, 2] = np.abs(wo[:, 2])
    wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
    wi = np.array([0.6, 0.0, 0.8])
    net = nw.Network.sum_of(lobes)
    np.testing.assert_allclose(nw.evaluate(net, wi, wo), nw.evaluate(lobes, wi, wo), atol=1e-14)
    mu = np.array([1.0, 0.5, 0.1])
    np.testing.assert_allclose(nw.albedo(net, mu), nw.albedo(lobes, mu), atol=1e-7)


@pytest.mark.parametrize("mu", [1.0, 0.6, 0.2])
def test_layered_albedo_is_the_integral_of_evaluate(mu):
    # the leaf-adapted quadrature of albedo() against brute force over the hemisphere, within
    # the quadrature's documented 1e-3 (measured 5e-4 at mu 0.2, 16 x 16 nodes)
    net = nw.Network(nw.Layer(_COAT, _BASE))
    wi = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    wo, dw = _hemisphere(400)
    brute = np.einsum("ijc,ij->c", nw.evaluate(net, wi, wo), dw)
    np.testing.assert_allclose(nw.albedo(net, mu), brute, atol=1e-3)


def test_layer_scales_the_base_by_the_tops_throughput():
    # mx_layer_bsdf: top + base * (1 - E_top). A smooth n = 1.5 coat reflects F0 = 0.04 at
    # normal incidence (the integral of its response); MaterialX's throughput takes E_top from
    # its rational fit, 0.0426 there (the fit's error at alpha -> 0), neutral in the channels
    wi = np.array([0.0, 0.0, 1.0])
    wo = np.array([[0.3, 0.1, np.sqrt(0.9)]])
    smooth = nw.DielectricBsdf(1.5, 1e-4)
    layered = nw.evaluate(nw.Network(nw.Layer(smooth, _BASE)), wi, wo)
    base = nw.evaluate(nw.Network(_BASE), wi, wo)
    thr = layered / base
    np.testing.assert_allclose(thr, np.broadcast_to(thr[..., :1], thr.shape), rtol=1e-6)
    assert 1 - 0.044 < thr[0, 0] < 1 - 0.040
    assert nw.albedo(nw.Network(smooth), 1.0)[0] == pytest.approx(0.04, abs=1e-3)


def _per_point_net(lobe_alpha, weight, c0, c90, exponent, ior, coat_alpha, sigma, color,
                   retro):
    return nw.Network(nw.Layer(
        nw.DielectricBsdf(ior, coat_alpha, weight),
        nw.Add((GSLobe(c0, c90, exponent, lobe_alpha, retro, weight),
                nw.OrenNayarBsdf(color, sigma, weight)))))


@pytest.mark.parametrize("retro", [False, True])
def test_per_point_inputs_equal_one_evaluation_per_point(retro):
    # N parameter sets as arrays (scalars (N,), colours (N, 3)), each point its own directions,
    # equal N scalar evaluations; weights 0 and below EPS included (the GLSL's early return).
    n = 64
    rng = np.random.default_rng(7)
    wi, wo = rng.normal(size=(2, n, 3))
    wi[:, 2], wo[:, 2] = np.abs(wi[:, 2]), wo[:, 2]   # some lights below the horizon
    wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
    cols = {"lobe_alpha": rng.uniform(1e-3, 1.2, n), "weight": rng.uniform(0.0, 1.0, n),
            "c0": rng.uniform(-0.1, 1.0, (n, 3)), "c90": rng.uniform(0.0, 1.0, (n, 3)),
            "exponent": rng.uniform(1.0, 8.0, n), "ior": rng.uniform(1.05, 2.5, n),
            "coat_alpha": rng.uniform(0.0, 0.6, n), "sigma": rng.uniform(0.0, 1.5, n),
            "color": rng.uniform(0.0, 1.0, (n, 3))}
    cols["weight"][:3] = (0.0, 1e-9, 1.0)
    got = nw.evaluate(_per_point_net(retro=retro, **cols), wi, wo)
    for i in range(n):
        one = {k: tuple(v[i]) if v.ndim == 2 else float(v[i]) for k, v in cols.items()}
        want = nw.evaluate(_per_point_net(retro=retro, **one), wi[i], wo[i])
        # (a dead network's one channel, as the scalar evaluation gives it, is grey)
        np.testing.assert_allclose(got[i], np.broadcast_to(want, (3,)), rtol=1e-13, atol=1e-300)
    assert (got[:2] == 0).all() and (got[wo[:, 2] <= 0] == 0).all() and (got > 0).any()
