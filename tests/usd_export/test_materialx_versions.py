"""The examples' default exports in the MaterialX releases users have (1.38.10 ... 1.39.5).

Each example is exported alone (``usd_export.convert([stack], "mtlx")``, what
``layertm convert examples/NAME.json -o NAME.mtlx`` writes) and handed to MaterialX 1.38.10,
1.39.0, 1.39.4 and 1.39.5, each installed from the registry in its own cached venv
(tests/usd_export/mtlx_versions.py, ``.venv/mtlx-<version>/``): the document must be read,
validate against that release's data library, and give GLSL, OSL and MDL code for its material.

The default export is meant to pass in every one of them. Today's exports fail where
KNOWN_FAILURES says (the messages as measured); those cases are strict xfails, so that the
export that fixes them turns them into unexpected passes (then remove the entry).
Timing: about 6 s CPU with the venvs cached (12 s wall on a loaded 2-core machine); the first
run also makes the four venvs (40-55 MB each, one ``pip install`` each: about 6 s each on a
quiet machine, 100 s for the whole test under load).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.usd_export import mtlx_versions as mv

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = tuple(p.stem for p in sorted((ROOT / "examples").glob("*.json")))

_OLD_DOC = ("1.38.10 reads the 1.39 document as 'Future document version' and does not know "
            "'color82' (Node interface error: Input 'color82' doesn't match declaration; "
            "no nodedef for the lobes, so no GLSL/OSL/MDL)")
_RETRO = ("'retroreflective' exists from 1.39.5 (Node interface error: Input 'retroreflective' "
          "doesn't match declaration; no nodedef for the lobe, so no GLSL/OSL/MDL)")
_RETRO_EXAMPLES = ("dusty_gold", "pigmented_aluminium", "two_coat_chromium")
#: (version, example) -> what that release says of today's default export (measured).
KNOWN_FAILURES: dict[tuple[str, str], str] = {
    **{("1.38.10", n): _OLD_DOC for n in EXAMPLES},
    **{(v, n): _RETRO for v in ("1.39.0", "1.39.4") for n in _RETRO_EXAMPLES},
}


def _cases() -> list[Any]:
    return [pytest.param(v, n, id=f"{v}-{n}",
                         marks=[pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[v, n])]
                         if (v, n) in KNOWN_FAILURES else [])
            for v in mv.VERSIONS for n in EXAMPLES]


@pytest.fixture(scope="module")
def exports() -> dict[str, bytes]:
    """example name -> its default ``.mtlx`` export (one material per document)."""
    import usd_export
    from service.schema import parse_stack

    return {n: usd_export.convert([parse_stack((ROOT / "examples" / f"{n}.json").read_bytes())],
                                  "mtlx").data
            for n in EXAMPLES}


_REPORTS: dict[str, dict[str, mv.Report]] = {}


def _reports(version: str, exports: dict[str, bytes]) -> dict[str, mv.Report]:
    """One probe run per release and test session (skips if the release cannot be installed)."""
    if version not in _REPORTS:
        try:
            mv.venv_python(version)
        except Exception as exc:  # pip or venv failed: no registry, no ensurepip, ...
            err = getattr(exc, "stderr", b"") or b""
            pytest.skip(f"cannot install materialx=={version}: {exc} {err.decode()[-300:]}")
        _REPORTS[version] = mv.check(version, exports)
    return _REPORTS[version]


@pytest.mark.slow
@pytest.mark.parametrize(("version", "name"), _cases())
def test_default_export_loads_validates_and_generates(exports: dict[str, bytes], version: str,
                                                       name: str) -> None:
    report = _reports(version, exports)[name]
    problems = report.failures()
    assert not problems, f"MaterialX {version} on {name}.mtlx:\n" + "\n".join(problems)
    assert list(report.generated) == [name]


# -- usd_export.versions: the option's values and the features (fast, the installed MaterialX) --

def test_supports_follows_the_oldest_release_of_each_feature() -> None:
    from usd_export import versions as vs

    assert vs.DEFAULT_MATERIALX in vs.MATERIALX_VERSIONS
    assert not vs.supports("1.38", "color82") and vs.supports("1.39", "color82")
    assert not vs.supports("1.39", "retroreflective") and vs.supports("1.39.5", "retroreflective")
    assert not any(vs.supports(vs.DEFAULT_MATERIALX, f) for f in vs.FEATURES)
    assert [vs.document_version(v) for v in vs.MATERIALX_VERSIONS] == ["1.38", "1.39", "1.39"]


@pytest.mark.parametrize("bad", ["1.39.4", "1.40", "", None, 1.39])
def test_an_unknown_materialx_value_is_refused_naming_the_option(bad: object) -> None:
    from usd_export import versions as vs

    with pytest.raises(ValueError, match=r"materialx: must be one of 1\.38, 1\.39, 1\.39\.5"):
        vs.check_materialx(bad)
    with pytest.raises(ValueError, match="materialx"):
        vs.supports(bad, "color82")  # type: ignore[arg-type]  # the bad value is the point


def test_unknown_feature_is_refused() -> None:
    from usd_export import versions as vs

    with pytest.raises(ValueError, match="feature: must be one of"):
        vs.supports("1.39", "colour82")


_FEATURE_INPUTS = {  # feature -> (node definition, input) that carries it
    "color82": ("ND_generalized_schlick_bsdf", "color82"),
    "thinfilm": ("ND_dielectric_bsdf", "thinfilm_thickness"),
    "oren_nayar_energy_compensation": ("ND_oren_nayar_diffuse_bsdf", "energy_compensation"),
    "sheen_mode": ("ND_sheen_bsdf", "mode"),
    "surface_thin_walled": ("ND_surface", "thin_walled"),
    "open_pbr_surface": ("ND_open_pbr_surface_surfaceshader", "base_color"),
    "retroreflective": ("ND_generalized_schlick_bsdf", "retroreflective"),
}


def test_every_feature_is_declared_by_the_installed_materialx() -> None:
    """The pinned MaterialX (1.39.5) declares every feature (the older releases: the slow test)."""
    from usd_export import versions as vs
    from usd_export.materialx import data_library

    assert set(_FEATURE_INPUTS) == set(vs.FEATURES)
    lib = data_library()
    for nodedef, inp in _FEATURE_INPUTS.values():
        nd = lib.getNodeDef(nodedef)
        assert nd is not None and nd.getActiveInput(inp) is not None, (nodedef, inp)
