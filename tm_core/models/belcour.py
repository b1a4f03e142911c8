"""Belcour 2018 baseline: the statistical adding operators as GGX lobes (``model="belcour"``).

L. Belcour, "Efficient Rendering of Layered Materials using an Atomic Decomposition with
Statistical Operators", SIGGRAPH 2018. This is a *faithful reproduction* of the method as its
reference code runs it (``docs/belcour.md``), including its known deficiencies, so that TM6 can
be measured against it:

* each interface's energies come from the FGD table at a "temp roughness" that includes the spread
  of the incoming lobe;
* the transmitted roughness is scaled with normal-incidence cosines;
* TIR is an energy-only correction of the stack above (decoupling approximation);
* a medium is single forward scattering only: no back-scatter, no multiple scattering, so every
  photon it scatters more than once, or backwards, is lost.

One lobe per dielectric interface and one for the conductor, all centred on the mirror direction,
plain ``e D G2 / (4 mu_i mu_o)`` lobes (``normalized=False``), no top-lobe correction.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tm_core.kernels import tables
from tm_core.kernels.ggx import ALPHA_MIN
from tm_core.lobes import Lobes
from tm_core.models.common import bounded_stack, positive_ratio, supported_components
from tm_core.stack import Component, Stack

__all__ = [
    "ALPHA_MIN",
    "G_MIN",
    "hg_variance",
    "roughness_to_variance",
    "stack_to_lobes",
    "variance_to_roughness",
]

#: HG asymmetries are clamped to [G_MIN, 1] before the variance fit (it diverges at g = 0).
G_MIN = 1e-4
#: alpha^1.1 is clamped below 1 - X_EPS, so f(1) = 1e9 instead of infinity; f^-1(1e9) = 1 - 1e-9.
_X_EPS = 1e-9


def roughness_to_variance(alpha: np.ndarray | float) -> np.ndarray:
    """Belcour's "best fit" roughness-to-variance map f(alpha) = alpha^1.1 / (1 - alpha^1.1).

    Parameters
    ----------
    alpha : (...) array_like
        GGX roughness, clipped to [0, 1].

    Returns
    -------
    (...) ndarray
        Variance in [0, 1e9]; f(1) is infinite and is clamped to about 1e9.
    """
    x = np.clip(np.asarray(alpha, dtype=float), 0.0, 1.0) ** 1.1
    x = np.minimum(x, 1.0 - _X_EPS)
    return x / (1.0 - x)


def variance_to_roughness(variance: np.ndarray | float) -> np.ndarray:
    """Inverse of :func:`roughness_to_variance`: alpha = (s / (1 + s))^(1/1.1).

    Parameters
    ----------
    variance : (...) array_like
        Variance, >= 0 (negative values are treated as 0, +inf gives 1).

    Returns
    -------
    (...) ndarray
        GGX roughness in [0, 1].
    """
    s = np.maximum(np.asarray(variance, dtype=float), 0.0)
    with np.errstate(invalid="ignore"):
        ratio = np.where(np.isinf(s), 1.0, s / (1.0 + s))
    return ratio ** (1.0 / 1.1)


def hg_variance(g: np.ndarray | float) -> np.ndarray:
    """Belcour's variance of an HG forward-scattering lobe: ((1 - g)/g)^0.8 / (1 + g).

    ``g`` is clamped to [1e-4, 1] first, so g <= 0 (isotropic or backward media) gives the
    largest variance, about 1585 (alpha ~ 1), and g = 1 gives 0.

    Parameters
    ----------
    g : (...) array_like
        HG asymmetry in (-1, 1).

    Returns
    -------
    (...) ndarray
        Variance >= 0.
    """
    gc = np.clip(np.asarray(g, dtype=float), G_MIN, 1.0)
    return ((1.0 - gc) / gc) ** 0.8 / (1.0 + gc)


def _tir_escape(mu: np.ndarray, alpha: np.ndarray, eta: float) -> np.ndarray:
    """Belcour's TIR semantics: the fraction of a lobe inside the layer that escapes upward.

    ``eta = n_far / n_near``. Our table ``tables.tir`` is the reflected fraction beyond the
    critical angle (TM semantics), so the escaping fraction is ``1 - tables.tir``. An upward
    interface into a denser (or equal) medium has no critical angle: everything escapes.
    """
    if eta >= 1.0:
        return np.ones_like(mu)
    # alpha is passed as is (no ALPHA_MIN floor): at alpha = 0 the table is the exact step.
    trapped = tables.tir(mu, alpha, np.full_like(mu, eta))
    return 1.0 - np.clip(trapped, 0.0, 1.0)


class _State(NamedTuple):
    """The stack above, after the components processed so far: spectral energies R0i, T0i (seen
    from the top) and Ri0, Ti0 (seen from below), (..., C); scalar variances s_t0i, s_ri0, s_ti0
    and Jacobian products j0i, ji0, (...)."""

    R0i: np.ndarray
    T0i: np.ndarray
    Ri0: np.ndarray
    Ti0: np.ndarray
    s_t0i: np.ndarray
    s_ri0: np.ndarray
    s_ti0: np.ndarray
    j0i: np.ndarray
    ji0: np.ndarray


class _Atomic(NamedTuple):
    """One component's statistical operators: energies R12, R21, T12, T21 (..., C) (1: above,
    2: below), variances s_r12, s_r21, s_t12, s_t21 and Jacobians j12, j21 (...)."""

    R12: np.ndarray
    R21: np.ndarray
    T12: np.ndarray
    T21: np.ndarray
    s_r12: np.ndarray
    s_r21: np.ndarray
    s_t12: np.ndarray
    s_t21: np.ndarray
    j12: np.ndarray
    j21: np.ndarray


def _medium_atomic(comp: Component, mu: np.ndarray) -> _Atomic:
    """A medium: single forward scattering only, no reflection."""
    batch = mu.shape
    zeros_s = np.zeros(batch)
    T = _medium_transmittance(comp, mu)
    zeros_e = np.zeros(T.shape)
    s_t = np.broadcast_to(hg_variance(comp.g), batch)
    return _Atomic(zeros_e, zeros_e, T, T, zeros_s, zeros_s, s_t, s_t, np.ones(batch),
                   np.ones(batch))


def _surface_atomic(comp: Component, mu: np.ndarray, s_t0i: np.ndarray
                    ) -> tuple[_Atomic, np.ndarray, np.ndarray, np.ndarray]:
    """A dielectric interface or the conductor, for a lobe arriving with variance ``s_t0i``.
    Also returns the "temp roughness" of the FGD lookup, whether light is transmitted (no
    downward TIR) and the refracted cosine (the incident one where nothing is transmitted)."""
    batch = mu.shape
    is_conductor = comp.kind == "conductor"
    n12 = float(np.mean(comp.eta))
    if is_conductor:
        mu_t = np.zeros(batch)
        transmits = np.zeros(batch, dtype=bool)
    else:
        sin2_t = (1.0 - mu * mu) / (n12 * n12)
        transmits = sin2_t < 1.0
        mu_t = np.sqrt(np.maximum(1.0 - sin2_t, 0.0))
    # Interface variances; transmission uses normal-incidence cosines (reference code).
    s_r = np.broadcast_to(roughness_to_variance(comp.alpha), batch)
    if is_conductor:
        s_t12 = s_t21 = np.zeros(batch)
        j12 = j21 = np.ones(batch)
    else:
        scale_down = 0.5 * abs(n12 - 1.0) / n12
        scale_up = 0.5 * abs(1.0 / n12 - 1.0) * n12
        s_t12 = np.where(transmits, roughness_to_variance(comp.alpha * scale_down), 0.0)
        s_t21 = np.where(transmits, roughness_to_variance(comp.alpha * scale_up), 0.0)
        j12 = np.where(transmits, positive_ratio(n12 * mu_t, mu), 1.0)
        j21 = np.where(transmits, positive_ratio(mu, n12 * mu_t), 1.0)
    # "Temp roughness": the FGD lookup includes the incoming lobe's spread.
    alpha_tmp = variance_to_roughness(s_t0i + s_r)
    R12 = _fgd(mu, alpha_tmp, comp.eta, comp.kappa)
    # Without transmission (conductor, downward TIR) R21 = T12 = T21 = 0 (reference code).
    R21 = np.where(transmits[..., None], R12, 0.0)
    T12 = np.where(transmits[..., None], 1.0 - R12, 0.0)
    atomic = _Atomic(R12, R21, T12, T12, s_r, s_r, s_t12, s_t21, j12, j21)
    # Below a total reflection nothing is transmitted (T0i becomes 0), so the cosine carried on
    # only feeds zero-energy lobes; keep it in (0, 1].
    return atomic, alpha_tmp, transmits, np.where(transmits, mu_t, mu)


def _with_tir(st: _State, mu: np.ndarray, alpha_tmp: np.ndarray, eta: float) -> _State:
    """TIR (decoupling approximation), energy only, at the interface above the component: the
    trapped part of the stack's transmission from below becomes reflection."""
    escape = _tir_escape(mu, alpha_tmp, eta)[..., None]
    return st._replace(Ri0=np.clip(st.Ri0 + (1.0 - escape) * st.Ti0, 0.0, 1.0),
                       Ti0=st.Ti0 * escape)


