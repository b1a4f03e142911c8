"""The previews' look (service.look): gold reads as gold, measured against the Johnson and Christy
gold; the view transform keeps saturated metals; the colour measure itself.

Colours are measured in CIE 1976 L* u'v' (look.display_luv): the saturation s_uv and hue h_uv of
a colour do not change when it is made darker or brighter, so they measure what a view transform
does to a colour at any brightness. benchmarks/look_gold.py prints the same measures for every
combination of studio, view and gold colour (docs/previews.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service import look, pictures
from service.operations import stacks
from service.schema import StackSpec, load_json
from tm_core import Conductor, Stack
from tm_core.presets import preset

ROOT = Path(__file__).resolve().parents[2]
REF = np.asarray(look.REFERENCE_GOLD_F0)
#: The studio of the previous default (its cyclorama a third as bright): gold read as bronze.
OLD_CYCLORAMA = look.Cyclorama(0.06, 0.03, 0.015, 0.03)

needs_ocio = pytest.mark.skipif(
    look._ocio_processor() is None,
    reason="opencolorio is not installed: the preview falls back to clamped sRGB",
)


def reference_luv() -> np.ndarray:
    """L*, s_uv, h_uv of the reference gold's colour (scaled to a maximum of 1)."""
    return look.display_luv(look.srgb_encode(REF / REF.max()))


def bare_gold() -> Stack:
    return Stack((Conductor(*preset("gold"), 0.2),), name="gold")


def coated_gold() -> Stack:
    spec = StackSpec.model_validate(load_json((ROOT / "examples/coated_gold.json").read_text()))
    return stacks.stack_for_model(spec, "tmx")


def gold_look(stack: Stack, view: look.OcioView | None = look.VIEW) -> tuple[float, float, float]:
    """(highlight saturation / the reference's, highlight hue - the reference's in degrees,
    the sphere's mean L*) of the default preview's sphere (look.sphere_colour)."""
    img = pictures.render_sphere(stack, size=64)
    c = look.sphere_colour(look.display_encode(img.model, pictures.EXPOSURE, view)[img.mask])
    ref = reference_luv()
    return c.highlight_saturation / ref[1], c.highlight_hue - ref[2], c.mean_lightness


@needs_ocio
@pytest.mark.parametrize("make", [bare_gold, coated_gold], ids=["gold", "coated_gold"])
def test_gold_reads_as_gold(make):
    # measured (64 px): gold 0.73 / +4 deg / L* 45.5; coated_gold 1.08 / -2 deg / L* 42. The 3-band
    # preset alone has 84 % of the reference's saturation (next test), so 0.70 leaves the view
    # and the studio 14 % of it to lose
    sat, dh, mean_l = gold_look(make())
    assert sat >= 0.70
    assert abs(dh) <= 6.0
    assert mean_l >= 40.0  # not a dark bronze


@needs_ocio
def test_the_old_look_made_gold_bronze(monkeypatch):
    # the same measure fails the previous default, ACES 2.0 in the darker studio: measured
    # highlight 0.64 of the reference's saturation, the sphere's mean L* 33 (display mean
    # (89, 77, 59)); each change alone is not enough either
    assert gold_look(bare_gold(), look.ACES_2_VIEW)[0] < 0.70  # ACES 2.0, new studio: 0.57
    monkeypatch.setattr(look, "STUDIO_CYCLORAMA", OLD_CYCLORAMA)
    sat, _, mean_l = gold_look(bare_gold(), look.ACES_2_VIEW)
    assert sat < 0.70 and mean_l < 40.0
    assert gold_look(bare_gold())[2] < 40.0  # ACES 1.0, darker studio: L* 35


def test_preset_gold_is_paler_than_the_reference():
    n, k = (np.asarray(v) for v in preset("gold"))
    f0 = ((n - 1) ** 2 + k**2) / ((n + 1) ** 2 + k**2)
    luv = look.display_luv(look.srgb_encode(f0))
    ref = reference_luv()
    # the documented 84 % of the reference's saturation, at nearly its hue
    assert luv[1] / ref[1] == pytest.approx(0.84, abs=0.01)
    assert abs(luv[2] - ref[2]) < 2.0


