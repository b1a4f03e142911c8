"""MaterialX versions the exporter writes for, and the features that differ between them.

The ``materialx`` option of ``usd_export.convert`` (and of ``fit_stack``) names the oldest
MaterialX release that must read the output:

========  =======================  ==========================================================
value     document ``version``     what may be written
========  =======================  ==========================================================
"1.38"    ``1.38``                 nodes and inputs of MaterialX 1.38.10 that every 1.39.x
                                   declares and renders alike (the default, ``DEFAULT_MATERIALX``)
"1.39"    ``1.39``                 also the inputs new in 1.39.0 (``color82``, thin film on the
                                   BSDFs, Oren-Nayar ``energy_compensation``, sheen ``mode``,
                                   ``open_pbr_surface``)
"1.39.5"  ``1.39``                 also ``retroreflective`` (declared from 1.39.5 only)
========  =======================  ==========================================================

Measured with each release's own data library (tests/usd_export/test_materialx_versions.py):
1.38.10 declares ``generalized_schlick_bsdf`` without ``color82``, ``thinfilm_*`` and
``retroreflective``; 1.39.0-1.39.4 add ``color82`` and the thin-film inputs; 1.39.5 adds
``retroreflective`` (GLSL only: the OSL and MDL implementations ignore it, so a retro lobe renders
as a forward lobe there). Every 1.39 release reads a ``version="1.38"`` document and upgrades it
on load, and gives an absent input its default, which for ``color82`` (1, 1, 1) turns the F82
term off: the 1.38 form renders the same in 1.38 and 1.39.

A MaterialX document's ``version`` holds major.minor only: MaterialX parses ``"1.39.5"`` as
version (0, 0) and even 1.39.5 then refuses the document ("Unsupported document version"), so a
1.39.5 document is written as ``1.39`` and the provenance's
``minMaterialXVersion`` says "1.39.5". A 1.39.0-1.39.4 reader refuses it at validation (an input
its node definition does not declare); 1.38.10 refuses it as a future document version.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "DEFAULT_MATERIALX",
    "FEATURES",
    "MATERIALX_VERSIONS",
    "at_least",
    "check_materialx",
    "document_version",
    "input_feature",
    "oldest_materialx",
    "supports",
]

#: The accepted values of the ``materialx`` option, oldest first.
MATERIALX_VERSIONS: tuple[str, ...] = ("1.38", "1.39", "1.39.5")
#: The portable default: documents that load, validate and generate GLSL, OSL and MDL in
#: MaterialX 1.38.10 and every 1.39.x, and render the same in each.
DEFAULT_MATERIALX = "1.38"

#: feature -> the oldest ``materialx`` value that may write it. Features: inputs or nodes that
#: not every supported release declares (measured from each release's data library).
FEATURES: dict[str, str] = {
    "color82": "1.39",                        # generalized_schlick_bsdf input
    "thinfilm": "1.39",                       # thinfilm_thickness / thinfilm_ior on the BSDFs
    "oren_nayar_energy_compensation": "1.39",  # oren_nayar_diffuse_bsdf input
    "sheen_mode": "1.39",                     # sheen_bsdf input ("conty_kulla" / "zeltner")
    "surface_thin_walled": "1.39",            # surface input
    "open_pbr_surface": "1.39",               # the OpenPBR node (bxdf library)
    "retroreflective": "1.39.5",              # generalized_schlick/dielectric/conductor input
}

#: (node category or "*" for any, input name) -> the feature that input is.
_INPUT_FEATURES: dict[tuple[str, str], str] = {
    ("generalized_schlick_bsdf", "color82"): "color82",
    ("*", "thinfilm_thickness"): "thinfilm",
    ("*", "thinfilm_ior"): "thinfilm",
    ("oren_nayar_diffuse_bsdf", "energy_compensation"): "oren_nayar_energy_compensation",
    ("sheen_bsdf", "mode"): "sheen_mode",
    ("surface", "thin_walled"): "surface_thin_walled",
    ("*", "retroreflective"): "retroreflective",
}

_DOCUMENT_VERSION = {"1.38": "1.38", "1.39": "1.39", "1.39.5": "1.39"}


def _key(version: str) -> tuple[int, ...]:
    return tuple(int(p) for p in version.split("."))


def check_materialx(version: object) -> str:
    """``version`` if it is one of :data:`MATERIALX_VERSIONS`, else ValueError naming the option."""
    if not isinstance(version, str) or version not in MATERIALX_VERSIONS:
        raise ValueError(f"materialx: must be one of {', '.join(MATERIALX_VERSIONS)}, "
                         f"got {version!r}")
    return version


def supports(version: str, feature: str) -> bool:
    """Whether output for MaterialX ``version`` may use ``feature`` (a key of :data:`FEATURES`).

    Raises ValueError for an unknown ``version`` (naming ``materialx``) or ``feature``.
    """
    check_materialx(version)
    if feature not in FEATURES:
        raise ValueError(f"feature: must be one of {', '.join(sorted(FEATURES))}, "
                         f"got {feature!r}")
    return at_least(version, FEATURES[feature])


def document_version(version: str) -> str:
    """The ``<materialx version=...>`` (and USD ``config:mtlx:version``) written for ``version``."""
    return _DOCUMENT_VERSION[check_materialx(version)]


def input_feature(category: str, input_name: str) -> str | None:
    """The feature (a key of :data:`FEATURES`) that writing ``input_name`` on a ``category``
    node is, or None for an input every supported release declares."""
    return (_INPUT_FEATURES.get((category, input_name))
            or _INPUT_FEATURES.get(("*", input_name)))


def oldest_materialx(features: Iterable[str]) -> str:
    """The oldest of :data:`MATERIALX_VERSIONS` that supports every one of ``features``."""
    need = [FEATURES[f] for f in features]
    return max(need, key=_key, default=MATERIALX_VERSIONS[0])


def at_least(a: str, b: str) -> bool:
    """Whether MaterialX version ``a`` is ``b`` or newer (dotted integers)."""
    return _key(a) >= _key(b)
