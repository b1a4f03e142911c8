"""The class model's tabulated single-scattering curves (``tm_core.models.tmx.curves``) against
their definition (``curves.node_curves``, the N_U = 32 VNDF rule) and against a finer rule."""

from __future__ import annotations

import numpy as np
import pytest

from tm_core.models import ordinates
from tm_core.models.tmx import curves, single

MU = single.mu_grid()


def _random_points(n: int, seed: int, lo: float, hi: float,
                   alpha_min: float = curves.ALPHA_RANGE[0]) -> list[tuple[float, float]]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        a = float(np.exp(rng.uniform(np.log(alpha_min), 0.0)))
        e = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        if abs(e - 1.0) >= curves.ETA_GAP:
            out.append((a, e))
    return out


def test_the_packaged_table_holds_the_definition_at_its_nodes():
    """Regenerate with ``scripts/make_interface_curves.py`` when node_curves changes."""
    alphas, lo, hi = curves.grid_nodes()
    tab = curves._table()
    assert tab is not None
    for i, j in ((0, 0), (7, 20), (20, 5), (32, 32)):
        a = float(alphas[i])
        np.testing.assert_allclose(tab["hi"][i, j], curves.node_curves(a, float(hi[j])),
                                   rtol=0, atol=1e-6)
        e = float(lo[j])
        np.testing.assert_allclose(tab["lo"][i, j], curves.node_curves(a, e, curves.lo_nodes(e)),
                                   rtol=0, atol=1e-6)


def test_above_one_the_table_interpolates_the_definition():
    """eta > 1: R_ss, T_ss within 5e-4 of the rule (largest over 1500 random points 4.5e-4, from
    the alpha interpolation at grazing cosines; linear interpolation was 2.9e-3 off); the return
    statistics from alpha = RETURN_ALPHA_MIN within 0.015 (largest over 1500 points 0.0126, 95 %
    below 7.6e-3; where they are farthest apart the table is nearer a 192-uniform rule than the
    32-uniform definition is, whose escape-cone indicator makes it noisy in alpha and eta)."""
    for a, e in _random_points(30, 1, 1.0, curves.ETA_HI):
        got, want = curves.lookup(a, e), curves.node_curves(a, e)
        assert got is not None
        np.testing.assert_allclose(got[:2], want[:2], rtol=0, atol=5e-4, err_msg=f"{a} {e}")
        if a >= curves.RETURN_ALPHA_MIN:
            np.testing.assert_allclose(got[2:], want[2:], rtol=0, atol=0.015, err_msg=f"{a} {e}")


def test_the_tables_curves_keep_the_definitions_bounds():
    """The cubic overshoots by ~1e-4 where a curve bends sharply (T_ss down to -5.9e-5 before
    the clip): every looked-up curve has R_ss, T_ss >= 0 and R_ss + T_ss <= 1."""
    for a, e in _random_points(200, 4, curves.ETA_LO, curves.ETA_HI):
        got = curves.lookup(a, e)
        if got is None:
            continue
        assert got.min() >= 0.0 and np.all(got[0] + got[1] <= 1.0 + 1e-12), (a, e)


def test_below_one_the_table_is_as_far_from_a_finer_rule_as_the_rule_it_stands_for():
    """eta < 1 (light from the denser side), alpha >= LO_ALPHA_MIN: against a rule of 160
    uniforms per axis, away from the critical cosine (+-0.05) and from grazing (mu > 0.01), the
    table's R_ss, T_ss are within 0.012 and within the N_U = 32 rule's own error + 2e-3 (over 60
    random points: table 9.2e-3, rule 8.8e-3; the rule's error moves erratically with alpha and
    eta, and the table follows it)."""
    worst_tab = worst_rule = 0.0
    for a, e in _random_points(12, 2, curves.ETA_LO, 1.0, curves.LO_ALPHA_MIN):
        got, rule = curves.lookup(a, e), curves.node_curves(a, e)
        assert got is not None
        _, w_r, _, w_t = ordinates.vndf_scatter(MU, a, e, n_u=160)
        truth = np.stack([w_r.sum(1), w_t.sum(1)])
        far = (np.abs(MU - np.sqrt(1.0 - e * e)) > 0.05) & (MU > 0.01)
        worst_tab = max(worst_tab, float(np.abs(got[:2] - truth)[:, far].max()))
        worst_rule = max(worst_rule, float(np.abs(rule[:2] - truth)[:, far].max()))
    assert worst_tab <= 0.012
    assert worst_tab <= worst_rule + 2e-3


def test_below_one_near_the_critical_cosine():
    """eta < 1 within +-0.05 of mu_c, from alpha = LO_ALPHA_MIN (below it the table is not
    used): within 0.01 of the rule (largest over 700 random points 0.0067; 0.021 at alpha < 3e-3,
    which is why the table stops there)."""
    for a, e in _random_points(40, 5, curves.ETA_LO, 1.0):
        got = curves.lookup(a, e)
        if a < curves.LO_ALPHA_MIN:
            assert got is None
            continue
        assert got is not None
        band = np.abs(MU - np.sqrt(1.0 - e * e)) <= 0.05
        want = curves.node_curves(a, e)
        np.testing.assert_allclose(got[:2][:, band], want[:2][:, band], rtol=0, atol=0.01,
                                   err_msg=f"{a} {e}")


def test_return_statistics_below_one_are_computed():
    """The class model reads the return statistics for eta > 1 only; below, the table's are
    unchecked (0 where T_ss vanishes, by the TINY floor) and the definition is used."""
    e, c = single.return_statistics.__wrapped__(0.1, 0.7)
    want = curves.node_curves(0.1, 0.7)
    np.testing.assert_array_equal(e, want[2])
    np.testing.assert_array_equal(c, want[3])


@pytest.mark.parametrize("alpha, eta", [(5e-4, 1.5), (0.1, 3.0), (0.1, 0.3), (0.1, 1.005),
                                        (0.1, 0.995), (0.01, 0.7)])
def test_outside_the_table_the_curves_are_computed(alpha, eta):
    assert curves.lookup(alpha, eta) is None
    if alpha >= curves.ALPHA_RANGE[0]:
        r, t = single._ss_nodes(alpha, eta)
        want = curves.node_curves(alpha, eta)
        np.testing.assert_array_equal(r, want[0])
        np.testing.assert_array_equal(t, want[1])
