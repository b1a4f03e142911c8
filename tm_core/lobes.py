"""The model output: a mixture of GGX reflection lobes for a batch of incident directions.

Every analytic model (``tmx``, ``tm6``, ``belcour``) produces a :class:`Lobes`; the mixture's
``evaluate`` / ``pdf`` / ``sample`` / ``albedo`` live in :mod:`tm_core.bsdf` and are shared by all
of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["FLUXES", "Lobes", "TopLobe"]

Flux = Literal["primary", "forward", "backward"]
FLUXES: tuple[Flux, ...] = ("primary", "forward", "backward")


@dataclass(frozen=True, slots=True)
class TopLobe:
    """The exact single-scattering microfacet BRDF of the top interface (lobe 0).

    When a mixture carries one, lobe 0 is evaluated as F(wi.h; eta, kappa) D G2 / (4 mu_i mu_o)
    with the interface's own ``alpha`` instead of as a fitted GGX lobe, in every channel whose
    lobe-0 energy is not 0 (docs/kernels.md#the-lobe-mixture-bsdf).

    eta, kappa : (C,) relative complex index of the top interface (kappa = 0 for a dielectric)
    alpha : float GGX roughness of the top interface
    """

    eta: np.ndarray
    kappa: np.ndarray
    alpha: float


@dataclass(frozen=True, slots=True)
class Lobes:
    """GGX lobe mixture for a batch of incident directions.

    Shapes: ``...`` is the batch of incident directions, ``L`` the lobes, ``C`` the channels.

    cos_theta_i : (...)        incident cosines the lobes were computed for, in (0, 1]
    energy : (..., L, C)       energy of each lobe (>= 0)
    alpha : (..., L)           GGX roughness of each lobe, in [ALPHA_MIN, 1] = [1e-4, 1]
    retro : (L,) bool          True: the lobe is centred on the retro-reflection direction
                               (incident proxy flip(wi)); False: on the mirror direction
    flux : tuple of L str      "primary", "forward" or "backward": the flux the lobe came from
    component : (L,) int       index (in ``Stack.components()``) of the component that emitted it
    normalized : bool          True: lobes are divided by E_ss(mu_i, alpha), so lobe j integrates
                               (f cos over the hemisphere) to ``energy[..., j, :]`` (TM6). False:
                               plain e D G2 / (4 mu_i mu_o) lobes (Belcour 2018).
    top : TopLobe or None      if set, lobe 0 is replaced by the exact top-interface BRDF
    centre : (L,) float or None  the lobes' centres k in [-1, 1]: lobe j's incident proxy is
                               (k wi_x, k wi_y, sqrt(1 - k^2 (wi_x^2 + wi_y^2))), so k = 1 is the
                               mirror lobe, -1 the retro lobe, 0 a lobe around the normal
                               whatever wi (tmx's fitted lobes). None: +1 or -1 from ``retro``.
                               When set, ``retro[j]`` must equal ``centre[j] < 0``.
    """

    cos_theta_i: np.ndarray
    energy: np.ndarray
    alpha: np.ndarray
    retro: np.ndarray
    flux: tuple[Flux, ...]
    component: np.ndarray
    normalized: bool = True
    top: TopLobe | None = None
    centre: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.energy.ndim < 2:
            raise ValueError(f"energy must have shape (..., L, C), got {self.energy.shape}")
        batch, n_lobes = self.energy.shape[:-2], self.energy.shape[-2]
        if self.alpha.shape != self.energy.shape[:-1]:
            raise ValueError(
                f"alpha shape {self.alpha.shape} must equal energy shape minus the channel axis "
                f"{self.energy.shape[:-1]}"
            )
        if np.shape(self.cos_theta_i) != batch:
            raise ValueError(f"cos_theta_i shape {np.shape(self.cos_theta_i)} must be {batch}")
        for name in ("retro", "component"):
            if np.shape(getattr(self, name)) != (n_lobes,):
                raise ValueError(f"{name} must have shape ({n_lobes},)")
        if len(self.flux) != n_lobes:
            raise ValueError(f"flux must have {n_lobes} entries, got {len(self.flux)}")
        if self.centre is not None:
            k = np.asarray(self.centre, dtype=float)
            if k.shape != (n_lobes,) or not np.all((k >= -1.0) & (k <= 1.0)):
                raise ValueError(f"centre must have shape ({n_lobes},) and values in [-1, 1]")
            if not np.array_equal(np.asarray(self.retro, dtype=bool), k < 0):
                raise ValueError("retro must equal centre < 0")

    @property
    def n_lobes(self) -> int:
        return int(self.energy.shape[-2])

    @property
    def n_channels(self) -> int:
        return int(self.energy.shape[-1])
