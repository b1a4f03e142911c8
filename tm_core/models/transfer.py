"""TM6's flux algebra (``docs/tm6.md`` § Transfer form and scattering form): the 6x6 transfer
matrices of the components in scaled five-block form, and the scattering (adding) form the
reflectances are computed with.

The TM6 state vector is ``x = (P_dn, P_up, F_dn, F_up, B_dn, B_up)``: primary, forward-family and
backward-family fluxes. A transfer matrix maps the fluxes at the bottom of a component to those
at its top, ``x_top = M x_bottom``, and every TM6 matrix (and every product of them) has the form

    M = [[P, 0, 0],
         [C, X, Y],
         [E, Y, X]]

with 2x2 blocks ``P, C, E, X, Y``. We store the five blocks as tuples of entry arrays (explicit
2x2 algebra on ``(..., C)`` arrays is ~10x faster in NumPy than ``matmul`` on stacks of 2x2
matrices) and exploit structural zeros: an entry ``None`` is an exact zero and is skipped.

Scaled representation
---------------------
Transfer matrices grow like ``exp(sigma_t tau)`` through thick media and like ``1/t`` through
nearly opaque interfaces, and the primary (P) and diffuse (F, B) columns grow at different rates.
To stay finite for any number of layers and any thickness, a :class:`BlockMatrix` stores its two
column groups separately normalised: the true matrix is

    P-columns (blocks P, C, E) = stored * exp(kP),   F/B-columns (blocks X, Y) = stored * exp(kF)

with log-scales ``kP``, ``kF`` per direction and channel. The package builds these matrices only
as diagnostics (``tm6_result(...).factors[k].M``); their products and the reflectance extraction
are the test oracle of tests/tm_core/transfer_oracle.py, and the reflectances are computed in the
scattering form below.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tm_core.models.common import TINY, reciprocal

__all__ = [
    "IDENTITY",
    "TINY",
    "BlockMatrix",
    "Entry",
    "Mat2",
    "Op",
    "Scattering",
    "entry_add",
    "entry_mul",
    "flux_reflectances",
    "interface_matrix",
    "interface_scattering",
    "medium_matrix",
    "medium_scattering",
    "medium_slab",
    "op_add",
    "op_inv_one_minus",
    "op_mul",
    "over_substrate",
    "star",
]

Entry = np.ndarray | None
#: A 2x2 block ``[[a, b], [c, d]]``; ``None`` entries are exact zeros.
Mat2 = tuple[Entry, Entry, Entry, Entry]


def entry_mul(x: Entry, y: Entry) -> Entry:
    """x y; ``None`` (an exact zero) if either is."""
    return None if x is None or y is None else x * y


def entry_add(x: Entry, y: Entry) -> Entry:
    """x + y; ``None`` (an exact zero) if both are."""
    if x is None:
        return y
    if y is None:
        return x
    return x + y


@dataclass(frozen=True, slots=True)
class BlockMatrix:
    """A TM6 transfer matrix in scaled five-block form (see the module docstring).

    P, X : Mat2                 always present
    C, E, Y : Mat2 or None      ``None`` is the zero block (interfaces have C = E = Y = 0)
    kP, kF : (..., C) ndarray   natural-log scales of the P-columns and of the F/B-columns
    """

    P: Mat2
    C: Mat2 | None
    E: Mat2 | None
    X: Mat2
    Y: Mat2 | None
    kP: np.ndarray
    kF: np.ndarray


def interface_matrix(
    r: np.ndarray,
    t: np.ndarray,
    r_up: np.ndarray,
    t_up: np.ndarray,
    rs: np.ndarray,
    ts: np.ndarray,
    rs_up: np.ndarray,
    ts_up: np.ndarray,
) -> BlockMatrix:
    """TM6 matrix of an interface: blockdiag(A(r, t, r', t'), A_s, A_s) (``docs/tm6.md``
    § Transfer form and scattering form).

    ``A(r, t, r', t') = (1/t) [[1, -r'], [r, t t' - r r']]``; the secondary block ``A_s`` (from the
    ``s`` factors) acts on both the F and the B pair. All arguments broadcast, (..., C) or (..., 1).
    The ``1/t`` factors go into the log-scales, with ``t`` floored at :data:`TINY`.
    """

    def block(r_: np.ndarray, t_: np.ndarray, ru: np.ndarray, tu: np.ndarray) -> Mat2:
        one = np.ones(np.broadcast_shapes(np.shape(r_), np.shape(t_), np.shape(ru), np.shape(tu)))
        return (one, -ru * one, r_ * one, t_ * tu - r_ * ru)

    kP = -np.log(np.maximum(t, TINY))
    kF = -np.log(np.maximum(ts, TINY))
    return BlockMatrix(block(r, t, r_up, t_up), None, None, block(rs, ts, rs_up, ts_up), None,
                       kP, kF)


def medium_slab(
    a: np.ndarray, b: np.ndarray, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two-flux (Kubelka-Munk) slab in overflow-free form (``docs/tm6.md`` § Media).

    With ``gamma = sqrt(a^2 - b^2)``, ``u = exp(-2 gamma tau)``, ``q = (1 - u) / (2 gamma)``
    (-> tau as gamma -> 0) and ``Dn = (1 + u)/2 + a q``:
    ``R = b q / Dn`` and ``T = exp(-gamma tau) / Dn``; these equal the hyperbolic closed forms
    ``b S / (gamma C + a S)`` and ``gamma / (gamma C + a S)`` (S = sinh, C = cosh of gamma tau)
    and reach the sigma_a -> 0 limits ``b tau / (1 + a tau)``, ``1 / (1 + a tau)`` without a 0/0.
    No tau clamp: only exponentials of negative arguments occur.

    Returns
    -------
    gamma, u, q, Dn, gamma_tau : (...) ndarrays (broadcast of the inputs)
    """
    gamma = np.sqrt(np.maximum(a * a - b * b, 0.0))
    gt = gamma * tau
    em = np.expm1(-2.0 * gt)  # u - 1, exact for small gamma tau
    u = 1.0 + em
    pos = gamma > 0
    q = np.where(pos, em / (-2.0 * np.where(pos, gamma, 1.0)), tau)  # -> tau as gamma -> 0
    dn = 0.5 * (1.0 + u) + a * q
    return gamma, u, q, dn, gt


def medium_matrix(
    sigma_t: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    tau: np.ndarray,
    slab: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> BlockMatrix:
    """TM6 matrix of a homogeneous slab, ``exp(-K tau)`` of the thin-slab generator K in closed
    form (``docs/tm6.md`` § Transfer form and scattering form).

    Parameters
    ----------
    sigma_t : (..., C)   extinction (decay of the primary), 1/length
    a, b : (..., C)      two-flux coefficients: ``a = sigma_t - sigma_f``, ``b = sigma_b`` for the
                         energy matrix; ``a = sigma_t - g sigma_f``, ``b = -g sigma_b`` for the
                         asymmetry matrix (the primary keeps ``sigma_t``)
    tau : (..., C)       path length d / mu through the slab, length
    slab : tuple, optional   ``medium_slab(a, b, tau)`` if already computed

    Notes
    -----
    With ``1/T_f = a_M``, ``R_b/T_f = b_M`` and ``d_M = (T_f^2 - R_b^2)/T_f`` the matrix is
    ``P = diag(1/T_p, T_p)``, ``C = diag(a_M - 1/T_p, d_M - T_p)``,
    ``E = Y = [[0, -b_M], [b_M, 0]]``, ``X = diag(a_M, d_M)``. F/B-columns are stored times
    ``exp(-gamma tau)``, P-columns times ``exp(-max(sigma_t, gamma) tau)``, so every stored entry
    is bounded.
    """
    _, u, q, dn, gt = medium_slab(a, b, tau) if slab is None else slab
    st = sigma_t * tau
    kP = np.maximum(st, gt)
    kF = gt
    ep = np.exp(gt - kP)  # <= 1
    p11 = np.exp(st - kP)  # <= 1: 1/T_p
    p22 = np.exp(-st - kP)  # T_p
    bq = b * q
    x22 = (u - bq * bq) / dn  # d_M exp(-gamma tau)
    P: Mat2 = (p11, None, None, p22)
    C: Mat2 = (dn * ep - p11, None, None, x22 * ep - p22)
    E: Mat2 = (None, -bq * ep, bq * ep, None)
    X: Mat2 = (dn, None, None, x22)
    Y: Mat2 = (None, -bq, bq, None)
    return BlockMatrix(P, C, E, X, Y, kP, kF)


def _val(e: Entry) -> np.ndarray | float:
    return 0.0 if e is None else e


# ----------------------------------------------------------------------------------------------
# The same algebra in scattering (adding) form: numerically stable cumulative reflectances
# ----------------------------------------------------------------------------------------------
#
# A component (or a partial stack) is also described by its four scattering operators between
# the families (P, F, B): R (reflection from above), T (transmission downward), R' and T' (from
# below). Because primary light is never created from F or B and the F/B pair is symmetric under
# exchange (the shared X, Y blocks of the transfer matrices), every operator is lower triangular
# with an F/B circulant block, and in the basis (P, F + B, F - B) it is five scalars
#
#     O = (a, k+, k-, s+, s-):   P -> P: a,   (F+B) -> (F+B): k+,   (F-B) -> (F-B): k-,
#                                 P -> (F+B): s+,   P -> (F-B): s-.
#
# Products and (I - O)^-1 are then scalar formulas, and the Redheffer star product ("adding")
# composes two stacks with only positive denominators 1 - k (the multiple reflections between
# them). Unlike the transfer matrix it never subtracts exponentially large numbers, so it stays
# accurate for optically thick layers over (nearly) trapping interfaces, where the transfer form
# loses all digits; both give the same reflectances (tests/tm_core/test_transfer.py).

Op = tuple[Entry, Entry, Entry, Entry, Entry]


def op_mul(o1: Op, o2: Op) -> Op:
    """The operator product o1 o2 (o2 acts first)."""
    a1, kp1, km1, sp1, sm1 = o1
    a2, kp2, km2, sp2, sm2 = o2
    kp = entry_mul(kp1, kp2)
    # Interfaces and substrates have k- identical to k+ (the same array): keep it shared.
    km = kp if (km1 is kp1 and km2 is kp2) else entry_mul(km1, km2)
    sp = entry_add(entry_mul(sp1, a2), entry_mul(kp1, sp2))
    sm = (sp if (sm1 is sp1 and km1 is kp1 and sm2 is sp2)
          else entry_add(entry_mul(sm1, a2), entry_mul(km1, sm2)))
    return (entry_mul(a1, a2), kp, km, sp, sm)


def op_add(o1: Op, o2: Op) -> Op:
    a, kp = entry_add(o1[0], o2[0]), entry_add(o1[1], o2[1])
    km = kp if (o1[2] is o1[1] and o2[2] is o2[1]) else entry_add(o1[2], o2[2])
    sp = entry_add(o1[3], o2[3])
    sm = sp if (o1[4] is o1[3] and o2[4] is o2[3]) else entry_add(o1[4], o2[4])
    return (a, kp, km, sp, sm)


def _inv1m(k: Entry) -> np.ndarray | float:
    """1 / (1 - k) (:func:`tm_core.models.common.reciprocal`); 1 for an absent k."""
    return 1.0 if k is None else reciprocal(1.0 - k)


def op_inv_one_minus(o: Op) -> Op:
    """(I - o)^-1 (multiple reflections); requires |a|, |k+-| < 1 (passive components)."""
    a, kp, km, sp, sm = o
    ia, ip = _inv1m(a), _inv1m(kp)
    im = ip if km is kp else _inv1m(km)
    isp = None if sp is None else sp * ia * ip
    ism = isp if (sm is sp and km is kp) else (None if sm is None else sm * ia * im)
    # 1 / (1 - k) is the float 1.0 for an absent k, which Entry (ndarray | None) does not name
    return (ia, ip, im, isp, ism)  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class Scattering:
    """Scattering operators (R, T, R', T') of a component or partial stack (see above).

    Each is an :data:`Op`; entries broadcast, internal layout (2, C, N): axis 0 is (energy,
    g-weighted), the batch last.
    """

    R: Op
    T: Op
    Ru: Op
    Tu: Op


#: The identity operator (the transmission of an empty stack).
#: (Scalar 1.0 entries broadcast like arrays; Entry does not name floats.)
IDENTITY: Op = (1.0, 1.0, 1.0, None, None)  # type: ignore[assignment]


def interface_scattering(
    r: np.ndarray, t: np.ndarray, r_up: np.ndarray, t_up: np.ndarray,
    rs: np.ndarray, ts: np.ndarray, rs_up: np.ndarray, ts_up: np.ndarray,
) -> Scattering:
    """An interface: every family keeps its identity (primary factors on P, secondary on F, B)."""
    return Scattering((r, rs, rs, None, None), (t, ts, ts, None, None),
                      (r_up, rs_up, rs_up, None, None), (t_up, ts_up, ts_up, None, None))


def medium_scattering(t_p: np.ndarray, r_b: np.ndarray, t_f: np.ndarray) -> Scattering:
    """A slab: (P+F) and B form two-flux pairs. Reflection swaps F and B
    (k+ = R_b, k- = -R_b) and sends P into B; transmission keeps F and B and turns P - T_p of the
    primary into F. The same operators from below (the slab is symmetric)."""
    r: Op = (None, r_b, -r_b, r_b, -r_b)
    t: Op = (t_p, t_f, t_f, t_f - t_p, t_f - t_p)
    return Scattering(r, t, r, t)


def _swap_s(o1: Op, o2: Op, o12: Op, inv12: Op) -> Op:
    """(I - o2 o1)^-1 given o12 = o1 o2 and inv12 = (I - o1 o2)^-1: the scalar parts (a, k+-)
    of a product commute (x * y == y * x exactly), so only s+- are recomputed."""
    a1, _, _, sp1, sm1 = o1
    _, kp2, km2, sp2, sm2 = o2
    sp = entry_add(entry_mul(sp2, a1), entry_mul(kp2, sp1))
    sm = (sp if (sm2 is sp2 and km2 is kp2 and sm1 is sp1)
          else entry_add(entry_mul(sm2, a1), entry_mul(km2, sm1)))
    ia, ip, im = inv12[:3]
    isp = None if sp is None else sp * ia * ip
    ism = isp if (sm is sp and o12[2] is o12[1]) else (None if sm is None else sm * ia * im)
    return (ia, ip, im, isp, ism)


def star(top: Scattering, bottom: Scattering) -> Scattering:
    """Redheffer star product: the stack ``top`` over ``bottom``."""
    BR = op_mul(bottom.R, top.Ru)
    G = op_inv_one_minus(BR)  # up-going multiple reflections in the gap
    H = _swap_s(bottom.R, top.Ru, BR, G)  # down-going: op_inv_one_minus(op_mul(top.Ru, bottom.R))
    R = op_add(top.R, op_mul(top.Tu, op_mul(G, op_mul(bottom.R, top.T))))
    T = op_mul(bottom.T, op_mul(H, top.T))
    Ru = op_add(bottom.Ru, op_mul(bottom.T, op_mul(H, op_mul(top.Ru, bottom.Tu))))
    Tu = op_mul(top.Tu, op_mul(G, bottom.Tu))
    return Scattering(R, T, Ru, Tu)


def over_substrate(top: Scattering, rho: np.ndarray) -> Op:
    """Reflection operator of ``top`` over a substrate reflecting every family with ``rho``."""
    base: Op = (rho, rho, rho, None, None)  # k- is k+ (shared), see op_mul
    G = op_inv_one_minus(op_mul(base, top.Ru))
    return op_add(top.R, op_mul(top.Tu, op_mul(G, op_mul(base, top.T))))


def flux_reflectances(R: Op) -> tuple[np.ndarray | float, np.ndarray | float, np.ndarray | float]:
    """(R_P, R_F, R_B) for incident (P, F, B)_dn = (1, 0, 0): the P column of R."""
    a, _, _, sp, sm = R
    sp_, sm_ = _val(sp), _val(sm)
    return _val(a), 0.5 * (sp_ + sm_), 0.5 * (sp_ - sm_)
