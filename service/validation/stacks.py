"""The stacks of the validation harness and the classes it groups them in.

* :func:`suite_files` / :func:`load_suite`: the validation suite, ``examples/validation/*.json``;
* :func:`random_stack`: one stack of the accuracy study's random distribution;
* :func:`fig1_stack`: the stack of Fig. 1 of Randrianandrasana et al. 2021;
* :func:`stack_class` (the report's ten classes, from optical properties) and
  :func:`structure_class` (the study's five, from the layer counts alone);
* :func:`is_rough`: no delta (mirror) event anywhere, so the Monte Carlo BRDF is the whole
  response;
* :func:`in_plane_directions`: the in-plane slices both the report and the study compare.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

import tm_core
from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.presets import PRESETS

__all__ = [
    "ABSORBING_SSA",
    "MIRROR_F0",
    "SMOOTH_ALPHA",
    "fig1_stack",
    "in_plane_directions",
    "is_rough",
    "load_suite",
    "random_stack",
    "stack_class",
    "structure_class",
    "suite_files",
]

#: Minimum single-scattering albedo (any channel) of a medium that counts as non-absorbing.
ABSORBING_SSA = 0.9
#: Normal-incidence conductor reflectance (every channel) from which a base counts as a mirror.
MIRROR_F0 = 0.99


def suite_files() -> list[Path]:
    """The stacks of ``examples/validation`` (next to the package, or under the cwd), sorted."""
    for root in (Path(__file__).resolve().parents[2], Path.cwd()):
        files = sorted((root / "examples" / "validation").glob("*.json"))
        if files:
            return files
    return []


def load_suite() -> list[tuple[str, tm_core.Stack]]:
    """(file stem, stack) of every file of :func:`suite_files`, in that order."""
    from service.schema import parse_spec

    return [(p.stem, parse_spec(p.read_bytes()).to_core()) for p in suite_files()]


def random_stack(rng: np.random.Generator, i: int) -> tm_core.Stack:
    """One random stack of the accuracy study's distribution, named ``random<i>_<preset>``.

    * 1-4 layers in total (0, 1, 2, 3 above the base with probabilities 0.1, 0.3, 0.3, 0.3),
      the last a conductor preset (uniform over ``tm_core.presets``), smooth
      (alpha = 0) with probability 1/2, else alpha ~ U(0.05, 0.5).
    * Each layer above the base is a coat (probability 1/2) or a medium.
      Coat: ior ~ U(1.2, 2.0); alpha = 0 with probability 1/4, else U(0.02, 0.5).
      Medium: thickness 1, optical depth sigma_t ~ log-uniform(0.05, 20), g ~ U(-0.7, 0.95);
      half the media are non-absorbing (sigma_a = 0); of the others one in five is a pure
      absorber (sigma_s = 0, sigma_a = sigma_t U(0.3, 1.0) per channel) and the rest have a
      per-channel single-scattering albedo ~ U(0.2, 0.98).

    The draws are consumed in a fixed order, so a seeded ``rng`` gives the same stacks.
    """
    n_above = int(rng.choice(4, p=[0.1, 0.3, 0.3, 0.3]))
    layers: list[tm_core.Dielectric | tm_core.Medium | tm_core.Conductor] = []
    for _ in range(n_above):
        if rng.random() < 0.5:
            alpha = 0.0 if rng.random() < 0.25 else float(rng.uniform(0.02, 0.5))
            layers.append(
                tm_core.Dielectric(round(float(rng.uniform(1.2, 2.0)), 3), round(alpha, 3))
            )
            continue
        st = float(math.exp(rng.uniform(math.log(0.05), math.log(20.0))))
        g = round(float(rng.uniform(-0.7, 0.95)), 3)
        ss: tuple[float, ...]
        sa: tuple[float, ...]
        if rng.random() < 0.5:
            ss, sa = (st,) * 3, (0.0,) * 3
        elif rng.random() < 0.2:
            ss, sa = (0.0,) * 3, tuple(st * float(x) for x in rng.uniform(0.3, 1.0, 3))
        else:
            w = rng.uniform(0.2, 0.98, 3)
            ss = tuple(round(st * float(x), 5) for x in w)
            sa = tuple(round(st * (1.0 - float(x)), 5) for x in w)
        layers.append(tm_core.Medium(1.0, ss, sa, g))
    name = sorted(PRESETS)[int(rng.integers(0, len(PRESETS)))]
    n, k = PRESETS[name]
    alpha = 0.0 if rng.random() < 0.5 else round(float(rng.uniform(0.05, 0.5)), 3)
    layers.append(tm_core.Conductor(n, k, alpha))
    return tm_core.Stack(tuple(layers), name=f"random{i:02d}_{name}")


def fig1_stack(g: float, sigma_s: float = 0.755) -> tm_core.Stack:
    """Fig. 1 of the paper: air over a unit-depth non-absorbing HG medium over smooth gold."""
    n, k = PRESETS["gold"]
    return tm_core.Stack(
        layers=(
            tm_core.Medium(thickness=1.0, sigma_s=sigma_s, sigma_a=0.0, g=g),
            tm_core.Conductor(ior=n, k=k, alpha=0.0),
        ),
        ambient_ior=1.0,
        name=f"fig1_g{g:g}",
    )


def in_plane_directions(deg: np.ndarray, theta_i_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo), each (N, 3), of an in-plane slice at signed outgoing angles ``deg``.

    wi = (sin theta_i, 0, cos theta_i) and wo = (-sin t, 0, cos t): t > 0 is the mirror side
    (phi = 180 deg from wi), t < 0 the retro-reflection side.
    """
    ti = math.radians(theta_i_deg)
    t = np.radians(deg)
    wo = np.stack([-np.sin(t), np.zeros_like(t), np.cos(t)], axis=-1)
    wi = np.broadcast_to(np.array([math.sin(ti), 0.0, math.cos(ti)]), wo.shape).copy()
    return wi, wo


