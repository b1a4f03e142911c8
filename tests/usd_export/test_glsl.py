"""The exported materials checked against MaterialX's own GLSL (tests/usd_export/glsl_harness.py).

MaterialX 1.39.5's ``GlslShaderGenerator`` writes each material's shader; it is compiled in a
headless OpenGL context (EGL, Mesa llvmpipe without a GPU), drawn for a grid of (view, light)
directions under one directional light and read back in float32. ``usd_export.network`` (the
float64 restatement of that GLSL the fitter measures with) must reproduce it.

Measured on this grid (Mesa 22.3.6 llvmpipe, MaterialX 1.39.5): the largest relative difference
|glsl - network| / max(|network|, 1e-3) is 5.0e-6, on the examples (a dielectric_bsdf coat
layered over generalized_schlick lobes) and on the synthetic networks alike (retroreflective
lobes, exponents 0.3-12, alpha 0.02-1, weights < 1, Oren-Nayar bases, coats of index 1.33-2, a
coat over a coat; absolute up to 2e-3 near the peak of an alpha 0.03 lobe, f cos up to 650):
float32 rounding. The tolerance is 6x that. (A coat of alpha 1e-4 peaks at f cos 5.6e7, where
float32 differs by 6.5e-5 relative: the synthetic coats start at 1e-3.)

The environment lighting of the same files (FIS, filtered importance sampling, and prefilter,
under a uniform white sky) is measured against the albedo under the directional light, integrated
over light directions from the same GLSL (FIS with 1024 samples: within 7e-4 of 8192). The
export is meant to give the same albedo within 0.005 whichever way MaterialX lights it. Where
today's exports miss it the test is a strict xfail that records the measured gap, so a fix
shows up as an unexpected pass (then remove the marker). A bare conductor's two lobes
(usd_export.pair, the tree without view scales) agree under FIS (1.3e-3) but not under
prefilter, which ignores the Schlick exponent (0.121); its default export, one flat lobe and its
view scale, 0.0257 there. A test also checks ``usd_export.environment`` (the FIS path in the
limit of many samples, in NumPy) against the GLSL's FIS.

Skipped, with the reason, where no OpenGL 4 context can be made (no moderngl, no libEGL/libGL,
no Mesa driver).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tests.usd_export import glsl_harness as gh
from usd_export import network
from usd_export.network import Add, DielectricBsdf, GSLobe, Layer, Network, OrenNayarBsdf, Scale
from usd_export.view import ViewScale

EXAMPLES = gh.EXAMPLES

#: |glsl - network| <= RTOL max(|network|, FLOOR) (6x the measured float32 difference).
RTOL = 3e-5
FLOOR = 1e-3
#: The target: environment and direct-light albedo agree within this.
ENV_TOL = 0.005
#: Measured max |environment - direct| albedo over theta 0-85 deg and RGB with today's default
#: exports (FIS with 1024 samples; prefilter), where it exceeds ENV_TOL. History, FIS: before
#: the view scales coated_gold 0.0117, dusty_gold 0.0156, lacquered_copper 0.0084,
#: pigmented_aluminium 0.0305, two_coat_chromium 0.0185; with them 0.0108, 0.0126, 0.0080,
#: 0.0165, 0.0074 (prefilter 0.087, 0.126, 0.143, 0.0236, 0.0362); with the roughness curves
#: 0.0140, 0.0235, 0.0152, 0.0180, 0.0074 (prefilter 0.0961, 0.114, 0.150, 0.0190, 0.0362);
#: with the colours fitted for both paths (usd_export.fit, environment=True) 0.0079, 0.0064,
#: 0.0038, 0.0048, 0.0012 (what is left is the coat's throughput, which MaterialX's
#: environment path takes at N.V).
MEASURED_FIS = {"coated_gold": 0.0079, "dusty_gold": 0.0064,
                "synthetic_coat": 0.0181, "synthetic_rough_coat": 0.0079,
                "synthetic_two_coats": 0.0207, "synthetic_scaled_coat": 0.0198}
MEASURED_PREFILTER = {"bare_aluminium": 0.0257, "bare_aluminium_pair": 0.121,
                      "coated_gold": 0.0256, "dusty_gold": 0.0265, "lacquered_copper": 0.0258,
                      "pigmented_aluminium": 0.0114, "two_coat_chromium": 0.0265,
                      "synthetic_coat": 0.322, "synthetic_rough_coat": 0.0126,
                      "synthetic_two_coats": 0.0773, "synthetic_scaled_coat": 0.390}


def _bare(view_scale: bool) -> Network:
    """A bare near-smooth aluminium's export: by default one flat lobe and its view scale; the
    tree alone (``view_scale=False``) two Schlick lobes of one roughness (usd_export.pair),
    exponents far apart."""
    import tm_core
    from tm_core.presets import preset
    from usd_export import fit_stack

    stack = tm_core.Stack((tm_core.Conductor(*preset("aluminium"), 0.02),))
    return fit_stack(stack, view_scale=view_scale).network


#: Exported networks checked like the examples (direct light, environment).
EXPORTED = {"bare_aluminium": _bare(True), "bare_aluminium_pair": _bare(False)}

#: Synthetic networks: every node and input the exporter writes (dielectric_bsdf ior /
#: roughness / weight; generalized_schlick_bsdf color0, color90, exponent, roughness, weight,
#: retroreflective; oren_nayar_diffuse_bsdf color / roughness / weight; layer; add; the view
#: scales' multiply and the nodes of their curves; roughness curves): sums of 3
#: and 4 lobes like the uncoated examples' (colours rising and falling, black and grey,
#: exponents 0.3-12, alpha 0.02-1, weights 0.25-1, retroreflective lobes of both roughnesses),
#: coats of index 1.33-2 and roughness 1e-3-0.5 over lobes and diffuse bases, and a coat over a
#: coat.
_KNOTS = tuple(float(np.cos(np.radians(t))) for t in (88.0, 86.0, 82.0, 75.0, 65.0, 50.0, 30.0))
_BASE3 = Add((GSLobe((0.9, 0.5, 0.2), (0.3, 0.6, 1.0), 0.8, 0.25),
              GSLobe((0.2, 0.3, 0.4), (0.0, 0.0, 0.0), 1.5, 0.9, True, 0.4),
              OrenNayarBsdf((0.5, 0.3, 0.2), 0.6, 0.7)))
SYNTHETIC: dict[str, Network] = {
    "synthetic_retro4": Network.sum_of([
        GSLobe((0.9, 0.5, 0.2), (0.3, 0.6, 1.0), 0.3, 0.02),
        GSLobe((0.2, 0.3, 0.4), (0.0, 0.0, 0.0), 0.7, 1.0, True, 0.4),
        GSLobe((0.0, 0.0, 0.0), (1.0, 0.8, 0.6), 12.0, 0.25, False, 0.6),
        GSLobe((0.5, 0.5, 0.5), (0.5, 0.5, 0.5), 5.0, 0.6, True),
    ]),
    "synthetic_sharp3": Network.sum_of([
        GSLobe((0.04, 0.04, 0.04), (1.0, 1.0, 1.0), 5.0, 0.03),
        GSLobe((0.7, 0.4, 0.1), (0.95, 0.9, 0.85), 1.5, 0.12, True, 0.8),
        GSLobe((0.1, 0.2, 0.3), (0.3, 0.2, 0.1), 2.5, 0.45, False, 0.25),
    ]),
    "synthetic_coat": Network(Layer(DielectricBsdf(1.5, 0.08), _BASE3)),
    "synthetic_rough_coat": Network(Layer(DielectricBsdf(2.0, 0.5, 0.8), Add((
        GSLobe((0.6, 0.6, 0.6), (0.9, 0.9, 0.9), 5.0, 0.15),
        OrenNayarBsdf((0.8, 0.7, 0.1), 0.2))))),
    "synthetic_two_coats": Network(Layer(DielectricBsdf(1.33, 1e-3), Layer(
        DielectricBsdf(1.6, 0.3), Add((GSLobe((0.95, 0.8, 0.5), (1.0, 1.0, 1.0), 5.0, 0.05),
                                       OrenNayarBsdf((0.2, 0.4, 0.6), 1.0)))))),
    # view scales (usd_export.view; knots of their own): a grey one of at most 1 on a coat, a
    # colour one from 0.2 to 1.9 (crossing 1 and back) under the layer, one on an uncoated sum
    "synthetic_scaled_coat": Network(Layer(
        Scale(DielectricBsdf(1.5, 0.08), ViewScale.from_values(
            _KNOTS, np.linspace(0.7, 1.0, len(_KNOTS) + 2)[:, None] * np.ones(3),
            above_one=False)),
        Scale(_BASE3, ViewScale.from_values(_KNOTS, np.array(
            [[0.2, 1.9, 1.0], [0.5, 1.6, 1.1], [0.9, 1.2, 1.3], [1.3, 0.8, 1.5], [1.6, 0.6, 1.2],
             [1.9, 0.4, 0.9], [1.4, 0.9, 0.7], [1.0, 1.1, 0.3], [0.8, 1.3, 0.0]]))))),
    "synthetic_scaled_sum": Network(Scale(Add((
        GSLobe((0.9, 0.5, 0.2), (0.3, 0.6, 1.0), 0.8, 0.25),
        GSLobe((0.0, 0.0, 0.0), (1.0, 0.8, 0.6), 12.0, 0.1, False, 0.6))),
        ViewScale.from_values(_KNOTS, np.linspace(1.8, 0.3, len(_KNOTS) + 2)[:, None]
                              * np.array([1.0, 0.8, 0.6])))),
    # roughness curves of N.V (GSLobe.alpha_view): 1.3 at grazing (clamped to 1) to 0.05 at
    # normal view on a forward lobe, 0.9 to 0.3 on a retroreflective one, under a view scale
    "synthetic_curved_sum": Network(Scale(Add((
        GSLobe((0.9, 0.5, 0.2), (0.3, 0.6, 1.0), 1.5, 0.2, alpha_view=ViewScale.from_values(
            _KNOTS, np.linspace(1.3, 0.05, len(_KNOTS) + 2)[:, None] * np.ones(3),
            above_one=False)),
        GSLobe((0.2, 0.3, 0.4), (0.5, 0.5, 0.5), 2.0, 0.5, True, 0.7, ViewScale.from_values(
            _KNOTS, np.linspace(0.9, 0.3, len(_KNOTS) + 2)[:, None] * np.ones(3),
            above_one=False)))),
        ViewScale.from_values(_KNOTS, np.linspace(1.2, 0.8, len(_KNOTS) + 2)[:, None]
                              * np.ones(3)))),
}


@pytest.fixture(scope="module")
def gl() -> Any:
    try:
        return gh.gl_context()
    except gh.GLUnavailableError as exc:
        pytest.skip(f"no headless OpenGL here: {exc}")


@pytest.fixture(scope="module")
def documents() -> dict[str, Any]:
    return gh.documents({**SYNTHETIC, **EXPORTED})


@pytest.mark.parametrize("name", EXAMPLES + tuple(SYNTHETIC) + tuple(EXPORTED))
def test_direct_light_matches_network(gl: Any, documents: dict[str, Any], name: str) -> None:
    doc = documents[name]
    net = gh.network_from_document(doc, name)
    if name in SYNTHETIC:
        assert net.topology == SYNTHETIC[name].topology  # the document holds what was written
    wi, wo = gh.grid()
    glsl = gh.Renderer(gh.generate(doc, name, "fis")).direct(wi, wo)
    ref = network.evaluate(net, wi, wo)
    rel = np.abs(glsl - ref) / np.maximum(np.abs(ref), FLOOR)
    worst = np.unravel_index(np.argmax(rel), rel.shape)
    assert rel.max() <= RTOL, (
        f"{name}: GLSL {glsl[worst]:.6g} vs network {ref[worst]:.6g} (rel {rel.max():.2e}) at "
        f"wi={wi[worst[0]]}, wo={wo[worst[0]]}")
    assert ref.max() > 0.1  # the grid sees the lobes


@pytest.mark.parametrize("name", EXAMPLES + tuple(n for n in SYNTHETIC if "coat" in n)
                         + tuple(EXPORTED))
def test_direct_light_albedo_matches_network_albedo(gl: Any, documents: dict[str, Any],
                                                   name: str) -> None:
    """network.albedo (what the fit measures) is the GLSL's albedo under a light.

    Measured: max 8e-4 (both quadratures are converged to ~5e-4)."""
    doc = documents[name]
    net = gh.network_from_document(doc, name)
    glsl = gh.direct_albedo(doc, name)
    ref = network.albedo(net, np.cos(np.radians(gh.THETA)))
    assert np.abs(glsl - ref).max() <= 1.5e-3


#: The layered synthetic networks and the exported ones, whose environment lighting is measured
#: like the examples'.
_COATS = tuple(n for n in SYNTHETIC if "coat" in n) + tuple(EXPORTED)


def _env_params(measured: dict[str, float]) -> list[Any]:
    return [pytest.param(n, marks=pytest.mark.xfail(
        strict=True, reason=f"measured {measured[n]:.3g} > {ENV_TOL} with today's export"))
            if n in measured else n for n in EXAMPLES + _COATS]


def _check_env(doc: Any, name: str, method: str) -> None:
    env = gh.Renderer(gh.generate(doc, name, method)).environment(
        gh.directions(gh.THETA, 0.0 * gh.THETA), samples=1024)
    direct = gh.direct_albedo(doc, name)
    gap = np.abs(env - direct)
    t, c = np.unravel_index(np.argmax(gap), gap.shape)
    assert gap.max() <= ENV_TOL, (
        f"{name} ({method}): environment albedo {env[t, c]:.4f} vs direct-light "
        f"{direct[t, c]:.4f} at {gh.THETA[t]:.0f} deg, channel {c}: gap {gap.max():.4f}")


@pytest.mark.parametrize("name", _env_params(MEASURED_FIS))
def test_environment_fis_albedo_matches_direct(gl: Any, documents: dict[str, Any],
                                               name: str) -> None:
    _check_env(documents[name], name, "fis")


@pytest.mark.parametrize("name", _env_params(MEASURED_PREFILTER))
def test_environment_prefilter_albedo_matches_direct(gl: Any, documents: dict[str, Any],
                                                     name: str) -> None:
    _check_env(documents[name], name, "prefilter")


@pytest.mark.parametrize("name", EXAMPLES + tuple(EXPORTED))
def test_environment_model_matches_glsl_fis(gl: Any, documents: dict[str, Any],
                                            name: str) -> None:
    """usd_export.environment (what the fit uses to make both paths agree) is MaterialX's FIS.

    Measured: 3e-4 to 9e-4 on the examples, 1.2e-3 on the bare aluminium's (FIS's 1024
    spherical Fibonacci samples against the evaluator's VNDF quadrature)."""
    from usd_export.environment import environment_albedo

    doc = documents[name]
    fis = gh.Renderer(gh.generate(doc, name, "fis")).environment(
        gh.directions(gh.THETA, 0.0 * gh.THETA), samples=1024)
    net = gh.network_from_document(doc, name)
    model = environment_albedo(net, np.cos(np.radians(gh.THETA)))
    assert np.abs(fis - model).max() <= 1.5e-3
