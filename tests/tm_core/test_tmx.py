"""tmx (tm_core.models.tmx): furnace exactness, limits where it equals tm6 or the exact value,
batching, the ablation switches, invariants on random stacks, and a fixed set of stacks where tmx
is measurably closer to stored Monte Carlo values than tm6 (tests/tm_core/data/tmx_golden.json;
the command that produced the values is stored in the file)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tm_core
import tm_core.mc
from tm_core import Conductor, Dielectric, Diffuse, Medium, Stack, bsdf
from tm_core.kernels import tables
from tm_core.kernels.fresnel import fresnel_conductor, fresnel_dielectric
from tm_core.models import tmx

MU = np.array([1.0, 0.8, 0.5, 0.26, 0.087])
ROOT = Path(__file__).resolve().parents[2]
GOLDEN = json.loads((Path(__file__).parent / "data" / "tmx_golden.json").read_text())


def albedo(stack, mu=MU, **kw):
    return bsdf.albedo(tmx.stack_to_lobes(stack, mu, **kw))


def mirror_base(mu, alpha, eta, kappa):
    """The real FGD table for dielectrics, an exact rho = 1 base."""
    kappa = np.asarray(kappa, dtype=float)
    return np.where(kappa > 0, 1.0, tables.fgd(mu, alpha, eta, np.zeros_like(kappa)))


LOSSLESS = [
    (Dielectric(1.5, 0.0), Medium(1.0, 0.755, 0.0, 0.9)),
    (Dielectric(1.5, 0.3),),
    (
        Dielectric(1.5, 0.0),
        Medium(2.0, 1.5, 0.0, 0.0),
        Dielectric(1.2, 0.0),
        Medium(0.5, 3.0, 0.0, -0.3),
    ),
    (Medium(1.0, 0.755, 0.0, 0.5), Medium(3.0, 0.2, 0.0, 0.9)),
    (Dielectric(1.8, 0.3), Dielectric(1.3, 0.2), Medium(1.0, 2.0, 0.0, 0.7)),  # eta < 1 inside
    (Dielectric(1.5, 0.5), Medium(50.0, 4.0, 0.0, 0.8)),  # thick: grazing paths, no tau clamp
]


#: A smooth perfect mirror (|F - 1| < 1e-15) for the furnaces.
MIRROR = Conductor(1.0, 1e8, 0.0)


@pytest.mark.parametrize("layers", LOSSLESS, ids=range(len(LOSSLESS)))
def test_white_furnace_conserving_is_exact(layers):
    """Energy-conserving interfaces, lossless media, a perfect mirror: everything comes back, in
    the lobe energies and in the mixture's integral (whose top lobe is integrated by the table)."""
    stack = Stack((*layers, MIRROR))
    lobes = tmx.stack_to_lobes(stack, MU, microfacet="conserving")
    np.testing.assert_allclose(lobes.energy.sum(axis=-2), 1.0, atol=1e-9)
    np.testing.assert_allclose(bsdf.albedo(lobes), 1.0, atol=1e-9)


@pytest.mark.parametrize("layers", [LOSSLESS[0], LOSSLESS[2], LOSSLESS[3]], ids=range(3))
def test_white_furnace_smooth_ss_is_exact(layers):
    """Smooth interfaces lose nothing in the single-scattering convention either."""
    lobes = tmx.stack_to_lobes(Stack((*layers, MIRROR)), MU)
    np.testing.assert_allclose(lobes.energy.sum(axis=-2), 1.0, atol=1e-9)


@pytest.mark.parametrize("layers", LOSSLESS, ids=range(len(LOSSLESS)))
def test_class_model_furnace_is_exact(layers):
    """The four flux classes alone (energies="classes", which give tmx its lobe split) conserve
    energy too, over an exact rho = 1 base injected through the tables."""
    stack = Stack((*layers, Conductor(1.0, 1.0, 0.2)))
    lobes = tmx.stack_to_lobes(
        stack, MU, microfacet="conserving", energies="classes", fgd=mirror_base
    )
    np.testing.assert_allclose(lobes.energy.sum(axis=-2), 1.0, atol=1e-9)


