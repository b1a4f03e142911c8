"""tmx's options: the microfacet conventions, the switches of its changes against TM6
(:class:`Features`), and the asymmetries in variance units (``docs/tmx.md`` § Asymmetries as
variances)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tm_core.kernels.ggx import ALPHA_MIN
from tm_core.models import belcour, tm6
from tm_core.models.common import TINY

__all__ = [
    "MICROFACET",
    "VARIANCE_MAPS",
    "Features",
    "alpha_of_g",
    "asymmetry_maps",
    "g_of_alpha",
    "hg_g",
    "refract_g",
]

#: Microfacet conventions for rough dielectric transmission: "ss" the single-scattering GGX
#: transmission (the Monte Carlo reference's), "conserving" TM6's t = 1 - FGD.
MICROFACET = ("ss", "conserving")


@dataclass(frozen=True)
class Features:
    """Switches of tmx's individual changes against TM6, for ablation studies
    (``scripts/accuracy_study.py --ablate``); all on in the model (the defaults) except
    ``fit`` (``--enable fit``).

    ss : the default microfacet convention is "ss" (off: "conserving").
    trap : the trapped class T (off: internal reflections stay in their class, as TM6).
    split : the normal-relative HG split :func:`tm_core.models.tmx.normal_backscatter` (off:
        TM6's B(g)).
    beams : the weights of the collimated and the diffuse sub-beams in media (off: the whole
        beam keeps the mean direction's path).
    returned : the substack's returned asymmetry for the TIR of light coming back (off: TM6's
        A_jR).
    delta : delta-Eddington scaling of the HG forward peak (f = g^2 stays in the beam).
    first_return : the specular share of trapped light from the exact single-scattering first
        return of the light a coat transmitted (microfacet "ss" only).
    variance : the asymmetries in one unit system, g = exp(-variance) with Belcour 2018's lobe
        variances (off: TM6's fits G(alpha), alpha(g), h and the physical HG g).
    fit : off by default. On: the lobes of the light that went below the top are fitted to the
        angular solution (:mod:`tm_core.models.tmx.fit`: a basis of GGX lobes centred between
        the mirror direction and the normal and on the retro direction, ``Lobes.centre``),
        instead of the class model's split; the energies (and the albedo) are unchanged.
    """

    ss: bool = True
    trap: bool = True
    split: bool = True
    beams: bool = True
    returned: bool = True
    delta: bool = True
    first_return: bool = True
    variance: bool = True
    fit: bool = False


# --------------------------------------------------------------------------------------------
# Lobe asymmetries in variance units
# --------------------------------------------------------------------------------------------
def g_of_alpha(alpha: np.ndarray) -> np.ndarray:
    """Asymmetry exp(-variance) of a GGX lobe of roughness ``alpha`` (Belcour's variance
    alpha^1.1 / (1 - alpha^1.1)); replaces TM6's fit G(alpha)."""
    a = np.clip(np.asarray(alpha, dtype=float), 0.0, 1.0)
    return np.exp(-belcour.roughness_to_variance(a))


def alpha_of_g(g: np.ndarray) -> np.ndarray:
    """Inverse of :func:`g_of_alpha`, clamped to [ALPHA_MIN, 1]; replaces TM6's alpha(g) (whose
    floor at g = 0.2 sends every broader lobe to alpha = 1)."""
    g = np.clip(np.asarray(g, dtype=float), TINY, 1.0)
    return np.clip(belcour.variance_to_roughness(-np.log(g)), ALPHA_MIN, 1.0)


def refract_g(g: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """Asymmetry after a smooth refraction with ``ratio`` = n_i / n_j: the variance scales by the
    ratio (the Jacobian of Snell's map at the normal), g -> g^ratio; replaces TM6's fit h."""
    return np.clip(np.asarray(g, dtype=float), 0.0, 1.0) ** np.asarray(ratio, dtype=float)


def hg_g(g: float) -> float:
    """exp(-variance) of an HG lobe of asymmetry |g| (Belcour's HG variance), with g's sign."""
    a = abs(float(g))
    return 0.0 if a <= 0.0 else float(np.sign(g) * np.exp(-belcour.hg_variance(a)))


#: The variance-unit maps, in the form :func:`tm_core.models.tm6.component_factors` takes.
VARIANCE_MAPS = tm6.AsymmetryMaps(g_of_alpha=g_of_alpha, alpha_of_g=alpha_of_g, refract=refract_g)


def asymmetry_maps(features: Features) -> tm6.AsymmetryMaps:
    """The maps of the class model: variance units, or TM6's fits with ``variance`` off."""
    return VARIANCE_MAPS if features.variance else tm6.TM6_MAPS
