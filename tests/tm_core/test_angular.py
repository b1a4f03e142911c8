"""The angular solution (tm_core.models.angular): furnaces, closed forms, reciprocity, energy
consistency of f with the albedo, and stored Monte Carlo references (tests/tm_core/data/
angular_mc.json, with the command that produced them)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tm_core.kernels.fresnel import fresnel_dielectric
from tm_core.kernels.hg import hg_phase
from tm_core.mc import kernels as mck
from tm_core.models import angular
from tm_core.stack import Conductor, Dielectric, Diffuse, Medium, Stack

DATA = Path(__file__).parent / "data" / "angular_mc.json"
#: A conductor whose Fresnel reflectance is 1 to ~1e-11 at every angle.
MIRROR = Conductor(1e-4, 1e4, 0.0)


def _dir(theta_deg, phi_deg=0.0):
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.stack(np.broadcast_arrays(np.sin(t) * np.cos(p), np.sin(t) * np.sin(p),
                                        np.cos(t)), axis=-1)


def _hemisphere(n_t=48, n_p=96):
    """Directions and solid-angle weights (midpoint rule in cos theta and phi)."""
    mu = (np.arange(n_t) + 0.5) / n_t
    phi = 2 * np.pi * (np.arange(n_p) + 0.5) / n_p
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - m * m)
    w = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    return w, np.full(w.shape[0], 2 * np.pi / (n_t * n_p))


@pytest.mark.parametrize("layers", [
    (Medium(2.0, 1.0, 0.0, 0.6), MIRROR),
    (Dielectric(1.5), Medium(1.0, 2.0, 0.0, -0.3), MIRROR),
    (Dielectric(1.5), Medium(0.5, 1.0, 0.0, 0.8), Dielectric(1.3), Medium(1.0, 1.0, 0.0, 0.0),
     MIRROR),
])
def test_white_furnace(layers):
    bsdf = angular.solve(Stack(layers), orders=4, n_mu=12)
    a = bsdf.albedo(np.array([1.0, 0.7, 0.3, 0.05]))
    np.testing.assert_allclose(a, 1.0, rtol=0, atol=1e-9)


def test_smooth_dielectric_over_black():
    bsdf = angular.solve(Stack((Dielectric(1.5), Diffuse(0.0))), orders=4, n_mu=8)
    wi, wo = _dir(30.0), _dir(np.array([10.0, 50.0]), 180.0)
    assert np.all(bsdf.f(wi, wo) == 0.0)
    mu = np.array([1.0, 0.5, 0.1])
    np.testing.assert_allclose(bsdf.albedo(mu)[..., 0], fresnel_dielectric(mu, 1.5), atol=1e-12)


@pytest.mark.parametrize("top", [Dielectric(1.5, 0.2), Conductor((0.2, 1.1), (3.0, 2.0), 0.3)])
def test_single_rough_surface_is_its_microfacet_brdf(top):
    layers = (top,) if isinstance(top, Conductor) else (top, Diffuse(0.0))
    bsdf = angular.solve(Stack(layers), orders=8, n_mu=8)
    wi = _dir(np.array([0.0, 40.0, 70.0]))[:, None]
    wo = _dir(np.array([5.0, 30.0, 60.0, 85.0]), 135.0)[None]
    wi, wo = np.broadcast_arrays(wi, wo)
    a, b = wi.reshape(-1, 3), wo.reshape(-1, 3)
    if isinstance(top, Conductor):
        ref = mck.conductor_eval(a, b, np.array([0.2, 1.1]), np.array([3.0, 2.0]), 0.3)[0]
    else:
        ref = mck.dielectric_eval(a, b, 1.0, 1.5, 0.2)[0][:, None]
    np.testing.assert_allclose(bsdf.f(wi, wo).reshape(ref.shape), ref, rtol=1e-12, atol=0)


def test_thin_medium_is_single_scattering():
    """tau = 1e-4 over a black base: multiple scattering is O(tau log(1/tau)) ~ 1e-3 of f, the
    discretisation at 32 ordinates < 1% (at 16 it is up to 4% at 70 degrees)."""
    tau, g = 1e-4, 0.4
    bsdf = angular.solve(Stack((Medium(tau, 1.0, 0.0, g), Diffuse(0.0))), orders=16, n_mu=32)
    wi = _dir(np.array([0.0, 30.0, 60.0]))[:, None]
    wo = _dir(np.array([20.0, 45.0, 70.0]), np.array([0.0, 90.0, 180.0]))[None]
    wi, wo = np.broadcast_arrays(wi, wo)
    mi, mo = wi[..., 2], wo[..., 2]
    ss = (hg_phase(np.sum(-wi * wo, axis=-1), np.asarray(g))
          * (1 - np.exp(-tau * (1 / mi + 1 / mo))) / (mi + mo))
    np.testing.assert_allclose(bsdf.f(wi, wo)[..., 0], ss, rtol=0.01)


def test_reciprocity_and_energy():
    """f(i, o) = f(o, i) to < 1% summed, and the hemispherical integral of f cos matches the
    albedo (no delta parts in this stack) to < 1%."""
    stack = Stack((Dielectric(1.5, 0.3), Medium(0.5, 1.0, 0.2, 0.5),
                   Conductor((0.2, 1.0), (3.0, 2.5), 0.2)))
    bsdf = angular.solve(stack, orders=16, n_mu=16)
    w, dw = _hemisphere()
    rng = np.random.default_rng(3)
    a, b = w[rng.integers(0, len(w), 2000)], w[rng.integers(0, len(w), 2000)]
    f1, f2 = bsdf.f(a, b), bsdf.f(b, a)
    assert np.abs(f1 - f2).sum() / f1.sum() < 0.01
    for th in (0.0, 45.0, 75.0):
        wi = _dir(th)
        e = np.sum(bsdf.f(wi, w) * (w[:, 2] * dw)[:, None], axis=0)
        np.testing.assert_allclose(e, bsdf.albedo(np.cos(np.radians(th))), rtol=0.01)


def test_smooth_top_energy():
    """Under a smooth coat: the hemispherical integral of f cos plus the specular albedo (the
    delta paths f leaves out) is the albedo (measured: 2e-4; asserted to 5e-3)."""
    from tm_core.models.angular.solver import delta_reflectance

    stack = Stack((Dielectric(1.5), Medium(1.0, 1.0, 0.1, 0.5), Conductor(0.2, 3.4, 0.2)))
    bsdf = angular.solve(stack, orders=16, n_mu=16)
    w, dw = _hemisphere(96, 128)
    comps = tuple(c for c in stack.components() if not c.is_null)
    for mu in (1.0, 0.5, 0.2):
        wi = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
        spec = delta_reflectance(comps, np.array([np.sqrt(1 - mu * mu)]), 1)[:, 0]
        e = np.sum(bsdf.f(wi, w) * (w[:, 2] * dw)[:, None], axis=0)
        np.testing.assert_allclose(spec + e, bsdf.albedo(mu), rtol=5e-3)


def test_batch_shapes_and_horizon():
    bsdf = angular.solve(Stack((Dielectric(1.5, 0.2), Conductor(0.3, 3.0, 0.2))), orders=8,
                         n_mu=8)
    wi = _dir(np.full((2, 3), 30.0))
    wo = _dir(np.array([10.0, 89.9999999, 100.0]), 180.0)
    f = bsdf.f(wi, wo)
    assert f.shape == (2, 3, 1)
    assert np.all(f[:, 2] == 0.0) and np.all(f[:, 0] > 0.0)
    assert bsdf.albedo(np.full((4, 2), 0.5)).shape == (4, 2, 1)
    with pytest.raises(ValueError):
        bsdf.albedo(0.0)
    with pytest.raises(ValueError):
        angular.solve(Stack((MIRROR,)), orders=0)


def test_against_stored_monte_carlo():
    """The stored mc references at theta_i = 30 deg (in-plane and off-plane): within 3 standard
    errors + 5% at this reduced resolution (the defaults are measured in docs/angular.md)."""
    from service.schema import parse_stack

    data = json.loads(DATA.read_text())
    root = Path(__file__).resolve().parents[2] / "examples" / "validation"
    for name, ref in data["stacks"].items():
        stack = parse_stack(json.loads((root / f"{name}.json").read_text()))
        bsdf = angular.solve(stack, orders=24, n_mu=24)
        f = bsdf.f(np.array(ref["wi"]), np.array(ref["wo"]))
        v, e = np.array(ref["f"]), np.array(ref["f_err"])
        assert np.all(np.abs(f - v) <= 3 * e + 0.05 * v), name
        a = bsdf.albedo(np.array(ref["albedo_mu"]))
        assert np.all(np.abs(a - np.array(ref["albedo"]))
                      <= 4 * np.array(ref["albedo_err"]) + 2e-3), name


# ------------------------------------------------------------------ model "angular" (tm_core.api)
#: A stack whose angular set-up takes ~0.1 s at the default resolution (isotropic: order 0 only).
CHEAP = Stack((Medium(1.0, 0.8, 0.0, 0.0), Diffuse(0.5)), name="cheap")


def test_api_model_angular_is_the_default_solution():
    import tm_core

    mu = np.array([1.0, 0.6, 0.2])
    ref = angular.solve(CHEAP)
    assert (ref.orders, ref.n_mu) == (angular.DEFAULT_ORDERS, angular.DEFAULT_N_MU)
    np.testing.assert_array_equal(tm_core.albedo(CHEAP, mu, model="angular"), ref.albedo(mu))
    wi, wo = _dir(np.array([0.0, 30.0, 60.0])), _dir(np.array([45.0, 10.0, 80.0]), 120.0)
    f = tm_core.brdf(CHEAP, wi, wo, model="angular")
    np.testing.assert_array_equal(f, ref.f(wi, wo))
    assert f.shape == (3, 1) and np.all(f > 0)
    # a bare rough conductor: f is its microfacet BRDF, through the API as well
    gold = Stack((Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.25),))
    f = tm_core.brdf(gold, wi, wo, model="angular")
    np.testing.assert_allclose(f, mck.conductor_eval(wi, wo, gold.layers[0].ior, gold.layers[0].k,
                                                     0.25)[0], rtol=1e-12, atol=0)


@pytest.mark.parametrize("entry", ["lobes", "pdf", "sample"])
def test_api_model_angular_has_no_lobes(entry):
    import tm_core

    wi = _dir(30.0)
    args = {"lobes": (np.array([0.5]),), "pdf": (wi, _dir(40.0, 180.0)),
            "sample": (wi, np.array([0.5, 0.5, 0.5]))}[entry]
    with pytest.raises(ValueError, match=r"^model: 'angular' evaluates brdf and albedo only"):
        getattr(tm_core, entry)(CHEAP, *args, model="angular")
    with pytest.raises(ValueError, match=r"model: must be one of .*angular.*got 'angularx'"):
        tm_core.albedo(CHEAP, 0.5, model="angularx")


def test_api_model_angular_bad_cosines_name_the_field():
    import tm_core

    with pytest.raises(ValueError, match="cos_theta_i"):
        tm_core.albedo(CHEAP, np.array([0.5, 0.0]), model="angular")


def test_solutions_live_under_the_byte_budget_and_report_progress():
    import tm_core

    stack = Stack((Medium(0.7, 0.5, 0.1, 0.0), Diffuse(0.3)))
    angular.clear_cache()
    seen: list[float] = []
    first = tm_core.albedo(stack, 0.5, model="angular", progress=seen.append)
    assert seen and seen[-1] == 1.0 and seen == sorted(seen)
    held = angular._solve.cache_info()
    assert held.currsize == 1 and held.nbytes > 0
    seen.clear()
    tm_core.albedo(stack, 0.5, model="angular", progress=seen.append)
    assert seen == []  # cached: no set-up, no progress
    old = tm_core.cache_info().budget
    try:
        tm_core.set_cache_budget(0)
        assert angular._solve.cache_info().currsize == 0  # dropped with the budget
        np.testing.assert_array_equal(tm_core.albedo(stack, 0.5, model="angular"), first)
        assert angular._solve.cache_info().currsize == 0
    finally:
        tm_core.set_cache_budget(old)


def test_setup_estimate_follows_the_ordinates():
    gold = Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.2)
    assert angular.setup_seconds(Stack((Conductor(0.2, 3.0, 0.0),))) < 0.05  # nothing to build
    coat = angular.setup_seconds(Stack((Dielectric(1.5, 0.2), gold)))
    assert 1.0 < coat < 5.0  # measured 1.65 s (docs/angular.md § Cost)
    # same layers, more distinct indices: more ordinates per region, a steeper cost
    def coats(*iors):
        return angular.setup_seconds(Stack(tuple(Dielectric(n, 0.2) for n in iors) + (gold,)))

    assert coat < coats(1.5, 1.3, 1.5, 1.3) < coats(1.5, 1.3, 1.6, 1.4)
    many = Stack(tuple(Dielectric(1.3 + 0.01 * j, 0.2) for j in range(63)) + (gold,))
    assert angular.setup_seconds(many) > 1000  # hours: the service refuses it
    assert angular.setup_seconds(Stack((Dielectric(1.5, 0.2), gold)), orders=80) == \
        pytest.approx(2 * coat)