def test_ss_rough_coat_loses_energy_like_mc():
    """Lossless rough coat over a near-perfect mirror: the single-scattering convention loses
    energy (as tm_core.mc does), the conserving one does not; tmx-ss is within 0.1 of the mc
    golden values at every angle (tm6 is off by up to 0.5 there)."""
    g = GOLDEN["stacks"]["lossless_rough_coat_mirror"]
    from service.commands._common import load_stack

    stack = load_stack(ROOT / g["file"])
    mu = np.cos(np.radians(GOLDEN["thetas_deg"]))
    ss = albedo(stack, mu)
    cons = albedo(stack, mu, microfacet="conserving")
    np.testing.assert_allclose(cons, 1.0, atol=1e-3)  # the mirror's own loss (k = 1e3)
    assert np.all(ss < cons - 0.1)
    err = np.max(np.array(g["stderr"]))
    assert np.all(np.abs(ss - np.array(g["value"])) < 0.01 + 3.0 * err)


@pytest.mark.parametrize("alpha", [0.0, 0.2, 0.5])
def test_bare_conductor_equals_tm6(alpha):
    stack = Stack((Conductor((0.2, 0.5, 1.3), (3.4, 2.2, 1.9), alpha),))
    a = tmx.stack_to_lobes(stack, MU)
    b = tm_core.lobes(stack, MU, model="tm6")
    np.testing.assert_allclose(a.energy, b.energy, atol=1e-12)
    np.testing.assert_allclose(a.alpha, b.alpha, atol=1e-12)


@pytest.mark.parametrize("microfacet", tmx.MICROFACET)
def test_smooth_coat_smooth_conductor_is_exact(microfacet):
    """Smooth coat over a smooth conductor: the closed form (Airy sum of fluxes)
    R = F + (1 - F)^2 rho / (1 - F rho), F at the external angle, rho at the refracted one."""
    n, k = (0.188, 0.544, 1.332), (3.403, 2.231, 1.869)
    stack = Stack((Dielectric(1.5, 0.0), Conductor(n, k, 0.0)))
    f = fresnel_dielectric(MU, 1.5)[:, None]
    mu_t = np.sqrt(1.0 - (1.0 - MU**2) / 1.5**2)
    rho = fresnel_conductor(mu_t[:, None], np.array(n) / 1.5, np.array(k) / 1.5)
    exact = f + (1 - f) ** 2 * rho / (1 - f * rho)
    lobes = tmx.stack_to_lobes(stack, MU, microfacet=microfacet)
    # the ordinate solution carries a smooth stack's beam exactly
    np.testing.assert_allclose(lobes.energy.sum(axis=-2), exact, rtol=1e-12)
    # the mixture's integral takes the top lobe's from the FGD table (its interpolation error)
    np.testing.assert_allclose(bsdf.albedo(lobes), exact, atol=5e-4)