@needs_ocio
def test_the_view_keeps_saturated_metals_bright():
    # the reference gold's colour on a ramp of scene radiance: the view shows >= 85 % of its
    # saturation, within 5 degrees of its hue, up to display L* 70 (ACES 1.0); ACES 2.0's path to
    # white keeps it only up to L* 54, so it could not show a bright gold
    ref = reference_luv()
    x = 2.0 ** np.arange(-5.0, 5.001, 0.125)

    def brightest_kept(view: look.OcioView) -> float:
        luv = look.display_luv(look.display_encode(x[:, None] * REF[None], 0.0, view))
        keep = (luv[:, 1] >= 0.85 * ref[1]) & (np.abs(luv[:, 2] - ref[2]) <= 5.0)
        return float(luv[keep, 0].max())

    assert brightest_kept(look.VIEW) >= 65.0
    assert brightest_kept(look.ACES_2_VIEW) < 60.0


@needs_ocio
def test_view_maps_mid_grey_and_rolls_highlights_off():
    grey = look.display_encode(np.array([[0.18, 0.18, 0.18]]))[0]
    # ACES 1.0 SDR Video on an sRGB display: scene 0.18 -> 0.356 (OCIO 2.6, ACES 1.3 config)
    np.testing.assert_allclose(grey, 0.356, atol=2e-3)
    ramp = look.display_encode(np.linspace(0, 8, 64)[:, None] * np.ones(3))[:, 0]
    assert ramp[0] < 1e-6 and np.all(np.diff(ramp) > 0) and ramp[-1] < 1.0  # no clip below 8
    assert look.view_name() == "ACES 1.0 SDR (OCIO)"
    assert look.view_name(None) == "sRGB, clamped"
    np.testing.assert_array_equal(look.display_encode(np.array([[0.5, 2.0, -1.0]]), view=None),
                                  look.srgb_encode(np.array([[0.5, 2.0, -1.0]])))


def test_display_luv_against_cie_values():
    # sRGB red and blue in CIE 1976 L*u*v* (CIE 15:2004; D65 white, IEC 61966-2-1 primaries)
    red, blue = look.display_luv(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(red, [53.23, 179.09 / 53.23, 12.17], rtol=2e-3)
    np.testing.assert_allclose(blue, [32.30, 130.69 / 32.30, 265.88], rtol=2e-3)
    white, grey = look.display_luv(np.array([[1.0, 1.0, 1.0], [0.5, 0.5, 0.5]]))
    assert white[0] == pytest.approx(100.0, abs=0.01) and white[1] < 1e-3 and grey[1] < 1e-3
    # saturation and hue are the chromaticity's: a darker copy of a colour measures alike
    rng = np.random.default_rng(3)
    lin = rng.uniform(0.05, 1.0, (50, 3))
    a = look.display_luv(look.srgb_encode(lin))
    b = look.display_luv(look.srgb_encode(0.3 * lin))
    np.testing.assert_allclose(a[:, 1:], b[:, 1:], rtol=1e-9, atol=1e-9)
    assert np.all(b[:, 0] < a[:, 0])


def test_studio_horizon_is_mid_grey():
    # the cyclorama's documented levels: the horizon at scene mid-grey 0.18, darker below
    y = np.array([-1.0, -0.2, 0.0, 0.2, 1.0])
    w = np.stack([-np.sqrt(1 - y * y), y, np.zeros_like(y)], axis=-1)  # left: no softbox
    rad = look.filtered_radiance("studio", w, 0.0, light=None)[:, 0]
    assert rad[2] == pytest.approx(0.18, abs=0.005)
    assert np.all(np.diff(rad) > 0)
    assert rad[0] == pytest.approx(0.045, abs=0.01) and rad[-1] == pytest.approx(0.315, abs=0.05)