def _interfaces(stack: tm_core.Stack) -> list[Any]:
    return [ly for ly in stack.layers if isinstance(ly, (tm_core.Dielectric, tm_core.Conductor))]


def is_rough(stack: tm_core.Stack) -> bool:
    """True if every interface (coats and conductor base) is rough for ``tm_core.mc``.

    Rough means GGX alpha >= ``SMOOTH_ALPHA``, the threshold below which the Monte Carlo walk
    treats an interface as a mirror. Such a stack has no delta component, so the Monte Carlo
    BRDF (which omits delta events) is its whole response and a lobe-shape comparison is
    meaningful.
    """
    return all(ly.alpha >= SMOOTH_ALPHA for ly in _interfaces(stack))


def _absorbing(medium: Any) -> bool:
    ss = np.atleast_1d(np.asarray(medium.sigma_s, dtype=float))
    sa = np.atleast_1d(np.asarray(medium.sigma_a, dtype=float))
    st = ss + sa
    with np.errstate(divide="ignore", invalid="ignore"):
        ssa = np.where(st > 0, ss / np.where(st > 0, st, 1.0), 1.0)
    return bool(np.any(ssa < ABSORBING_SSA))


def _mirror_base(stack: tm_core.Stack) -> bool:
    from tm_core.kernels.fresnel import fresnel_conductor

    base = stack.layers[-1]
    if not isinstance(base, tm_core.Conductor):
        return False
    n_above = stack.ambient_ior
    for ly in stack.layers[:-1]:
        if isinstance(ly, tm_core.Dielectric):
            n_above = ly.ior
    eta = np.atleast_1d(np.asarray(base.ior, dtype=float)) / n_above
    kappa = np.atleast_1d(np.asarray(base.k, dtype=float)) / n_above
    f0 = np.asarray(fresnel_conductor(np.ones_like(eta), eta, kappa), dtype=float)
    return bool(np.all(f0 >= MIRROR_F0))


def stack_class(stack: tm_core.Stack) -> str:
    """The stack class of the report's per-class summary, derived from the layers alone.

    The first rule that applies wins:

    1. no coat (dielectric layer) and no medium: ``"bare conductor"``;
    2. no medium absorbs (single-scattering albedo >= ``ABSORBING_SSA`` in every channel, or no
       medium) and the base reflects at least ``MIRROR_F0`` at normal incidence in every
       channel: ``"lossless furnace"``;
    3. two or more coats: ``"two or more coats"``;
    4. an absorbing medium (single-scattering albedo below ``ABSORBING_SSA`` in some channel)
       over a rough base (alpha >= ``SMOOTH_ALPHA``): ``"absorbing medium, rough base"``;
    5. media without a coat: ``"uncoated media, smooth base"`` or ``"uncoated media, rough base"``;
    6. one coat: ``"smooth coat"`` (alpha < ``SMOOTH_ALPHA``) or ``"rough coat"``, followed by
       ``" over media"`` if there are media below it.
    """
    coats = [ly for ly in stack.layers if isinstance(ly, tm_core.Dielectric)]
    media = [ly for ly in stack.layers if isinstance(ly, tm_core.Medium)]
    base = stack.layers[-1]
    rough_base = getattr(base, "alpha", 0.0) >= SMOOTH_ALPHA
    absorbing = any(_absorbing(m) for m in media)
    if not coats and not media:
        return "bare conductor"
    if not absorbing and _mirror_base(stack):
        return "lossless furnace"
    if len(coats) >= 2:
        return "two or more coats"
    if absorbing and rough_base:
        return "absorbing medium, rough base"
    if not coats:
        return "uncoated media, " + ("rough base" if rough_base else "smooth base")
    coat = "smooth coat" if coats[0].alpha < SMOOTH_ALPHA else "rough coat"
    return coat + (" over media" if media else "")


def structure_class(stack: tm_core.Stack) -> str:
    """The accuracy study's class, from the layer counts alone (media of zero thickness omitted).

    ``"two+ coats"``, ``"coated media"`` (one coat and a medium), ``"coat only"``,
    ``"media (no coat)"`` or ``"bare"``.
    """
    n_coat = sum(isinstance(x, tm_core.Dielectric) for x in stack.layers)
    n_med = sum(isinstance(x, tm_core.Medium) and x.thickness > 0 for x in stack.layers)
    if n_coat >= 2:
        return "two+ coats"
    if n_coat == 1:
        return "coated media" if n_med else "coat only"
    return "media (no coat)" if n_med else "bare"
