"""Does gold read as gold in the preview? Which part of the look decides it, measured.

    .venv/bin/python benchmarks/look_gold.py [--size 128] [--pictures docs/images]

Everything is measured side by side in one run (no timing: the numbers are colours and do not
depend on the machine's load). Colours are CIE 1976 L* u'v' of the displayed sRGB values
(:func:`service.look.display_luv`): the saturation s_uv and hue h_uv depend on chromaticity only,
so a view transform's loss of colour shows at any brightness. The reference is the Johnson and
Christy gold integrated over the visible spectrum (:data:`service.look.REFERENCE_GOLD_F0`).

1. **Views on a ramp**: the reference gold's colour at scene radiances 2^-5 .. 2^5 through each
   view; the row gives the brightest display L* at which the view still shows >= 85 % of gold's
   saturation within 5 degrees of its hue, and the saturation left at scene 1 and at scene 4.
2. **Spheres**: bare gold (the ``gold`` preset, alpha 0.2) and examples/coated_gold.json,
   rendered by the preview's filtered renderer in the old studio (its cyclorama a third as
   bright) and the new one, through ACES 2.0 SDR (the old view), ACES 1.0 SDR (the new one) and
   a clamped sRGB encoding (what MaterialXView and usdview show by default); and bare gold with
   the reference's colour (``n`` per channel for that F0 at the preset's ``k``, scaled to red
   0.98: a conductor reflects at most 1) to measure how much the 3-band preset's paler colour
   costs. Columns: display mean (0-255), the sphere's mean L*, and its highlight (the brightest
   quarter of its pixels): median L*, s_uv over the reference's, hue minus the reference's.

``--pictures docs/images`` also writes the README's pictures of the look (:func:`readme_pictures`):
the gold before/after pair (the old studio through ACES 2.0; the default look), the four-stack
strip, and the preview and plot of examples/coated_gold.json.

Targets (tests/service/test_look.py asserts them for the default look): the highlight at
>= 0.70 of the reference's saturation, within 6 degrees of its hue, the sphere's mean L* >= 40.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from service import look, pictures
from service.operations import stacks
from service.schema import StackSpec, load_json
from tm_core import Conductor, Dielectric, Stack
from tm_core.presets import preset

ROOT = Path(__file__).resolve().parents[1]
REF = np.asarray(look.REFERENCE_GOLD_F0)
#: The studio of the previous default (its cyclorama a third of the current one's levels).
OLD_CYCLORAMA = look.Cyclorama(0.06, 0.03, 0.015, 0.03)
VIEWS: dict[str, look.OcioView | None] = {
    "ACES 2.0": look.ACES_2_VIEW, "ACES 1.0": look.ACES_1_VIEW, "sRGB clamped": None,
}
TARGET_SATURATION, TARGET_HUE_DEG, TARGET_MEAN_L = 0.70, 6.0, 40.0


def reference() -> np.ndarray:
    """L*, s_uv, h_uv of the reference gold's own colour (scaled to a maximum of 1)."""
    return look.display_luv(look.srgb_encode(REF / REF.max()))


def n_for_f0(f0: float, k: float) -> float:
    """The smaller real index n > 0 with ((n - 1)^2 + k^2) / ((n + 1)^2 + k^2) = f0."""
    a, b, c = f0 - 1.0, 2.0 * (f0 + 1.0), (f0 - 1.0) * (1.0 + k * k)
    return float((-b + np.sqrt(max(b * b - 4.0 * a * c, 0.0))) / (2.0 * a))


def reference_gold_stack(alpha: float) -> Stack:
    f0 = REF / REF[0] * 0.98
    k = preset("gold")[1]
    n = tuple(n_for_f0(f, kk) for f, kk in zip(f0, k, strict=True))
    return Stack((Conductor(n, k, alpha),), name="reference_gold")


def ramp_table() -> None:
    ref = reference()
    x = 2.0 ** np.arange(-5.0, 5.001, 0.125)
    print("1. The reference gold's colour on a ramp of scene radiance, through each view")
    print(f"   reference: s_uv {ref[1]:.3f}, h_uv {ref[2]:.1f} deg")
    print("   view          brightest L* keeping 85 % of s_uv   s_uv/ref at scene 1   at scene 4")
    for name, view in VIEWS.items():
        luv = look.display_luv(look.display_encode(x[:, None] * REF[None], 0.0, view))
        keep = (luv[:, 1] >= 0.85 * ref[1]) & (np.abs(luv[:, 2] - ref[2]) <= 5.0)
        top = float(luv[keep, 0].max()) if keep.any() else float("nan")
        at1, at4 = (luv[np.argmin(np.abs(x - v)), 1] / ref[1] for v in (1.0, 4.0))
        print(f"   {name:12s}  {top:34.0f}   {at1:19.2f}   {at4:10.2f}")


def sphere_row(label: str, lin: np.ndarray, mask: np.ndarray, view: look.OcioView | None,
               ref: np.ndarray) -> tuple[float, float, float]:
    disp = look.display_encode(lin, pictures.EXPOSURE, view)[mask]
    c = look.sphere_colour(disp)
    sat, dh = c.highlight_saturation / ref[1], c.highlight_hue - ref[2]
    rgb = np.round(disp.mean(axis=0) * 255).astype(int)
    print(f"   {label:44s} ({rgb[0]:3d}, {rgb[1]:3d}, {rgb[2]:3d})  {c.mean_lightness:5.1f}  "
          f"{c.highlight_lightness:5.1f}  {sat:5.2f}  {dh:+5.1f}")
    return sat, dh, c.mean_lightness


