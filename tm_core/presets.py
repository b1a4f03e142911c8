"""Conductor presets: RGB-band complex refractive indices of common metals (pure data).

Each preset gives the absolute (vacuum-referenced) complex index ``n + i k`` in three bands,
sampled from published optical constants at three representative wavelengths:

* R = 630 nm, G = 532 nm, B = 465 nm,

by linear interpolation in wavelength between the tabulated points of the dataset named in
``PRESET_SOURCES`` (all as published in the refractiveindex.info database, CC0, ``main/<El>/nk/``).
A stack names one as ``{"type": "conductor", "material": "gold", "alpha": 0.05}``.

Normal-incidence reflectance in air, F0 = ((n - 1)^2 + k^2) / ((n + 1)^2 + k^2), per band
(a test recomputes this table from the constants below):

=========  ======================  ======================  =====================
preset     n (R, G, B)             k (R, G, B)             F0 (R, G, B)
=========  ======================  ======================  =====================
gold       0.188, 0.544, 1.332     3.403, 2.231, 1.869     0.942, 0.704, 0.403
silver     0.057, 0.054, 0.047     4.254, 3.429, 2.803     0.988, 0.983, 0.979
copper     0.275, 1.116, 1.247     3.373, 2.596, 2.456     0.915, 0.602, 0.550
aluminium  1.430, 0.939, 0.686     7.508, 6.420, 5.635     0.908, 0.916, 0.921
chromium   3.145, 3.034, 2.456     3.312, 3.330, 3.210     0.553, 0.556, 0.558
titanium   2.698, 2.479, 2.305     3.757, 3.351, 3.082     0.612, 0.575, 0.549
=========  ======================  ======================  =====================

Three bands are a crude stand-in for a spectrum: gold's and copper's green and blue bands sit on
the steep interband edge, so their F0 depends visibly on the chosen wavelengths (gold at 550 nm
would give F0 = 0.79 in green). Evaporated films differ from these bulk-like values by a few
percent; oxides and tarnish are not modelled.
"""

from __future__ import annotations

__all__ = ["PRESETS", "PRESET_SOURCES", "PRESET_WAVELENGTHS_NM", "preset"]

#: Wavelengths (nm) of the R, G, B bands.
PRESET_WAVELENGTHS_NM: tuple[float, float, float] = (630.0, 532.0, 465.0)

#: name -> (n, k), each an RGB triple of absolute (vacuum-referenced) values.
PRESETS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "gold": ((0.188, 0.544, 1.332), (3.403, 2.231, 1.869)),
    "silver": ((0.057, 0.054, 0.047), (4.254, 3.429, 2.803)),
    "copper": ((0.275, 1.116, 1.247), (3.373, 2.596, 2.456)),
    "aluminium": ((1.430, 0.939, 0.686), (7.508, 6.420, 5.635)),
    "chromium": ((3.145, 3.034, 2.456), (3.312, 3.330, 3.210)),
    "titanium": ((2.698, 2.479, 2.305), (3.757, 3.351, 3.082)),
}

#: name -> the published dataset the constants were sampled from.
PRESET_SOURCES: dict[str, str] = {
    "gold": "P. B. Johnson and R. W. Christy, Optical constants of the noble metals, "
    "Phys. Rev. B 6, 4370-4379 (1972) (refractiveindex.info main/Au/nk/Johnson)",
    "silver": "P. B. Johnson and R. W. Christy, Optical constants of the noble metals, "
    "Phys. Rev. B 6, 4370-4379 (1972) (refractiveindex.info main/Ag/nk/Johnson)",
    "copper": "P. B. Johnson and R. W. Christy, Optical constants of the noble metals, "
    "Phys. Rev. B 6, 4370-4379 (1972) (refractiveindex.info main/Cu/nk/Johnson)",
    "aluminium": "A. D. Rakic, Algorithm for the determination of intrinsic optical constants "
    "of metal films: application to aluminum, Appl. Opt. 34, 4755-4767 (1995) "
    "(refractiveindex.info main/Al/nk/Rakic)",
    "chromium": "P. B. Johnson and R. W. Christy, Optical constants of transition metals: Ti, V, "
    "Cr, Mn, Fe, Co, Ni, and Pd, Phys. Rev. B 9, 5056-5070 (1974) "
    "(refractiveindex.info main/Cr/nk/Johnson)",
    "titanium": "P. B. Johnson and R. W. Christy, Optical constants of transition metals: Ti, V, "
    "Cr, Mn, Fe, Co, Ni, and Pd, Phys. Rev. B 9, 5056-5070 (1974) "
    "(refractiveindex.info main/Ti/nk/Johnson)",
}


def preset(name: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The ``(n, k)`` RGB triples of a named preset.

    Raises
    ------
    ValueError
        If ``name`` is not a known preset; the message lists the known ones.
    """
    try:
        return PRESETS[name]
    except KeyError:
        known = ", ".join(sorted(PRESETS))
        raise ValueError(f"material: unknown conductor preset {name!r}; known: {known}") from None
