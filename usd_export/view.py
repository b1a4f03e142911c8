"""The view scales: parts of the exported BSDF times colour curves of the viewing angle.

MaterialX's nodes cannot follow every model's albedo over the viewing angle: its ``layer`` does
not scale the base by the coat's transmission towards the light, its energy compensation adds up
to a few per cent near grazing, and a rough Schlick lobe's albedo cannot fall as fast as a
medium over a metal does (docs/export.md, section 13). What is left is a smooth per-channel
ratio of the model's albedo to the network's, between 0.73 and 1.2 on the examples and the
validation suite. A view scale writes such a ratio as a curve of N.V and multiplies a node of
the tree by it (``multiply``, ND_multiply_bsdfC; ``usd_export.network.Scale``): the coat by a
grey curve, what is under it (or an uncoated sum) by a colour curve
(``usd_export.pipeline._scaled``), the kind of view-dependent factor MaterialX's own energy
compensation already is:

    g(mu) = c0 + c1 mu + sum_k b_k max(x_k - mu, 0),   mu = clamp(N.V, 0, 1),

per channel, with the knots ``x_k`` at the cosines of ``VIEW_KNOTS_DEG``: a piecewise-linear
curve in mu, with breakpoints dense towards grazing where the ratio changes. The same form, grey
and at most 1, is a lobe's roughness curve (``usd_export.network.GSLobe.alpha_view``,
``usd_export.fit.alpha_curve``, docs/export.md section 14). It is written with
stdlib nodes every MaterialX release reads (``normal``, ``viewdirection``, ``dotproduct``,
``clamp``, ``add``, ``max``, ``multiply``, ``subtract``; :func:`usd_export.material.view_nodes`),
and evaluated by :mod:`usd_export.network` as MaterialX's GLSL computes it.

:func:`fit_view_scale` solves the curve's values at its breakpoints (mu = 0, the knots, 1), in
[0, ``G_MAX``], by bounded linear least squares against the model's albedo at the fit angles,
per channel; the hinge coefficients follow from them.

The scale is of the view direction only: the exported albedo seen from each direction follows
the model's (what a camera ray sees under uniform light), the BSDF stays non-negative and is no
more reciprocal than MaterialX's layer already is; with ``room`` the fit keeps the scaled albedo
<= 1 at its angles, where MaterialX's own network exceeds 1 near grazing (between the angles
1.00013 at most, measured on white furnaces). Its
coefficients are one colour per term, so a textured material would need a map per term: the
bake does not use it (``usd_export.bake``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["G_MAX", "VIEW_KNOTS", "VIEW_KNOTS_DEG", "ViewScale", "fit_view_scale"]

#: Viewing angles (degrees) of the curve's knots, from grazing to normal. 78, 70, 60, 55 and 40
#: came with the roughness curves, whose lobes' albedo bends between the others: with the ten
#: others a clear alpha 0.3 coat over a mirror missed its model by 0.0068 at 58 deg, with these
#: 15 by 0.0015; the 18 example and suite stacks' mean worst error went 0.0017 -> 0.0010.
VIEW_KNOTS_DEG = (89.0, 88.0, 87.0, 86.0, 84.0, 82.0, 78.0, 75.0, 70.0, 65.0, 60.0, 55.0, 50.0,
                  40.0, 30.0)
#: Their cosines, ascending.
VIEW_KNOTS = tuple(float(np.cos(np.radians(t))) for t in VIEW_KNOTS_DEG)
#: Largest value of the curve (at every breakpoint): the scale corrects a network, it does not
#: replace one (the largest needed on the examples and the suite is 1.2).
G_MAX = 2.0

Colour = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ViewScale:
    """g(mu) = c0 + c1 mu + sum_k b[k] max(knots[k] - mu, 0) per channel (module docstring).

    knots : cosines, ascending, in (0, 1)
    c0, c1 : colours (RGB)
    b : one colour per knot
    above_one : True: g is applied up to ``G_MAX`` (written as two products, whose ``add``
        has throughput max(2 t - 1, 0) for the child's t: for a node nothing is layered
        under); False: up to 1 (one ``multiply``, throughput t: a layer's top)
    """

    knots: tuple[float, ...]
    c0: Colour
    c1: Colour
    b: tuple[Colour, ...]
    above_one: bool = True

    def __post_init__(self) -> None:
        k = np.asarray(self.knots, dtype=float)
        if k.ndim != 1 or k.size == 0 or np.any(np.diff(k) <= 0) or k[0] <= 0 or k[-1] >= 1:
            raise ValueError(f"ViewScale.knots: must be ascending cosines in (0, 1), got "
                             f"{self.knots!r}")
        if len(self.b) != k.size:
            raise ValueError(f"ViewScale.b: one colour per knot ({k.size}), got {len(self.b)}")
        for name, c in (("c0", self.c0), ("c1", self.c1), *(("b", x) for x in self.b)):
            if len(c) != 3 or not np.all(np.isfinite(c)):
                raise ValueError(f"ViewScale.{name}: must be 3 finite numbers, got {c!r}")

    def at(self, cos_v: np.ndarray | float) -> np.ndarray:
        """g (..., 3) at view cosines ``cos_v`` (...), clamped to [0, 1] first (as written), as
        the written product applies it: clamp(g, 0, 1) + clamp(g - 1, 0, 1) (``above_one``),
        else clamp(g, 0, 1)."""
        mu = np.clip(np.asarray(cos_v, dtype=float), 0.0, 1.0)[..., None]
        hinge = np.maximum(np.asarray(self.knots) - mu, 0.0)              # (..., K)
        g = np.asarray(self.c0) + np.asarray(self.c1) * mu + hinge @ np.asarray(self.b)
        low = np.clip(g, 0.0, 1.0)
        return low + np.clip(g - 1.0, 0.0, 1.0) if self.above_one else low

    def throughput(self, t: np.ndarray) -> np.ndarray:
        """The written product's throughput for the child's ``t`` (``mx_multiply_bsdf_color3``
        keeps t; ``mx_add_bsdf`` of two gives max(t1 + t2 - 1, 0))."""
        return np.maximum(2.0 * t - 1.0, 0.0) if self.above_one else t

    @classmethod
    def from_values(cls, knots: tuple[float, ...], values: np.ndarray, above_one: bool = True
                    ) -> ViewScale:
        """The curve through ``values`` (K + 2, 3) at the breakpoints 0, ``knots``, 1."""
        x = np.concatenate([[0.0], knots, [1.0]])
        v = np.asarray(values, dtype=float)
        if v.shape != (x.size, 3):
            raise ValueError(f"values: need ({x.size}, 3), one colour per breakpoint, got "
                             f"{v.shape}")
        slope = np.diff(v, axis=0) / np.diff(x)[:, None]          # (K + 1, 3), per segment
        c1 = slope[-1]
        c0 = v[-1] - c1
        b = slope[1:] - slope[:-1]                                  # at each knot: right - left

        def col(a: np.ndarray) -> Colour:
            return (float(a[0]), float(a[1]), float(a[2]))

        return cls(tuple(float(k) for k in knots), col(c0), col(c1), tuple(col(r) for r in b),
                   above_one)

    def values(self) -> np.ndarray:
        """The curve at its breakpoints 0, knots, 1: (K + 2, 3)."""
        return self.at(np.concatenate([[0.0], self.knots, [1.0]]))

    def to_dict(self) -> dict[str, object]:
        return {"knots_cos": list(self.knots), "c0": list(self.c0), "c1": list(self.c1),
                "b": [list(x) for x in self.b], "above_one": self.above_one}


def _hat_basis(mu: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(M, K + 2): the piecewise-linear interpolant's weights of each breakpoint ``x`` at ``mu``."""
    eye = np.eye(x.size)
    return np.stack([np.interp(mu, x, e) for e in eye], axis=-1)


#: Weight of the curve's second differences in its fit, relative to the data's scale: it decides
#: the values at breakpoints no data point sees (which the least squares alone leaves free) and
#: moves the others by far less than the fit's error (the 18 example and suite stacks' albedo
#: errors by about 1e-9).
SMOOTH = 1e-3
#: The penalty rounds of ``fit_view_scale``'s ``room``, and the weight of each added angle.
ROOM_ROUNDS = 6
ROOM_WEIGHT = 30.0


def fit_view_scale(cos_v: np.ndarray, exported: np.ndarray, model: np.ndarray,
                   knots: tuple[float, ...] = VIEW_KNOTS, above_one: bool = True,
                   room: np.ndarray | None = None) -> ViewScale:
    """The view scale that brings the network's albedo ``exported`` (M, C) closest to the
    model's ``model`` (M, C) at view cosines ``cos_v`` (M,): per channel, the curve's values at
    the breakpoints in [0, ``G_MAX``] (``above_one``, else [0, 1]) by bounded least squares
    (SciPy ``lsq_linear``), with a small penalty on the curve's second differences
    (``SMOOTH``) so that a breakpoint between data points still gets a value (interpolated
    from its neighbours). One channel (C = 1) gives a grey curve. A channel the network leaves
    black keeps g = 1.

    ``room`` (M, C), optional: the most albedo the scaled part may have at each angle (1 minus
    what the rest of the material reflects there). Where the fit's g exported exceeds it, those
    angles are added again with the room as their target and weight ``ROOM_WEIGHT``, up to
    ``ROOM_ROUNDS`` times (a penalty method; on white furnaces the export then reflects at most
    1.00013 with 15 knots, 1.0004 with the 10 before, between the angles). With ``room`` = 1
    the scaled albedo stays <= 1 at these angles, even where the model sits at 1."""
    from scipy.optimize import lsq_linear

    mu = np.clip(np.asarray(cos_v, dtype=float).reshape(-1), 0.0, 1.0)
    exp = np.asarray(exported, dtype=float).reshape(mu.size, -1)
    mod = np.asarray(model, dtype=float).reshape(mu.size, -1)
    x = np.concatenate([[0.0], knots, [1.0]])
    hat = _hat_basis(mu, x)
    # second divided differences of the values over the breakpoints: (K, K + 2)
    h = np.diff(x)
    d2 = np.zeros((x.size - 2, x.size))
    for j in range(x.size - 2):
        d2[j, j:j + 3] = (1.0 / h[j], -1.0 / h[j] - 1.0 / h[j + 1], 1.0 / h[j + 1])
    values = np.ones((x.size, 3))
    n_ch = exp.shape[1]
    bounds = (0.0, G_MAX if above_one else 1.0)
    for c in range(n_ch):
        a = hat * exp[:, c:c + 1]
        if not np.any(a > 0):
            continue
        scale = SMOOTH * float(np.sqrt(np.mean(np.square(a)))) * float(h.min())
        rows = np.vstack([a, scale * d2])
        rhs = np.concatenate([mod[:, c], np.zeros(d2.shape[0])])
        sol = lsq_linear(rows, rhs, bounds=bounds, method="bvls").x
        if room is not None:
            limit = np.reshape(room, (mu.size, -1))[:, c]
            for _ in range(ROOM_ROUNDS):
                over = a @ sol > limit + 1e-9
                if not over.any():
                    break
                rows = np.vstack([rows, ROOM_WEIGHT * a[over]])
                rhs = np.concatenate([rhs, ROOM_WEIGHT * np.maximum(limit[over], 0.0)])
                sol = lsq_linear(rows, rhs, bounds=bounds, method="bvls").x
        values[:, c] = sol
    if n_ch == 1:
        values[:, 1:] = values[:, :1]
    return ViewScale.from_values(tuple(knots), values, above_one)