def _add(st: _State, c: _Atomic) -> tuple[_State, np.ndarray, np.ndarray]:
    """The adding equations (per channel; a denominator <= 0 means trapped paths: those terms
    are 0). Returns the new state, the emitted lobe's energy (unclamped) and variance."""
    denom = 1.0 - st.Ri0 * c.R12
    m_R = positive_ratio(st.T0i * c.R12 * st.Ti0, denom)
    m_Ri = positive_ratio(c.T21 * st.Ri0 * c.T12, denom)
    m_Rr = positive_ratio(st.Ri0 * c.R12, denom)
    e_Ri0 = c.R21 + m_Ri
    # Scalar forms of the spectral quantities (channel averages).
    e_ri0 = e_Ri0.mean(axis=-1)
    m_ri = m_Ri.mean(axis=-1)
    m_rr = m_Rr.mean(axis=-1)
    r21 = c.R21.mean(axis=-1)
    s_t0i, s_ri0, s_ti0 = st.s_t0i, st.s_ri0, st.s_ti0
    # Variance of the emitted lobe and the updated cumulative variances.
    v = s_ti0 + st.j0i * (s_t0i + c.s_r12 + m_rr * (c.s_r12 + s_ri0))
    new = _State(
        R0i=st.R0i + m_R,
        T0i=positive_ratio(st.T0i * c.T12, denom),
        Ri0=e_Ri0,
        Ti0=positive_ratio(c.T21 * st.Ti0, denom),
        s_t0i=c.j12 * s_t0i + c.s_t12 + c.j12 * (c.s_r12 + s_ri0) * m_rr,
        s_ri0=positive_ratio(
            r21 * c.s_r21
            + m_ri * (c.s_t12 + c.j12 * (c.s_t21 + s_ri0 + m_rr * (c.s_r12 + s_ri0))), e_ri0),
        s_ti0=st.ji0 * c.s_t21 + s_ti0 + st.ji0 * (c.s_r12 + s_ri0) * m_rr,
        j0i=st.j0i * c.j12,
        ji0=st.ji0 * c.j21,
    )
    return new, m_R, v