def test_batched_equals_one_at_a_time():
    stack = Stack(
        (
            Dielectric(1.5, 0.2),
            Medium(0.7, (1.0, 0.5, 2.0), (0.1, 0.3, 0.0), 0.6),
            Dielectric(1.8, 0.1),
            Medium(0.3, 0.5, 0.05, -0.3),
            Conductor(0.2, 3.0, 0.3),
        )
    )
    mu = np.linspace(0.05, 1.0, 7).reshape(7, 1)
    batch = tmx.stack_to_lobes(stack, mu)
    for i in range(7):
        one = tmx.stack_to_lobes(stack, mu[i])
        np.testing.assert_allclose(batch.energy[i], one.energy, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(batch.alpha[i], one.alpha, rtol=1e-12, atol=1e-15)
    assert batch.energy.shape == (7, 1, 13, 3)


def test_layout_matches_tm6():
    stack = Stack((Dielectric(1.5, 0.1), Medium(1.0, 0.755, 0.0, 0.9), Conductor(0.2, 3.0, 0.05)))
    a = tmx.stack_to_lobes(stack, MU)
    b = tm_core.lobes(stack, MU, model="tm6")
    assert a.flux == b.flux and np.array_equal(a.retro, b.retro)
    assert np.array_equal(a.component, b.component)
    assert a.top is not None and b.top is not None and a.top.alpha == b.top.alpha
    np.testing.assert_array_equal(a.top.eta, b.top.eta)
    np.testing.assert_array_equal(a.top.kappa, b.top.kappa)


def test_api_dispatch_and_bad_option():
    stack = Stack((Dielectric(1.5, 0.1), Conductor(0.2, 3.0, 0.05)))
    np.testing.assert_allclose(tm_core.albedo(stack, MU, model="tmx"), albedo(stack))
    with pytest.raises(ValueError, match="microfacet"):
        tmx.stack_to_lobes(stack, MU, microfacet="nope")
    with pytest.raises(ValueError, match="energies"):
        tmx.stack_to_lobes(stack, MU, energies="nope")
    with pytest.raises(ValueError, match="fgd"):
        tmx.stack_to_lobes(stack, MU, fgd=mirror_base)


def test_features_are_arguments():
    """The ablation switches are arguments: the default is the model, each switch off moves the
    lobes (and is cached apart from the default), "ss" off is the conserving convention, and the
    class model takes them too."""
    stack = Stack((Dielectric(1.5, 0.3), Medium(1.0, 0.755, 0.0, 0.9), Conductor(0.2, 3.0, 0.05)))
    base = tmx.stack_to_lobes(stack, MU)
    same = tmx.stack_to_lobes(stack, MU, features=tmx.Features())
    np.testing.assert_array_equal(base.energy, same.energy)
    np.testing.assert_array_equal(base.alpha, same.alpha)
    for name in ("trap", "split", "beams", "delta", "variance"):
        off = tmx.stack_to_lobes(stack, MU, features=tmx.Features(**{name: False}))
        assert not np.array_equal(off.alpha, base.alpha) or not np.array_equal(
            off.energy, base.energy
        ), name
    again = tmx.stack_to_lobes(stack, MU)  # the ablated runs left the default untouched
    np.testing.assert_array_equal(again.energy, base.energy)
    no_ss = tmx.stack_to_lobes(stack, MU, features=tmx.Features(ss=False))
    conserving = tmx.stack_to_lobes(stack, MU, microfacet="conserving")
    np.testing.assert_array_equal(no_ss.energy, conserving.energy)
    classes = tmx.class_lobes(stack, MU, features=tmx.Features(trap=False))
    assert not np.array_equal(classes.energy, tmx.class_lobes(stack, MU).energy)
    with pytest.raises(dataclasses.FrozenInstanceError):
        tmx.Features().trap = False  # type: ignore[misc]  # the point: it is frozen


def test_n_segment_is_an_argument():
    """The ordinates per segment are an argument of the ordinate energies (no module state):
    the default is ordinates.N_SEGMENT, a finer grid moves the energies a little."""
    from tm_core.models import ordinates

    stack = Stack((Dielectric(1.5, 0.3), Conductor(0.2, 3.0, 0.1)))
    base = tmx.stack_to_lobes(stack, MU)
    same = tmx.stack_to_lobes(stack, MU, n_segment=ordinates.N_SEGMENT)
    np.testing.assert_array_equal(base.energy, same.energy)
    fine = tmx.stack_to_lobes(stack, MU, n_segment=32)
    assert 0.0 < np.abs(fine.energy - base.energy).max() < 5e-3


@pytest.mark.parametrize("model", [None, "tmx", "tm6", "belcour"])
def test_diffuse_base_message_names_the_model_and_what_works(model):
    """A diffuse base: every analytic model says that it is the one asked for (the default is
    tmx) and points to the Monte Carlo reference, which does take it."""
    stack = Stack((Dielectric(1.5, 0.1), Diffuse(0.5)))
    kw = {} if model is None else {"model": model}
    name = model or tm_core.DEFAULT_MODEL
    with pytest.raises(
        ValueError,
        match=rf"layers\[1\]: a diffuse base is not supported by "
        rf"model='{name}' .*tm_core\.mc\.albedo",
    ):
        tm_core.albedo(stack, MU, **kw)
    with pytest.raises(ValueError, match="model='tmx'"):
        tmx.stack_to_lobes(stack, MU, energies="classes")
    est = tm_core.mc.albedo(stack, np.array([1.0]), n_samples=2000, seed=1)
    assert np.all(np.isfinite(est.value)) and np.all((est.value > 0) & (est.value < 1))


def test_normal_backscatter_limits():
    """Normal incidence: the exact HG back-hemisphere mass (to rounding: the azimuth is exact and
    the mass outside the transition range is the HG CDF; the former 512-quantile rule was 2e-3
    off); grazing: one half."""
    from tm_core.kernels.hg import backscatter_fraction_exact

    for g in (-0.5, 0.0, 0.6, 0.9):
        u, u_d = tmx.normal_backscatter(np.array([1.0, 0.0]), g)
        assert abs(u[0] - backscatter_fraction_exact(g)) < 1e-12
        assert abs(u[1] - 0.5) < 1e-9
        assert min(0.5, u[0]) - 1e-9 <= u_d <= max(0.5, u[0]) + 1e-9


def test_ss_dielectric_smooth_limit_and_bounds():
    mu = np.linspace(0.0, 1.0, 11)
    r, t = tmx.ss_dielectric(mu, 0.0, 1.5)
    np.testing.assert_allclose(r, fresnel_dielectric(mu, 1.5))
    for a in (0.05, 0.3, 0.8):
        for eta in (1.5, 1 / 1.5):
            r, t = tmx.ss_dielectric(mu, a, eta)
            assert np.all(r >= 0) and np.all(t >= 0) and np.all(r + t <= 1 + 1e-12)
            # the single-scattering reflection is the FGD table's quantity
            np.testing.assert_allclose(r[2:], tables.fgd(mu[2:], a, eta, 0.0), atol=0.01)


layer = st.one_of(
    st.builds(Dielectric, st.floats(1.2, 2.0), st.sampled_from([0.0, 0.05, 0.3, 0.5])),
    st.builds(
        Medium,
        st.sampled_from([0.1, 1.0, 5.0]),
        st.sampled_from([0.0, 0.5, 4.0]),
        st.sampled_from([0.0, 0.2, 1.0]),
        st.floats(-0.7, 0.95),
    ),
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(layer, min_size=0, max_size=3), st.sampled_from([0.0, 0.1, 0.5]))
def test_random_stacks_physical(layers, alpha):
    stack = Stack((*layers, Conductor((0.2, 1.1, 1.3), (3.4, 2.6, 2.5), alpha)))
    lobes = tmx.stack_to_lobes(stack, MU)
    assert np.all(np.isfinite(lobes.energy)) and np.all(lobes.energy >= 0)
    assert np.all(lobes.energy.sum(axis=-2) <= 1 + 1e-9)
    assert np.all((lobes.alpha >= 1e-4) & (lobes.alpha <= 1))


@pytest.mark.parametrize("name", GOLDEN["closer_than_tm6"])
def test_closer_to_mc_than_tm6(name):
    """Mean |albedo - mc| over the golden angles and channels: tmx is smaller than tm6 by more
    than three mc standard errors (so the gain is not noise)."""
    from service.commands._common import load_stack

    g = GOLDEN["stacks"][name]
    stack = load_stack(ROOT / g["file"])
    mu = np.cos(np.radians(GOLDEN["thetas_deg"]))
    mc, err = np.array(g["value"]), np.array(g["stderr"])
    e_tmx = np.mean(np.abs(albedo(stack, mu) - mc))
    e_tm6 = np.mean(np.abs(tm_core.albedo(stack, mu, model="tm6") - mc))
    assert e_tmx < e_tm6 - 3.0 * float(err.max())


@pytest.mark.parametrize("name", sorted(GOLDEN["stacks"]))
def test_agrees_with_mc(name):
    """Every golden albedo (13 suite stacks x 5 angles x 3 channels) within 0.01 + 3 mc standard
    errors of the mc value, and the mean error below 0.004 (the study of docs/tmx.md measures
    mean 0.0009, max 0.0051 over 57 stacks)."""
    from service.commands._common import load_stack

    g = GOLDEN["stacks"][name]
    stack = load_stack(ROOT / g["file"])
    mu = np.cos(np.radians(GOLDEN["thetas_deg"]))
    mc, err = np.array(g["value"]), np.array(g["stderr"])
    e = np.abs(albedo(stack, mu) - mc)
    assert np.all(e < 0.01 + 3.0 * err), e.max()
    assert e.mean() < 0.004


EDGE = [
    # a lossless high-index layer between two lower-index smooth interfaces: ordinates totally
    # reflected on both sides form a closed loop (a singular matrix before the leak)
    Stack(
        (
            Dielectric(0.0279, 0.01),
            Dielectric(2.149, 0.0),
            Dielectric(0.1448, 0.0),
            Dielectric(1.4367, 1.0),
            Conductor(1.654, 3.0, 0.5),
        )
    ),
    Stack(
        (
            Dielectric(1.6132, 0.0),
            Medium(1.0, (0.22, 0.26, 0.0), (0.0, 0.19, 0.0), -0.33),
            Dielectric(1.202, 0.0),
            Conductor(2.78, 1000.0, 0.05),
        )
    ),
    # the beam cannot enter a region of lower index than the ambient's (0 / 0 before the guard)
    Stack(
        (Dielectric(0.34, 0.0), Dielectric(2.008, 0.0), Conductor(2.57, 3.0, 1.0)), ambient_ior=1.33
    ),
    # alpha = 1e-3 (rough, just): the top's tabulated r and quadrature t must not sum above 1
    Stack(
        (
            Dielectric(1.632, 0.001),
            Medium(1.0, (0.0114, 0.015, 0.0), (0.0, 0.008, 0.0), -0.648),
            Conductor(1.564, 1000.0, 0.0),
        ),
        ambient_ior=0.5,
    ),
    # a top index beyond the tables' range [0.03, 4]: the top lobe integrates
    # from the clamped table (0.36 at eta 752), so the ordinates must take the same top r
    # (the mixture's albedo was 1.46 at 89.9 deg)
    Stack(
        (
            Dielectric(1000.0, 1e-5),
            Dielectric(0.001, 0.0),
            Medium(1e-6, 100.0, 0.1, -0.999),
            Medium(50.0, 0.0, 1000.0, 0.9),
            Conductor(0.001, 3.0, 1.0),
        ),
        ambient_ior=1.33,
    ),
    # a smooth top's table FGD 5e-5 above the exact Fresnel over a lossless stack (1.00005)
    Stack((Dielectric(3.0, 1e-5), Medium(50.0, 1.0, 0.0, 0.999), Conductor(0.001, 0.0, 0.0))),
]


@pytest.mark.parametrize("stack", EDGE, ids=range(len(EDGE)))
def test_edge_stacks_physical(stack):
    """Stacks a fuzz over the schema's ranges found: finite, non-negative, albedo <= 1."""
    lobes = tmx.stack_to_lobes(
        stack, np.array([1.0, 0.7, 0.3, 0.05, 1e-3, np.cos(np.radians(89.9))])
    )
    a = bsdf.albedo(lobes)
    assert np.all(np.isfinite(lobes.energy)) and np.all(lobes.energy >= 0)
    assert np.all(np.isfinite(a)) and np.all(a <= 1.0 + 1e-9)


def test_many_distinct_indices_bounded_and_exact_when_smooth():
    """Twelve smooth coats of distinct indices over a smooth conductor: the ordinate grid is
    bounded (more than MAX_FULL_SEGMENTS indices share about 4 x 16 ordinates) and the beam,
    carried exactly through smooth interfaces, gives the incoherent multilayer (Airy) sum."""
    from tm_core.models import ordinates

    iors = [1.2 + 0.07 * i for i in range(12)]
    stack = Stack(tuple(Dielectric(n, 0.0) for n in iors) + (Conductor(0.5, 2.0, 0.0),))
    g = ordinates._system(stack, "ss", ordinates.N_SEGMENT)[0]
    assert g.s.size <= 2 * ordinates.MAX_FULL_SEGMENTS * ordinates.N_SEGMENT
    mu = np.array([1.0, 0.6, 0.2])
    # exact: scalar adding bottom-up with Fresnel at each interface's cosines
    n_all = [1.0] + iors
    sin0 = np.sqrt(1.0 - mu**2)
    cos = [np.sqrt(1.0 - (sin0 / n) ** 2) for n in n_all]
    R = fresnel_conductor(
        cos[-1][:, None], np.array([0.5]) / n_all[-1], np.array([2.0]) / n_all[-1]
    )
    for k in range(len(iors) - 1, -1, -1):
        f = fresnel_dielectric(cos[k], n_all[k + 1] / n_all[k])[:, None]
        R = f + (1 - f) ** 2 * R / (1 - f * R)
    lobes = tmx.stack_to_lobes(stack, mu)
    np.testing.assert_allclose(lobes.energy.sum(axis=-2), R, rtol=1e-10)


# ------------------------------------------------------- lobes fitted to the angular solution
FIT = tmx.Features(fit=True)


def _hemisphere_quadrature(n=160):
    mu = (np.arange(n) + 0.5) / n
    phi = 2 * np.pi * (np.arange(2 * n) + 0.5) / (2 * n)
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - m * m)
    w = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    return w, 2 * np.pi / (2 * n * n)