def sphere_table(size: int) -> list[str]:
    ref = reference()
    gold = Stack((Conductor(*preset("gold"), 0.2),), name="gold")
    spec = StackSpec.model_validate(load_json((ROOT / "examples/coated_gold.json").read_text()))
    coated = stacks.stack_for_model(spec, "tmx")
    new_cyc = look.STUDIO_CYCLORAMA
    misses = []
    print("\n2. Spheres in the studio (filtered render, default key light)")
    print("   stack / studio / view" + " " * 25 + "display mean      L*  hl L*  s/ref    dh")
    for stack in (gold, coated, reference_gold_stack(0.2)):
        for studio, cyc in (("old studio", OLD_CYCLORAMA), ("new studio", new_cyc)):
            look.STUDIO_CYCLORAMA = cyc
            img = pictures.render_sphere(stack, size=size)
            for vname, view in VIEWS.items():
                sat, dh, mean_l = sphere_row(f"{stack.name} / {studio} / {vname}", img.model,
                                             img.mask, view, ref)
                default = cyc is new_cyc and view is look.VIEW
                if default and stack.name != "reference_gold" and not (
                        sat >= TARGET_SATURATION and abs(dh) <= TARGET_HUE_DEG
                        and mean_l >= TARGET_MEAN_L):
                    misses.append(stack.name)
        look.STUDIO_CYCLORAMA = new_cyc
    return misses


def readme_pictures(folder: Path) -> None:
    """The README's pictures of the look, from the current code (model spheres 256 px):

    * gold_before.png (old studio, ACES 2.0) and gold_after.png (the default look): bare gold and
      examples/coated_gold.json side by side, model only, no caption;
    * looks_after.png: gold at alpha 0.2, a coat at 0.05 over it, the same coat over gold at 0.5,
      a smooth coat over gold at 0.3, 128 px each with a label (looks_before.png, the sky at 64
      samples per pixel through a clamped sRGB encoding, was made by the renderer before the
      filtered one, which no longer exists: it is kept as it is);
    * preview_coated_gold.png and plot_coated_gold.png: ``layertm preview`` and ``layertm plot
      --compare tm6,belcour`` of examples/coated_gold.json, with the exported network.
    """
    import io

    from PIL import Image, ImageDraw

    from service.lobe_plot import plot_figure

    gold_stack = preset("gold")
    gold = Stack((Conductor(*gold_stack, 0.2),), name="gold")
    spec = StackSpec.model_validate(load_json((ROOT / "examples/coated_gold.json").read_text()))
    coated = stacks.stack_for_model(spec, "tmx")

    def save(rgb: np.ndarray | Image.Image, name: str) -> None:
        im = rgb if isinstance(rgb, Image.Image) else Image.fromarray(
            np.round(np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8))
        im.save(folder / name, optimize=True)
        print(f"wrote {folder / name}")

    new_cyc = look.STUDIO_CYCLORAMA
    for name, cyc, view in (("gold_before.png", OLD_CYCLORAMA, look.ACES_2_VIEW),
                            ("gold_after.png", new_cyc, look.VIEW)):
        look.STUDIO_CYCLORAMA = cyc
        tiles = [look.display_encode(pictures.render_sphere(st, size=256).model,
                                     pictures.EXPOSURE, view) for st in (gold, coated)]
        look.STUDIO_CYCLORAMA = new_cyc
        save(np.concatenate(tiles, axis=1), name)

    four = [("gold, alpha 0.2", gold),
            ("coat 0.05 / gold 0.2", Stack((Dielectric(1.5, 0.05), Conductor(*gold_stack, 0.2)))),
            ("coat 0.05 / gold 0.5", Stack((Dielectric(1.5, 0.05), Conductor(*gold_stack, 0.5)))),
            ("smooth coat / gold 0.3", Stack((Dielectric(1.5, 0.0), Conductor(*gold_stack, 0.3))))]
    side = 128
    strip = Image.new("RGB", (side * len(four), side + 16), (0, 0, 0))
    draw = ImageDraw.Draw(strip)
    for i, (label, st) in enumerate(four):
        disp = look.display_encode(pictures.render_sphere(st, size=side).model, pictures.EXPOSURE)
        strip.paste(Image.fromarray(np.round(disp * 255).astype(np.uint8)), (i * side, 0))
        draw.text((i * side + 4, side + 2), label, fill=(255, 255, 255))
    save(strip, "looks_after.png")

    net = pictures.exported_network(coated)
    png, _ = pictures.preview_png(coated, size=256, network=net)
    save(Image.open(io.BytesIO(png)).convert("RGB"), "preview_coated_gold.png")
    fig = plot_figure(coated, network=net, compare=("tm6", "belcour"))
    fig.savefig(folder / "plot_coated_gold.png", dpi=70, metadata={"Software": None})
    print(f"wrote {folder / 'plot_coated_gold.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128, help="sphere side in pixels")
    parser.add_argument("--pictures", type=Path, metavar="FOLDER",
                        help="also write the README's pictures of the look into FOLDER")
    args = parser.parse_args()
    if args.pictures is not None:
        readme_pictures(args.pictures)
    ramp_table()
    misses = sphere_table(args.size)
    print(f"\ntargets for the default look (new studio, {look.view_name()}): highlight s/ref >= "
          f"{TARGET_SATURATION}, |dh| <= {TARGET_HUE_DEG:g} deg, mean L* >= {TARGET_MEAN_L:g}: "
          + ("met" if not misses else "MISSED for " + ", ".join(misses)))


if __name__ == "__main__":
    main()