def stack_to_lobes(stack: Stack, cos_theta_i: np.ndarray | float) -> Lobes:
    """The Belcour 2018 lobe mixture of ``stack`` for a batch of incident cosines.

    Parameters
    ----------
    stack : Stack
        Dielectric interfaces and media (any order) over a conductor base.
    cos_theta_i : (...) array_like
        Incident cosines in (0, 1].

    Returns
    -------
    Lobes
        One lobe per dielectric interface plus one for the conductor, in stack order; energy
        (..., L, C) >= 0, alpha (..., L) in [ALPHA_MIN, 1], all mirror lobes (``retro``
        False), flux "primary" (Belcour has no flux families), ``normalized=False``,
        ``top=None``. Index-matched interfaces (``Component.is_null``) emit a zero-energy lobe
        and are otherwise skipped, like zero-thickness media.

    Raises
    ------
    ValueError
        For a diffuse base (Belcour 2018 has none).

    Notes
    -----
    State after the components processed so far (``docs/belcour.md`` § What is implemented):
    spectral energies R0i, T0i (seen from the top), Ri0, Ti0 (seen from below), scalar
    variances s_t0i, s_ri0, s_ti0 and Jacobian products j0i, ji0. Each component is added with
    the adding equations; the emitted lobe has energy T0i R12 Ti0 / (1 - Ri0 R12) and variance
    s_ti0 + j0i (s_t0i + s_r12 + m_rr (s_r12 + s_ri0)).
    """
    mu0 = np.asarray(cos_theta_i, dtype=float)
    stack = bounded_stack(stack)  # extreme coefficients as their finite equivalents
    comps = supported_components(stack, "belcour")
    batch, n_ch = mu0.shape, stack.n_channels
    ones_e, zeros_e, zeros_s = np.ones(batch + (n_ch,)), np.zeros(batch + (n_ch,)), np.zeros(batch)
    # Nothing processed yet: a transparent, non-reflecting stack.
    st = _State(zeros_e, ones_e, zeros_e, ones_e, zeros_s, zeros_s, zeros_s, np.ones(batch),
                np.ones(batch))
    mu = mu0  # cosine of the mean direction in the current medium
    # n_above of the previous (non-null) component, for the TIR ratio n_{i-1}/n_i; None at the top.
    n_above_prev: float | None = None
    energies: list[np.ndarray] = []
    alphas: list[np.ndarray] = []
    lobe_components: list[int] = []
    for ci, comp in enumerate(comps):
        if comp.is_null:
            if comp.kind == "interface":
                energies.append(zeros_e)
                alphas.append(np.full(batch, ALPHA_MIN))
                lobe_components.append(ci)
            continue
        if comp.kind == "medium":
            atomic, mu_next = _medium_atomic(comp, mu), mu
        else:
            atomic, alpha_tmp, _, mu_next = _surface_atomic(comp, mu, st.s_t0i)
            # eta = n_{i-1}/n_i as indexed by the reference code, so a medium right above
            # (ratio 1) switches it off (docs/belcour.md, ambiguity 3).
            if n_above_prev is not None:
                st = _with_tir(st, mu, alpha_tmp, n_above_prev / comp.n_above)
        st, m_R, v = _add(st, atomic)
        if comp.kind != "medium":
            energies.append(np.maximum(m_R, 0.0))
            alphas.append(np.clip(variance_to_roughness(v), ALPHA_MIN, 1.0))
            lobe_components.append(ci)
        mu = mu_next
        n_above_prev = comp.n_above
        if comp.kind == "conductor":
            break  # the conductor ends the stack
    n_lobes = len(energies)
    return Lobes(
        cos_theta_i=mu0,
        energy=np.stack(energies, axis=-2),
        alpha=np.stack(alphas, axis=-1),
        retro=np.zeros(n_lobes, dtype=bool),
        flux=tuple("primary" for _ in range(n_lobes)),
        component=np.asarray(lobe_components, dtype=int),
        normalized=False,
        top=None,
    )


def _fgd(mu: np.ndarray, alpha: np.ndarray, eta: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """FGD per channel: mu, alpha (...) and eta, kappa (C,) -> (..., C)."""
    shape = mu.shape + eta.shape
    out = tables.fgd(
        np.broadcast_to(mu[..., None], shape),
        np.broadcast_to(np.maximum(alpha, 0.0)[..., None], shape),
        np.broadcast_to(eta, shape),
        np.broadcast_to(kappa, shape),
    )
    return np.clip(np.asarray(out, dtype=float), 0.0, 1.0)


def _medium_transmittance(comp: Component, mu: np.ndarray) -> np.ndarray:
    """Single-forward-scatter transmittance (1 + sigma_s d / mu) exp(-sigma_t d / mu), (..., C).

    Ballistic light plus the light scattered exactly once, all of which is assumed to keep going
    forward; back-scattered and multiply scattered light is lost (Belcour's volume operator).
    """
    path = comp.thickness / mu[..., None]  # d / mu, (..., 1)
    sigma_t = comp.sigma_s + comp.sigma_a
    return (1.0 + comp.sigma_s * path) * np.exp(-sigma_t * path)
