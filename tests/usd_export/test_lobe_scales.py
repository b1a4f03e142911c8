"""Energy curves of N.V on the lobes under the sum's view scale (``pipeline._lobe_scales``):
which lobes get one, that each brings its lobe's albedo to its model group's, what that does to
the BRDF, and that a fit into the written tree gives the same network."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import tm_core
from service.schema import parse_stack
from tm_core import bsdf
from usd_export import fit_stack, network
from usd_export.network import VIEW_SCALE, Add, Layer, Scale
from usd_export.pipeline import LOBE_KNOTS

ROOT = Path(__file__).resolve().parents[2]


def _stack(name: str) -> tm_core.Stack:
    path = ROOT / "examples" / "validation" / f"{name}.json"
    if not path.exists():
        path = ROOT / "examples" / f"{name}.json"
    return parse_stack(path.read_bytes())


def _base_parts(net: network.Network) -> tuple[network.Node, ...]:
    root = net.root
    base = root.base if isinstance(root, Layer) else root
    assert isinstance(base, Scale)  # the sum's colour curve
    inner = base.child
    return inner.parts if isinstance(inner, Add) else (inner,)


def _without_lobe_scales(topology: tuple[object, ...]) -> tuple[object, ...]:
    """``topology`` with the base leaves' energy curves taken out (the sum's scale kept)."""
    def strip(t: object) -> object:
        return t[3] if isinstance(t, tuple) and t[:1] == (VIEW_SCALE,) else t

    def base(t: tuple) -> tuple:  # (VIEW_SCALE, n, above_one, ('add', ...) or leaf)
        inner = t[3]
        if isinstance(inner, tuple) and inner[:1] == ("add",):
            inner = ("add",) + tuple(strip(p) for p in inner[1:])
        else:
            inner = strip(inner)
        return t[:3] + (inner,)

    if topology[0] == "layer":
        return ("layer", topology[1], base(topology[2]))  # type: ignore[arg-type]
    return base(topology)


def _group_albedo(stack: tm_core.Stack, theta_deg: np.ndarray, members: tuple[int, ...]
                  ) -> np.ndarray:
    lobes = tm_core.lobes(stack, np.cos(np.radians(theta_deg)), model="tmx")
    keep = np.zeros(lobes.energy.shape[-2], dtype=bool)
    keep[list(members)] = True
    one = dataclasses.replace(lobes, energy=np.where(keep[:, None], lobes.energy, 0.0))
    return np.asarray(bsdf.albedo(one), dtype=float)


def _lobe_errors(stack: tm_core.Stack, f) -> np.ndarray:
    """|each leaf's albedo (before the sum's colour curve) - its model group's|, the channels'
    mean, (K, M)."""
    sum_scale = f.network.root.view.at(np.cos(np.radians(f.theta_deg)))
    out = []
    for k, members in enumerate(f.groups):
        got = f.lobe_albedo[k] / sum_scale[:, :f.lobe_albedo.shape[-1]]
        out.append(np.abs(got.mean(-1) - _group_albedo(stack, f.theta_deg, members).mean(-1)))
    return np.array(out)


def test_each_scaled_lobe_follows_its_model_group():
    """thin_medium_aluminium (a thin g = 0.5 medium over rough aluminium): its lobes of
    back-scattered light rise from 0.04 to 0.25 of the albedo between 0 and 80 deg, which no
    Schlick curve of exponent >= 1 follows (without the curves that lobe got 0.21 at every
    angle). With its curve each lobe's albedo (the channels' mean, before the sum's colour
    curve, which stays within 0.99-1.16) follows its model group's; the sum's curve takes care
    of what the five knots leave."""
    stack = _stack("thin_medium_aluminium")
    f = fit_stack(stack)
    parts = _base_parts(f.network)
    assert sum(isinstance(p, Scale) for p in parts) >= 2
    for p in parts:
        if isinstance(p, Scale):
            assert p.view.knots == LOBE_KNOTS and p.view.above_one
            assert np.ptp(np.asarray(p.view.c0)) == 0.0  # grey
    err = _lobe_errors(stack, f)
    # measured: at most 0.0022 up to 60 deg, 0.023 up to 85 deg (the alpha 0.2 lobe of 0.7
    # albedo, between the curve's knots 75 and 84)
    # (beyond 85 deg, where the sum's curve holds the total, the split drifts: 0.14 at 89 deg)
    near, far = f.theta_deg <= 60, f.theta_deg <= 85
    assert err[:, near].max() <= 0.003
    assert err[:, far].max() <= 0.025
    plain = fit_stack(stack, topology=_without_lobe_scales(f.topology), groups=f.groups)
    assert _lobe_errors(stack, plain)[:, far].max() >= 10 * err[:, far].max()  # 0.38


@pytest.mark.parametrize("name, at_most, factor", [
    ("thin_medium_aluminium", 0.03, 4.0),        # measured 0.021, without the curves 0.130
    ("lossless_rough_coat_mirror", 0.03, 2.5),   # 0.020 and 0.075
    ("fig1_g090", 0.05, 2.5),                    # 0.036 and 0.140
])
def test_the_curves_bring_the_brdf_to_the_model(name, at_most, factor):
    """BRDF rel. L1 against the model (the fit report's); the same stack fitted into the tree
    without the lobes' curves, for comparison."""
    stack = _stack(name)
    f = fit_stack(stack)
    plain = fit_stack(stack, topology=_without_lobe_scales(f.topology), groups=f.groups)
    assert not any(isinstance(p, Scale) for p in _base_parts(plain.network))
    assert f.errors.brdf_rel_l1 <= at_most
    assert plain.errors.brdf_rel_l1 >= factor * f.errors.brdf_rel_l1
    # the albedo stays the model's either way (the sum's scale)
    assert f.errors.albedo_max <= 0.005 and plain.errors.albedo_max <= 0.005


def test_a_fit_into_the_written_tree_gives_the_same_network():
    for name in ("thin_medium_aluminium", "dusty_gold"):
        stack = _stack(name)
        f = fit_stack(stack)
        again = fit_stack(stack, topology=f.topology, groups=f.groups)
        assert again.network == f.network


def test_a_lone_lobe_gets_no_curve():
    """A bare rough conductor is one lobe, and smooth_coat_smooth_gold one lobe under its coat:
    the sum's curve is that lobe's own."""
    for name in ("bare_rough_gold", "smooth_coat_smooth_gold"):
        parts = _base_parts(fit_stack(_stack(name)).network)
        assert len(parts) == 1 and not isinstance(parts[0], Scale), name
