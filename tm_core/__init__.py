"""tm_core: layered BSDFs as GGX lobe mixtures (transfer-matrix models).

Models (``MODELS``): ``tmx`` (the default, ``DEFAULT_MODEL``: N-flux ordinate energies with a
four-class lobe split, docs/tmx.md), ``tm6`` (the six-flux model of Randrianandrasana et al. 2021,
faithful, docs/tm6.md), ``belcour`` (Belcour 2018, docs/belcour.md); the Monte Carlo reference is
``tm_core.mc``.

Entry points
------------
Stack, Dielectric, Medium, Conductor, Diffuse
    The layered material as frozen dataclasses (``tm_core.stack``).
lobes(stack, cos_theta_i, model=DEFAULT_MODEL)
    The lobe mixture for a batch of incident cosines (``tm_core.lobes.Lobes``). ``model`` is a
    name of ``MODELS`` or a callable ``(stack, cos_theta_i) -> Lobes`` (``tm_core.api.LobeModel``).
albedo(stack, cos_theta_i, model=DEFAULT_MODEL)
    Directional albedo, (..., C).
brdf(stack, wi, wo, model=DEFAULT_MODEL), pdf(...), sample(...)
    The BSDF of the mixture: f (no cosine), the sampling density, and importance sampling.
set_cache_budget(max_bytes), cache_info(), clear_caches()
    The models' caches of direction-independent work (per stack and per parameter set) share
    one budget in bytes, default 256 MiB (``tm_core.cache``); ``cache_info()`` reports the
    budget, the bytes and entries held, hits and misses.

tm_core stands on the standard library, NumPy and SciPy only (``tests/tm_core/test_imports.py``
checks it): no web, schema or USD library; its only I/O reads the packaged tables (and writes
``tm_core.testing.chi2_test``'s optional histogram dump).
"""

from tm_core.api import DEFAULT_MODEL, MODELS, albedo, brdf, lobes, pdf, sample
from tm_core.cache import CacheInfo, cache_info, clear_caches, set_cache_budget
from tm_core.lobes import FLUXES, Lobes, TopLobe
from tm_core.stack import Component, Conductor, Dielectric, Diffuse, Medium, Stack

__all__ = [
    "DEFAULT_MODEL",
    "FLUXES",
    "MODELS",
    "CacheInfo",
    "Component",
    "Conductor",
    "Dielectric",
    "Diffuse",
    "Lobes",
    "Medium",
    "Stack",
    "TopLobe",
    "albedo",
    "brdf",
    "cache_info",
    "clear_caches",
    "lobes",
    "pdf",
    "sample",
    "set_cache_budget",
]
