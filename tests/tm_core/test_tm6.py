"""The faithful TM6 model (tm_core.models.tm6): the reference numbers of docs/tm6.md (the white
medium over a grey base, the worked example), white furnaces, invariance under splitting a medium
or inserting an index-matched interface, batching, many layers, lobe layout, and physical bounds
on random stacks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tm_core
from tests.tm_core import transfer_oracle as oracle
from tm_core import Conductor, Dielectric, Diffuse, Medium, Stack
from tm_core.kernels import ggx, tables
from tm_core.kernels.fresnel import fresnel_conductor
from tm_core.models.tm6 import MU_T_MIN, stack_to_lobes, tm6_result

# ----------------------------------------------------------------------------------------------
# Injected factor tables
# ----------------------------------------------------------------------------------------------


def grey_base(rho):
    """FGD stand-in: the conductor reflects ``rho`` (grey, any angle); dielectrics are smooth."""

    def fgd(mu, alpha, eta, kappa):
        mu, alpha, eta, kappa = np.broadcast_arrays(
            *(np.asarray(v, dtype=float) for v in (mu, alpha, eta, kappa))
        )
        return np.where(kappa > 0, rho, fresnel_conductor(mu, eta, kappa))

    return fgd


def smooth_fresnel(mu, alpha, eta, kappa):
    """The worked example's "smooth-Fresnel stand-in" (docs/tm6.md § Reference numbers):
    FGD(mu, alpha, eta, kappa) ~ F(mu; eta, kappa)."""
    return fresnel_conductor(mu, eta, kappa)


def no_tir(mu, alpha, eta):
    return np.zeros(np.broadcast_shapes(np.shape(mu), np.shape(alpha)))


def soft_tir(mu, alpha, eta):
    """A smooth, alpha-dependent TIR stand-in (a step at the critical cosine, widened by alpha):
    enough to make the "next reflecting component" rule matter (docs/tm6.md § Decisions)."""
    mu_c = np.sqrt(1.0 - np.asarray(eta, dtype=float) ** 2)
    x = (mu_c - np.asarray(mu)) / (0.05 + np.asarray(alpha))
    return 0.5 * (1.0 + np.tanh(2.0 * x))


def quadrature_tir(mu, alpha, eta, n=500):
    """TIR(mu, alpha, eta) (docs/tm6.md § TIR) by a stratified VNDF rule (independent of
    tm_core.kernels.tables): the fraction of a GGX reflection lobe (F = 1, uncorrelated Smith)
    with sin(theta_o) > eta."""
    mu, alpha = np.broadcast_arrays(np.asarray(mu, dtype=float), np.asarray(alpha, dtype=float))
    u = (np.arange(n) + 0.5) / n
    u1, u2 = np.meshgrid(u, u, indexing="ij")
    mu_c = np.sqrt(1.0 - float(eta) ** 2)
    out = np.empty(mu.shape)
    for idx in np.ndindex(mu.shape):
        m, a = mu[idx], alpha[idx]
        wi = np.broadcast_to(np.array([np.sqrt(1.0 - m * m), 0.0, m]), u1.shape + (3,))
        wo = ggx.reflect(wi, ggx.sample_vndf(wi, np.full(u1.shape, a), u1, u2))
        w = np.where(wo[..., 2] > 0, ggx.smith_g1(wo[..., 2], a), 0.0)
        out[idx] = np.sum(w * (wo[..., 2] < mu_c)) / np.sum(w)
    return out


MU = np.array([1.0, 0.8, 0.5, 0.2, 0.05])


def totals(res):
    """(..., 3, C) per-flux totals R_P, R_F, R_B over all lobes."""
    return res.flux_totals()


# ----------------------------------------------------------------------------------------------
# docs/tm6.md § Reference numbers: the white medium over a grey base, the worked example
# ----------------------------------------------------------------------------------------------

FIG1 = [
    # g, mu, T_p, R_b, T_f, (P, F, B) totals, (g_P, g_F, g_B) energy-weighted
    (0.9, 1.0, 0.470, 0.0166, 0.983, (0.199, 0.672, 0.030), (1.0, 0.822, -0.79)),
    (0.0, 1.0, 0.470, 0.274, 0.726, (0.199, 0.306, 0.399), (1.0, 0.0, 0.0)),
    (0.9, 0.5, 0.221, 0.0326, 0.967, (0.0439, 0.799, 0.0574), (1.0, 0.730, -0.694)),
    (0.0, 0.5, 0.221, 0.430, 0.570, (0.0439, 0.300, 0.563), (1.0, 0.0, 0.0)),
]


@pytest.mark.parametrize(("g", "mu", "t_p", "r_b", "t_f", "energies", "asym"), FIG1)
def test_fig1_rows(g, mu, t_p, r_b, t_f, energies, asym):
    """Unit-depth white medium (sigma_s 0.755) over a grey rho = 0.9 smooth base, no top
    interface; the energies are per-flux totals over all lobes."""
    stack = Stack((Medium(1.0, 0.755, 0.0, g), Conductor(1.0, 1.0, 0.0)))
    res = tm6_result(stack, np.array([mu]), fgd=grey_base(0.9), tir=no_tir)
    med = res.factors[0].diag
    assert med is not None
    np.testing.assert_allclose(
        [med.T_p[0, 0], med.R_b[0, 0], med.T_f[0, 0]], [t_p, r_b, t_f], atol=6e-4
    )
    e = totals(res)[0, :, 0]
    np.testing.assert_allclose(e, energies, atol=6e-4)
    # the asymmetries are energy-weighted means over the lobes of each flux
    lob = res.lobes
    for x, name in enumerate(tm_core.FLUXES):
        sel = [f == name for f in lob.flux]
        w = lob.energy[0, sel, 0]
        np.testing.assert_allclose(np.sum(w * res.g[0, sel]) / np.sum(w), asym[x], atol=6e-3)
    np.testing.assert_allclose(e.sum(), sum(energies), atol=1e-3)


@pytest.mark.parametrize(("mu", "e_b", "g_b"), [(1.0, 0.0130, -0.722), (0.5, 0.0248, -0.581)])
def test_fig1_conductor_backward_lobe(mu, e_b, g_b):
    stack = Stack((Medium(1.0, 0.755, 0.0, 0.9), Conductor(1.0, 1.0, 0.0)))
    res = tm6_result(stack, np.array([mu]), fgd=grey_base(0.9), tir=no_tir)
    lob = res.lobes
    j = [i for i in range(lob.n_lobes) if lob.component[i] == 1 and lob.flux[i] == "backward"]
    assert len(j) == 1 and lob.retro[j[0]]
    np.testing.assert_allclose([lob.energy[0, j[0], 0], res.g[0, j[0]]], [e_b, g_b], atol=6e-4)


WORKED_EXAMPLE = Stack(
    (Dielectric(1.5, 0.1), Medium(1.0, 0.755, 0.0, 0.9), Conductor(0.2, 3.0, 0.05))
)


def test_worked_example():
    """The worked example: the conductor (0.2, 3) is absolute (divided by the coat's 1.5), TIR on,
    smooth-Fresnel FGD stand-in; sum 0.8904."""
    res = tm6_result(WORKED_EXAMPLE, np.array([1.0]), fgd=smooth_fresnel, tir=quadrature_tir)
    lob = res.lobes
    expected = {  # (component, flux): (e, g, alpha)
        (0, "primary"): (0.040, 0.881, 0.10),
        (1, "backward"): (0.014, -0.73, 1.0),
        (2, "primary"): (0.182, 0.891, 0.093),
        (2, "forward"): (0.638, 0.650, 0.28),
        (2, "backward"): (0.018, -0.51, 1.0),
    }
    for i in range(lob.n_lobes):
        key = (int(lob.component[i]), lob.flux[i])
        if key in expected:
            e, g, a = expected[key]
            np.testing.assert_allclose(lob.energy[0, i, 0], e, atol=1e-3, err_msg=str(key))
            np.testing.assert_allclose(res.g[0, i], g, atol=6e-3, err_msg=str(key))
            np.testing.assert_allclose(lob.alpha[0, i], a, atol=6e-3, err_msg=str(key))
        else:
            assert lob.energy[0, i, 0] < 1e-3, key
    np.testing.assert_allclose(lob.energy.sum(), 0.8904, atol=1e-3)
    # the two other readings (no TIR, relative constants) give visibly different sums
    no = tm6_result(WORKED_EXAMPLE, np.array([1.0]), fgd=smooth_fresnel, tir=no_tir)
    np.testing.assert_allclose(no.lobes.energy.sum(), 0.900, atol=1e-3)
    rel = Stack((Dielectric(1.5, 0.1), Medium(1.0, 0.755, 0.0, 0.9), Conductor(0.3, 4.5, 0.05)))
    relative = tm6_result(rel, np.array([1.0]), fgd=smooth_fresnel, tir=quadrature_tir)
    np.testing.assert_allclose(relative.lobes.energy.sum(), 0.916, atol=1.5e-3)


# ----------------------------------------------------------------------------------------------
# White furnace
# ----------------------------------------------------------------------------------------------

LOSSLESS = [
    (Dielectric(1.5, 0.0), Medium(1.0, 0.755, 0.0, 0.9)),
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


@pytest.mark.parametrize("tir", [no_tir, soft_tir], ids=["no_tir", "soft_tir"])
@pytest.mark.parametrize("layers", LOSSLESS, ids=range(len(LOSSLESS)))
def test_white_furnace_injected(layers, tir):
    """Lossless factors over an exact rho = 1 base reflect everything: R_P + R_F + R_B = 1."""
    stack = Stack((*layers, Conductor(1.0, 1.0, 0.2)))
    res = tm6_result(stack, MU, fgd=grey_base(1.0), tir=tir)
    total = res.cumulative[-1].sum(axis=-2)  # R_P + R_F + R_B of the whole stack
    np.testing.assert_allclose(total, 1.0, atol=1e-9)
    np.testing.assert_allclose(res.lobes.energy.sum(axis=-2), 1.0, atol=1e-6)


def real_tables_with_mirror(mu, alpha, eta, kappa):
    """The real FGD table for dielectrics, an exact rho = 1 base."""
    kappa = np.asarray(kappa, dtype=float)
    return np.where(kappa > 0, 1.0, tables.fgd(mu, alpha, eta, np.zeros_like(kappa)))


@pytest.mark.parametrize("layers", LOSSLESS[:4], ids=range(4))
def test_white_furnace_real_tables(layers):
    stack = Stack((*layers, Conductor(1.0, 1.0, 0.2)))
    res = tm6_result(stack, MU, fgd=real_tables_with_mirror)
    np.testing.assert_allclose(res.lobes.energy.sum(axis=-2), 1.0, atol=1e-6)


# ----------------------------------------------------------------------------------------------
# Splitting invariance (docs/tm6.md § Asymmetry corrections)
# ----------------------------------------------------------------------------------------------


def flux_summary(stack, **kw):
    res = tm6_result(stack, MU, **kw)
    return res, totals(res)


@pytest.mark.parametrize(
    "kw",
    [{"fgd": grey_base(0.8), "tir": soft_tir}, {}],
    ids=["injected", "real_tables"],
)
def test_splitting_a_medium_or_inserting_an_index_matched_interface_changes_nothing(kw):
    coat, base = Dielectric(1.5, 0.2), Conductor((0.2, 0.5), (3.0, 2.5), 0.3)
    med = Medium(1.0, 1.2, (0.05, 0.2), 0.8)
    half = Medium(0.5, 1.2, (0.05, 0.2), 0.8)
    ref, ref_tot = flux_summary(Stack((coat, med, base)), **kw)
    split, split_tot = flux_summary(Stack((coat, half, half, base)), **kw)
    matched, matched_tot = flux_summary(Stack((coat, Dielectric(1.5, 0.7), med, base)), **kw)
    np.testing.assert_allclose(split_tot, ref_tot, atol=1e-12)
    np.testing.assert_allclose(matched_tot, ref_tot, atol=1e-12)
    # The lobes of the interface and the conductor are unchanged, lobe for lobe.
    for other, extra in ((split, 1), (matched, 1)):
        for i in range(ref.lobes.n_lobes):
            c, flux = int(ref.lobes.component[i]), ref.lobes.flux[i]
            if c == 1:
                continue  # the medium itself (its lobes are split between the halves)
            c_other = c if c == 0 else c + extra
            j = [
                k
                for k in range(other.lobes.n_lobes)
                if other.lobes.component[k] == c_other and other.lobes.flux[k] == flux
            ]
            np.testing.assert_allclose(
                other.lobes.energy[:, j[0]], ref.lobes.energy[:, i], atol=1e-12
            )
            np.testing.assert_allclose(other.lobes.alpha[:, j[0]], ref.lobes.alpha[:, i], atol=1e-9)
    # An index-matched interface emits three zero lobes.
    assert np.all(matched.lobes.energy[:, matched.lobes.component == 1] == 0.0)


def test_zero_thickness_medium_is_no_component():
    a = Stack(
        (
            Dielectric(1.5, 0.2),
            Medium(0.0, 5.0, 1.0, 0.3),
            Medium(1.0, 0.5, 0.1, 0.5),
            Conductor(0.2, 3.0, 0.1),
        )
    )
    b = Stack((Dielectric(1.5, 0.2), Medium(1.0, 0.5, 0.1, 0.5), Conductor(0.2, 3.0, 0.1)))
    ea, eb = totals(tm6_result(a, MU)), totals(tm6_result(b, MU))
    np.testing.assert_allclose(ea, eb, atol=1e-13)


# ----------------------------------------------------------------------------------------------
# Shapes, batching, layout
# ----------------------------------------------------------------------------------------------

COATED = Stack(
    (
        Dielectric(1.5, 0.1),
        Medium(1.0, 0.755, (0.0, 0.1, 0.3), 0.9),
        Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.05),
    )
)


def test_batched_equals_one_at_a_time():
    rng = np.random.default_rng(3)
    mu = rng.uniform(0.01, 1.0, (2, 3))
    batched = stack_to_lobes(COATED, mu)
    assert batched.energy.shape == (2, 3, 7, 3) and batched.alpha.shape == (2, 3, 7)
    for idx in np.ndindex(mu.shape):
        single = stack_to_lobes(COATED, np.array(mu[idx]))
        assert single.energy.shape == (7, 3)
        np.testing.assert_allclose(batched.energy[idx], single.energy, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(batched.alpha[idx], single.alpha, rtol=1e-13)


def test_chunked_equals_unchunked():
    mu = np.linspace(0.001, 1.0, 9000)  # more than one block of DIRECTION_BLOCK = 8192
    a = stack_to_lobes(COATED, mu)
    b = tm6_result(COATED, mu).lobes
    np.testing.assert_array_equal(a.energy, b.energy)
    np.testing.assert_array_equal(a.alpha, b.alpha)


def test_lobe_layout_of_a_coated_conductor():
    lob = stack_to_lobes(COATED, np.array([0.7]))
    assert lob.n_lobes == 1 + 3 * 2
    assert lob.flux == ("primary",) + ("primary", "forward", "backward") * 2
    assert list(lob.component) == [0, 1, 1, 1, 2, 2, 2]
    assert list(lob.retro) == [False, False, False, True, False, False, True]
    assert lob.normalized
    assert lob.top is not None and lob.top.alpha == 0.1
    np.testing.assert_allclose(lob.top.eta, 1.5)
    np.testing.assert_allclose(lob.top.kappa, 0.0)
    # lobe 0 is the top interface's FGD, its alpha the interface's (round trip of G).
    np.testing.assert_allclose(lob.energy[0, 0], tables.fgd(0.7, 0.1, 1.5, 0.0), rtol=1e-12)
    np.testing.assert_allclose(lob.alpha[0, 0], 0.1, rtol=1e-9)


def test_medium_under_the_ambient_has_no_top_lobe():
    stack = Stack((Medium(1.0, 0.755, 0.0, 0.9), Dielectric(1.4, 0.1), Conductor(0.2, 3.0, 0.1)))
    res = tm6_result(stack, MU)
    lob = res.lobes
    assert lob.top is None
    assert lob.n_lobes == 1 + 3 * 2
    assert lob.flux[0] == "backward" and lob.retro[0] and lob.component[0] == 0
    # the dropped P and F slots of a lone medium are exactly zero
    np.testing.assert_allclose(res.cumulative[0][..., :2, :], 0.0, atol=1e-15)
    np.testing.assert_allclose(lob.energy[:, 0], res.factors[0].diag.R_b, rtol=1e-12)


@pytest.mark.parametrize("alpha", [0.0, 0.3, 0.9])
def test_bare_conductor_is_one_lobe_equal_to_fgd(alpha):
    stack = Stack((Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), alpha),), ambient_ior=1.0)
    lob = stack_to_lobes(stack, MU)
    assert lob.n_lobes == 1 and lob.flux == ("primary",) and lob.top is not None
    fgd = tables.fgd(MU[:, None], alpha, np.array([0.18, 0.54, 1.36]), np.array([3.42, 2.23, 1.86]))
    np.testing.assert_allclose(lob.energy[:, 0], fgd, rtol=1e-12)
    np.testing.assert_allclose(tm_core.albedo(stack, MU), fgd, rtol=1e-12)


def test_ambient_index_divides_the_conductor():
    base = Conductor(0.4, 3.0, 0.2)
    wet = stack_to_lobes(Stack((base,), ambient_ior=1.33), MU)
    np.testing.assert_allclose(
        wet.energy[:, 0, 0], tables.fgd(MU, 0.2, 0.4 / 1.33, 3.0 / 1.33), rtol=1e-12
    )
    np.testing.assert_allclose(wet.top.eta, 0.4 / 1.33)


def test_diffuse_base_is_rejected():
    msg = (
        r"layers\[1\]: a diffuse base is not supported by model='tm6' \(no analytic model has "
        r"one; the Monte Carlo reference tm_core.mc.albedo does\)"
    )
    with pytest.raises(ValueError, match=msg):
        stack_to_lobes(Stack((Dielectric(1.5), Diffuse(0.5))), np.array([1.0]))


def test_api_dispatches_to_tm6():
    mu = np.array([0.9, 0.3])
    a = tm_core.lobes(COATED, mu, model="tm6")
    b = stack_to_lobes(COATED, mu)
    np.testing.assert_array_equal(a.energy, b.energy)
    np.testing.assert_allclose(tm_core.albedo(COATED, mu, model="tm6").shape, (2, 3))


# ----------------------------------------------------------------------------------------------
# Robustness: many layers, grazing, critical angle
# ----------------------------------------------------------------------------------------------


def sixteen_layers(absorbing: bool):
    layers = []
    for k in range(8):
        layers.append(Dielectric(1.3 + 0.05 * k, 0.1 * (k % 3)))
        layers.append(Medium(0.3 + k, 0.5 + k, 0.05 * k if absorbing else 0.0, 0.2 * (k % 4)))
    layers.append(Medium(2.0, 1.0, 0.1 if absorbing else 0.0, 0.5))  # consecutive media
    return layers


def test_sixteen_plus_layers_run_and_conserve():
    layers = sixteen_layers(absorbing=False)
    stack = Stack((*layers, Conductor(1.0, 1.0, 0.1)))
    assert len(stack.layers) == 18
    res = tm6_result(stack, MU, fgd=grey_base(1.0), tir=soft_tir)
    assert res.lobes.n_lobes == 1 + 3 * 17
    np.testing.assert_allclose(res.lobes.energy.sum(axis=-2), 1.0, atol=1e-6)
    real = stack_to_lobes(Stack((*sixteen_layers(True), Conductor(0.2, 3.0, 0.3))), MU)
    total = real.energy.sum(axis=-2)
    assert np.all(np.isfinite(real.energy)) and np.all(total > 0) and np.all(total <= 1.0)


def test_very_thick_stack_at_grazing_incidence_is_finite():
    layers = [Dielectric(1.5, 0.3)] + [Medium(500.0, 10.0, 5.0, 0.9) for _ in range(20)]
    stack = Stack((*layers, Conductor(0.2, 3.0, 0.3)))
    lob = stack_to_lobes(stack, np.array([1e-6, 0.01, 1.0]))
    assert np.all(np.isfinite(lob.energy)) and np.all(np.isfinite(lob.alpha))
    # nothing reaches the metal: the albedo is the coat plus the semi-infinite medium
    np.testing.assert_allclose(lob.energy[:, -3:], 0.0, atol=1e-12)


def test_rarer_layer_past_the_critical_angle():
    """eta < 1 (a dense ambient over a rarer layer): Snell fails past the critical angle; the mean
    cosine is clamped to MU_T_MIN, the results stay finite and bounded."""
    stack = Stack(
        (Dielectric(1.0, 0.2), Medium(1.0, 1.0, 0.1, 0.5), Conductor(0.2, 3.0, 0.2)),
        ambient_ior=1.5,
    )
    mu = np.array([1.0, 0.8, 0.75, 0.7, 0.3, 0.01])  # critical cosine 0.745
    res = tm6_result(stack, mu)
    assert np.all(res.factors[1].mu >= MU_T_MIN)
    total = res.lobes.energy.sum(axis=-2)
    assert np.all(np.isfinite(total)) and np.all(total <= 1.0 + 1e-9) and np.all(total >= 0.0)


# ----------------------------------------------------------------------------------------------
# Random stacks: energies >= 0, total <= 1
# ----------------------------------------------------------------------------------------------

layer_st = st.one_of(
    st.builds(Dielectric, st.floats(1.05, 2.5), st.floats(0.0, 1.0)),
    st.builds(
        Medium,
        st.floats(0.0, 5.0),
        st.tuples(*[st.floats(0.0, 5.0)] * 3),
        st.tuples(*[st.floats(0.0, 2.0)] * 3),
        st.floats(-0.9, 0.95),
    ),
)


@settings(
    max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    layers=st.lists(layer_st, min_size=0, max_size=6),
    alpha=st.floats(0.0, 1.0),
    ambient=st.sampled_from([1.0, 1.33]),
)
def test_random_stacks_are_physical(layers, alpha, ambient):
    stack = Stack(
        (*layers, Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), alpha)), ambient_ior=ambient
    )
    lob = stack_to_lobes(stack, MU)
    assert lob.n_lobes == 1 + 3 * len(layers)
    assert np.all(lob.energy >= 0.0)
    assert np.all(lob.energy.sum(axis=-2) <= 1.0 + 1e-6)
    assert np.all((lob.alpha >= 1e-4) & (lob.alpha <= 1.0))


def test_lobe_g_averages_only_channels_that_carry_the_lobe():
    """Pitfall 10: a channel without scattering has no F/B lobe; it is left out of the average."""
    base = Conductor(0.2, 3.0, 0.0)
    mixed = tm6_result(
        Stack((Medium(1.0, (0.0, 1.0, 1.0), 0.0, 0.7), base)), MU, fgd=grey_base(0.9), tir=no_tir
    )
    grey = tm6_result(Stack((Medium(1.0, 1.0, 0.0, 0.7), base)), MU, fgd=grey_base(0.9), tir=no_tir)
    f = next(i for i in range(mixed.lobes.n_lobes) if mixed.lobes.flux[i] == "forward")
    np.testing.assert_allclose(mixed.lobes.energy[:, f, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(mixed.g[:, f], grey.g[:, f], rtol=1e-12)
    # the medium's own primary lobe is empty (a slab reflects no unscattered light)
    coated = tm6_result(COATED, MU)
    p = next(
        i
        for i in range(coated.lobes.n_lobes)
        if coated.lobes.component[i] == 1 and coated.lobes.flux[i] == "primary"
    )
    np.testing.assert_allclose(coated.delta[:, p], 0.0, atol=1e-15)


@pytest.mark.parametrize(
    "stack",
    [COATED, Stack((*sixteen_layers(True), Conductor(0.2, 3.0, 0.3)))],
    ids=["coated", "17"],
)
def test_adding_equals_the_transfer_matrix_extraction(stack):
    """The reflectances come from star products (stable); the transfer matrices (kept as
    diagnostics, docs/tm6.md § Transfer form and scattering form) give the same cumulative values
    with the extraction of the test oracle."""
    res = tm6_result(stack, MU)
    acc = None
    for k, f in enumerate(res.factors):
        if f.null:
            continue
        if f.kind == "conductor":
            R = oracle.reflectances(acc, f.rho2)
        else:
            acc = f.M if acc is None else oracle.matmul(acc, f.M)
            R = oracle.reflectances(acc)
        full = [np.broadcast_to(v, (2, stack.n_channels, MU.size)) for v in R]
        np.testing.assert_allclose(
            res.cumulative[k], np.stack([v[0].T for v in full], axis=-2), rtol=1e-8, atol=1e-12
        )
        np.testing.assert_allclose(
            res.cumulative_g[k], np.stack([v[1].T for v in full], axis=-2), rtol=1e-8, atol=1e-12
        )


def test_thick_white_slab_over_trapping_interfaces_conserves():
    """Found by fuzzing: a thick conservative slab at grazing incidence over two interfaces that
    totally reflect (past the critical angle) lost all digits in the transfer form (total 1.045)."""
    stack = Stack(
        (
            Medium(1000.0, (0.0, 8.1, 1e-9), (1e-12, 0.0, 2.18), -0.99),
            Dielectric(1.0, 0.0),
            Dielectric(0.887, 0.0),
            Conductor((1.16, 1.64, 1.83), (1.89, 0.0, 1.89), 0.76),
        ),
        ambient_ior=2.0,
    )
    mu = np.array([1e-7, 1e-4, 0.01, 0.1, 1.0])
    total = stack_to_lobes(stack, mu).energy.sum(axis=-2)
    assert np.all(total <= 1.0 + 1e-9)
    # past the critical angle (mu < 0.866) nothing reaches the metal and channel 1 is white
    np.testing.assert_allclose(total[:4, 1], 1.0, atol=1e-6)


def extreme_stack(rng):
    layers = []
    for _ in range(rng.integers(0, 10)):
        if rng.random() < 0.5:
            ior = float(rng.choice([1.0, 1.00001, rng.uniform(1.0, 3.0), rng.uniform(0.5, 1.0)]))
            layers.append(Dielectric(ior, float(rng.choice([0.0, 1.0, rng.uniform(0, 1)]))))
        else:
            d = float(rng.choice([0.0, rng.uniform(0, 5), 1e3]))
            ss = tuple(rng.choice([0.0, 1e-9, rng.uniform(0, 10), 100.0], 3))
            sa = tuple(rng.choice([0.0, 1e-12, rng.uniform(0, 3)], 3))
            g = float(rng.choice([0.0, 0.99, -0.99, rng.uniform(-0.9, 0.99)]))
            layers.append(Medium(d, ss, sa, g))
    base = Conductor(
        tuple(rng.uniform(0.05, 3, 3)),
        tuple(rng.choice([0.0, rng.uniform(0, 5)], 3)),
        float(rng.uniform(0, 1)),
    )
    return Stack((*layers, base), ambient_ior=float(rng.choice([1.0, 1.33, 2.0])))


def test_extreme_random_stacks_stay_physical():
    """Thick (d = 1000) and white or opaque layers, exact index matches, TIR past the critical
    angle, g = +-0.99, mu down to 1e-7 (RuntimeWarnings are errors here): finite, >= 0, <= 1."""
    rng = np.random.default_rng(1)
    mu = np.array([1e-7, 1e-4, 1e-3, 0.01, 0.2, 0.5, 0.9, 1.0])
    for _ in range(40):
        stack = extreme_stack(rng)
        lob = stack_to_lobes(stack, mu)
        assert np.all(np.isfinite(lob.energy)) and np.all(np.isfinite(lob.alpha)), stack
        assert np.all(lob.energy >= 0.0), stack
        assert np.all(lob.energy.sum(axis=-2) <= 1.0 + 1e-9), stack


def test_leading_no_components_leave_the_conductor_as_top_lobe():
    stack = Stack((Dielectric(1.0, 0.3), Medium(0.0, 1.0), Conductor(0.2, 3.0, 0.2)))
    res = tm6_result(stack, MU, fgd=smooth_fresnel, tir=no_tir)
    lob = res.lobes
    assert lob.n_lobes == 7 and list(lob.component) == [2, 0, 0, 0, 1, 1, 1]
    assert lob.top is not None and lob.top.alpha == 0.2
    np.testing.assert_allclose(lob.energy[:, 0, 0], fresnel_conductor(MU, 0.2, 3.0), rtol=1e-12)
    assert np.all(lob.energy[:, 1:] == 0.0)