def test_fit_is_off_by_default():
    assert tmx.Features().fit is False
    stack = Stack((Dielectric(1.5, 0.2), Medium(1.0, 0.5, 0.1, 0.6), MIRROR))
    assert tmx.stack_to_lobes(stack, MU).centre is None


@pytest.mark.slow
@pytest.mark.parametrize("layers", LOSSLESS, ids=range(len(LOSSLESS)))
def test_fit_white_furnace_conserving_is_exact(layers):
    """The fit changes the split, not the energies: the furnaces stay exact to 1e-9."""
    lobes = tmx.stack_to_lobes(Stack((*layers, MIRROR)), MU, microfacet="conserving",
                               features=FIT)
    assert lobes.centre is not None
    np.testing.assert_allclose(lobes.energy.sum(axis=-2), 1.0, atol=1e-9)
    np.testing.assert_allclose(bsdf.albedo(lobes), 1.0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["absorbing_rough_gold", "fig1_g090", "lossless_rough_coat_mirror",
                                  "smooth_coat_smooth_gold", "thin_medium_aluminium"])
def test_fit_keeps_the_albedo_and_is_physical(name):
    """Option on: the mixture's albedo equals the option-off albedo (the ordinate energies) to
    1e-12 (a rough top, a medium on top, smooth surfaces only); energies finite and >= 0,
    roughnesses in range."""
    from service.commands._common import load_stack

    stack = load_stack(ROOT / GOLDEN["stacks"][name]["file"])
    mu = np.cos(np.radians(GOLDEN["thetas_deg"]))
    on = tmx.stack_to_lobes(stack, mu, features=FIT)
    assert np.all(np.isfinite(on.energy)) and np.all(on.energy >= 0)
    assert np.all((on.alpha >= 1e-4) & (on.alpha <= 1))
    np.testing.assert_allclose(bsdf.albedo(on), albedo(stack, mu), rtol=0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("layers", [
    (Dielectric(1.5, 0.2), Medium(1.0, (0.5, 0.6, 0.7), (0.1, 0.05, 0.0), 0.8)),
    (Medium(0.7, 0.9, 0.1, -0.4),),
], ids=["coat_medium", "medium_on_top"])
def test_fit_mixture_is_consistent(layers):
    """Integral of f cos = albedo (1e-3), pdf integrates to 1, and importance sampling's mean
    weight is the albedo within 4 standard errors: the guarantees of tm_core.bsdf, with the
    fitted lobes' centres."""
    stack = Stack((*layers, Conductor((0.2, 0.9, 1.1), (3.4, 2.6, 2.5), 0.2)))
    w, dw = _hemisphere_quadrature(100)
    for theta in (10.0, 55.0):
        t = np.radians(theta)
        wi = np.array([np.sin(t), 0.0, np.cos(t)])
        lobes = tmx.stack_to_lobes(stack, np.array(np.cos(t)), features=FIT)
        a = bsdf.albedo(lobes)
        np.testing.assert_allclose((bsdf.evaluate(lobes, wi, w) * w[:, 2:3]).sum(0) * dw, a,
                                   rtol=1e-3)
        assert bsdf.pdf(lobes, wi, w).sum() * dw == pytest.approx(1.0, abs=2e-3)
        s = bsdf.sample(lobes, wi, np.random.default_rng(5).random((20_000, 3)))
        se = s.weight.std(axis=0) / np.sqrt(20_000)
        assert np.all(np.abs(s.weight.mean(axis=0) - a) < 4 * se + 1e-12)
        np.testing.assert_allclose(s.pdf[s.lobe >= 0], bsdf.pdf(lobes, wi, s.wo)[s.lobe >= 0],
                                   rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["thick_white_silver"])
def test_fit_follows_the_angular_solution(name):
    """In-plane f cos at 30 and 60 deg against the default-resolution angular solution (itself
    within 3 s.e. + 2 % of mc, docs/angular.md): relative L1 below 0.04, where the class split is
    0.05-0.12 off (docs/tmx.md § Lobes fitted to the angular solution)."""
    from service.commands._common import load_stack
    from tm_core.models import angular

    stack = load_stack(ROOT / "examples" / "validation" / f"{name}.json")
    ref = angular.solve(stack)
    r = np.radians(np.arange(-85.0, 86.0, 5.0))
    wo = np.stack([np.sin(r), 0 * r, np.cos(r)], axis=-1)
    for theta in (30.0, 60.0):
        t = np.radians(theta)
        wi = np.broadcast_to([np.sin(t), 0.0, np.cos(t)], wo.shape)
        truth = ref.f(wi, wo) * wo[:, 2:3]
        errs = []
        for feats in (FIT, tmx.Features()):
            lobes = tmx.stack_to_lobes(stack, np.full(wo.shape[0], np.cos(t)), features=feats)
            f = bsdf.evaluate(lobes, wi, wo) * wo[:, 2:3]
            errs.append(np.abs(f - truth).sum() / truth.sum())
        assert errs[0] < 0.04 and errs[0] < errs[1] - 0.02, errs


@pytest.mark.parametrize("stack", EDGE, ids=range(len(EDGE)))
def test_fit_edge_stacks_physical(stack):
    """The schema-range edge stacks with the option on: finite, non-negative, albedo <= 1."""
    lobes = tmx.stack_to_lobes(
        stack, np.array([1.0, 0.7, 0.3, 0.05, 1e-3, np.cos(np.radians(89.9))]), features=FIT
    )
    a = bsdf.albedo(lobes)
    assert np.all(np.isfinite(lobes.energy)) and np.all(lobes.energy >= 0)
    assert np.all(np.isfinite(a)) and np.all(a <= 1.0 + 1e-9)
