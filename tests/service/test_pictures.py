"""Sphere previews and lobe plots: size, determinism, furnaces, centre pixel = albedo, the look
(gold, sharp and smooth coats, the view transform), progress, captions and the plots' labels."""

import struct

import numpy as np
import pytest

import tm_core
from service import look, pictures
from service.lobe_plot import MIRROR_SIDE, SLICE_YLABEL, plot_figure
from service.validation.stacks import in_plane_directions as report_directions
from tm_core import Conductor, Dielectric, Medium, Stack
from tm_core.presets import preset

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GOLD = preset("gold")

DUSTY_GOLD = Stack(
    (
        Dielectric(1.5, 0.1),
        Medium(1.0, 0.755, (0.0, 0.1, 0.3), 0.9),
        Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.05),
    ),
    name="dusty_gold",
)
# Lossless: a smooth coat over a non-absorbing medium over a (numerically) perfect mirror.
FURNACE = Stack(
    (Dielectric(1.5, 0.0), Medium(0.5, 1.0, 0.0, 0.5), Conductor(1.0, 1e5, 0.0)),
    name="furnace",
)
KEY = (45.0, 135.0)


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG_MAGIC
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def same_lobes_network(stack: Stack) -> pictures.Network:
    """The model itself as a 'network' (f cos, albedo and its lobe parts)."""
    return pictures.Network(
        "model again",
        fcos=lambda wi, wo: tm_core.brdf(stack, wi, wo) * np.maximum(wo[..., 2:3], 0.0),
        albedo=lambda mu: tm_core.albedo(stack, mu),
        parts=lambda mu: pictures.lobe_parts(tm_core.lobes(stack, mu)),
    )


def test_sphere_frames_are_orthonormal_and_face_the_camera():
    mask, n, t, b = pictures.sphere_frames(16)
    assert mask.sum() == n.shape[0]
    for v in (n, t, b):
        np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(n * t, -1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(n * b, -1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(t, b), n, atol=1e-12)
    assert np.all(n[:, 2] > 0)


def test_preview_png_has_the_right_size_and_is_deterministic():
    a, _ = pictures.preview_png(DUSTY_GOLD, size=32, spp=2, seed=3)
    b, _ = pictures.preview_png(DUSTY_GOLD, size=32, spp=2, seed=3)
    c, _ = pictures.preview_png(DUSTY_GOLD, size=32, spp=2, seed=4)
    d, _ = pictures.preview_png(DUSTY_GOLD, size=32)  # filtered: no seed, no noise
    assert a == b
    assert a != c
    assert d == pictures.preview_png(DUSTY_GOLD, size=32)[0]
    for data in (a, d):
        assert png_size(data) == (32, 32 + pictures._caption_height(32))


@pytest.mark.parametrize("spp", [1, None])
def test_side_by_side_preview_is_twice_as_wide(spp):
    network = same_lobes_network(DUSTY_GOLD)
    data, img = pictures.preview_png(DUSTY_GOLD, size=24, spp=spp, network=network)
    assert png_size(data) == (48, 24 + pictures._caption_height(24))
    # the "network" here is the model itself, rendered alike (sampled: the same samples)
    np.testing.assert_allclose(img.network, img.model, rtol=1e-12, atol=1e-12)


def test_a_network_without_lobe_parts_needs_samples():
    network = pictures.Network("f only", fcos=lambda wi, wo: np.zeros(wo.shape),
                               albedo=lambda mu: np.zeros(np.shape(mu) + (3,)))
    with pytest.raises(ValueError, match="spp"):
        pictures.render_sphere(DUSTY_GOLD, size=8, network=network)


@pytest.mark.parametrize("spp", [64, None])
def test_white_furnace_sphere_is_uniform(spp):
    img = pictures.render_sphere(FURNACE, size=24, light=None, env="uniform", spp=spp, seed=0)
    inside = img.model[img.mask][:, 0]
    # A lossless stack over a mirror reflects everything whatever the view: every pixel is the
    # environment radiance 1, up to the table interpolation error (2e-3) and the sampling noise
    # (pixels are independent estimates, so the mean's standard error is std / sqrt(pixels)).
    _, n, _, _ = pictures.sphere_frames(24)
    for region in (n[:, 2] >= 0.5, n[:, 2] < 0.5):  # facing the camera, and towards the rim
        values = inside[region]
        sem = values.std(ddof=1) / np.sqrt(values.size)
        assert abs(values.mean() - 1.0) < 3.0 * sem + 2e-3
    assert inside.std(ddof=1) < (0.05 if spp else 2e-3)


@pytest.mark.slow
def test_centre_pixel_matches_the_normal_incidence_albedo():
    size = 9  # odd: the centre pixel looks straight down the normal
    expected = tm_core.albedo(DUSTY_GOLD, 1.0)
    img = pictures.render_sphere(DUSTY_GOLD, size=size, light=None, env="uniform", spp=4000, seed=1)
    np.testing.assert_allclose(img.model[size // 2, size // 2], expected, atol=0.01)
    # filtered: the sum of the lobes' albedos times the uniform radiance 1, exactly
    img = pictures.render_sphere(DUSTY_GOLD, size=size, light=None, env="uniform")
    np.testing.assert_allclose(img.model[size // 2, size // 2], expected, rtol=1e-9)


def test_filtered_and_sampled_renders_agree_in_the_sky():
    # rough enough for the sampled reference to converge at a few hundred samples per pixel;
    # the split sum drops GGX's tail, so the images agree on average, not pixel by pixel
    stack = Stack((Dielectric(1.5, 0.3), Conductor(*GOLD, 0.4)), name="rough")
    kw = {"size": 16, "env": "sky", "light": None}
    ref = pictures.render_sphere(stack, spp=512, seed=2, **kw)
    fast = pictures.render_sphere(stack, **kw)
    m_ref, m_fast = ref.model[ref.mask].mean(0), fast.model[fast.mask].mean(0)
    np.testing.assert_allclose(m_fast, m_ref, rtol=0.05)


@pytest.mark.slow
def test_filtered_and_sampled_renders_agree_in_the_studio():
    # small bright softboxes: the split sum's approximations (the lobe's shape change with the
    # view and its cut at the horizon) show here; the image means stay within 8 % (measured:
    # 4 % for this stack, 9 % for gold at alpha 0.5, 1 % at 0.05)
    stack = Stack((Dielectric(1.5, 0.05), Conductor(*GOLD, 0.2)), name="coated")
    ref = pictures.render_sphere(stack, size=16, env="studio", spp=1024, seed=2)
    fast = pictures.render_sphere(stack, size=16, env="studio")
    np.testing.assert_allclose(fast.model[fast.mask].mean(0), ref.model[ref.mask].mean(0),
                               rtol=0.08)


def test_environment_and_light_conventions():
    up = np.array([0.0, 1.0, 0.0])
    down = -up
    for env in ("sky", "studio"):
        assert np.all(pictures.environment_radiance(env, up) > pictures.environment_radiance(env,
                                                                                             down))
    np.testing.assert_allclose(pictures.light_direction(0, 0), [0, 0, 1], atol=1e-12)
    # the studio's key softbox sits where the light points, and only there
    key = pictures.light_direction(*KEY)
    assert look.environment_radiance("studio", key, light=KEY)[0] > 4.0
    # without the key only the backdrop (0.27) is left there: under 5 % of the key's 22
    assert (look.environment_radiance("studio", key, light=None)[0]
            < 0.05 * look.environment_radiance("studio", key, light=KEY)[0])
    with pytest.raises(ValueError, match="env"):
        pictures.environment_radiance("cave", up)
    with pytest.raises(ValueError, match="size"):
        pictures.render_sphere(DUSTY_GOLD, size=2)


def test_filtered_softbox_keeps_its_power_and_widens():
    # a blur moves the box's power about without losing any: its integral over the sphere
    # (solid angle cos(v) du dv on a fine grid of the box's angles) is the same at every width
    box = look.Softbox((0.0, 0.0, 1.0), 0.2, 0.1, 1.0)
    u, v = np.meshgrid(np.linspace(-np.pi, np.pi, 721), np.linspace(-np.pi / 2, np.pi / 2, 361))
    w = np.stack([np.cos(v) * np.sin(u), np.sin(v), np.cos(v) * np.cos(u)], axis=-1)
    sharp = look._box_response(box, w, np.zeros(u.shape))
    for sigma in (0.15, 0.6, look.SIGMA_MAX):
        blurred = look._box_response(box, w, np.full(u.shape, sigma))
        assert (blurred * np.cos(v)).sum() == pytest.approx((sharp * np.cos(v)).sum(), rel=5e-3)
        assert blurred.max() < sharp.max()


def display_mean(stack: Stack) -> np.ndarray:
    img = pictures.render_sphere(stack, size=48, env="studio")
    return pictures.display_encode(img.model)[img.mask].mean(axis=0)


def test_gold_reads_as_gold():
    rgb = display_mean(Stack((Conductor(*GOLD, 0.2),), name="gold"))
    r, g, b = rgb
    assert r > g > b
    chroma = (r - b) / r  # HSV saturation; the old sky render of this stack had 0.26 (khaki)
    hue = 60.0 * (g - b) / (r - b)  # degrees, between red (0) and yellow (60)
    assert chroma > 0.3
    assert 25.0 < hue < 55.0


def test_a_sharp_coat_shows_its_highlight_inside_the_broad_one():
    base = Conductor(*GOLD, 0.5)
    sharp = pictures.render_sphere(Stack((Dielectric(1.5, 0.05), base)), size=64, env="studio")
    rough = pictures.render_sphere(Stack((Dielectric(1.5, 0.5), base)), size=64, env="studio")
    ls, lr = luminance(sharp.model[sharp.mask]), luminance(rough.model[rough.mask])
    # a small region of the sharp coat's picture is brighter than anything in the rough coat's
    bright = ls > 1.2 * lr.max()
    assert 0.002 < bright.mean() < 0.1
    # and it sits inside the broad highlight: where the rough-coated sphere is brightest
    assert lr[bright].mean() > np.percentile(lr, 75)


def test_a_smooth_coat_mirrors_the_key_softbox():
    stack = Stack((Dielectric(1.5, 0.0), Conductor(*GOLD, 0.3)), name="smooth")
    size = 64
    img = pictures.render_sphere(stack, size=size, env="studio", light=KEY)
    # the pixel whose normal is halfway between the view and the key reflects the key
    h = pictures.light_direction(*KEY) + np.array([0.0, 0.0, 1.0])
    h /= np.linalg.norm(h)
    col, row = ((h[0] + 1) / 2 * size), ((1 - h[1]) / 2 * size)
    inside = img.model[int(row), int(col)]
    no_key = pictures.render_sphere(stack, size=size, env="studio", light=None)
    # at least the coat's Fresnel (~0.04 at 22.5 deg) times the key's radiance 5 comes from the
    # key, in every channel (the gold under the coat adds its own, tinted, share)
    from_key = inside - no_key.model[int(row), int(col)]
    assert np.all(from_key > 0.9 * 0.04 * look.STUDIO_BOXES["key"].radiance)
    # a rough coat spreads that reflection: less of the key in the same pixel
    rough = Stack((Dielectric(1.5, 0.3), Conductor(*GOLD, 0.3)), name="rough")
    r_img = pictures.render_sphere(rough, size=size, env="studio", light=KEY)
    r_none = pictures.render_sphere(rough, size=size, env="studio", light=None)
    r_key = r_img.model[int(row), int(col)] - r_none.model[int(row), int(col)]
    assert from_key[2] > 1.5 * r_key[2]  # blue: the coat's share, gold reflects little blue


def test_render_reports_progress_to_the_end():
    seen: list[float] = []
    pictures.render_sphere(DUSTY_GOLD, size=16, progress=seen.append)
    assert seen and seen[-1] == pytest.approx(1.0) and seen == sorted(seen)
    seen.clear()
    pictures.render_sphere(DUSTY_GOLD, size=16, spp=3, progress=seen.append)
    assert seen == pytest.approx([1 / 3, 2 / 3, 1.0])


@pytest.mark.parametrize("size", [24, 64])
def test_captions_fit_in_the_picture(size, monkeypatch):
    from matplotlib.figure import Figure

    texts = []
    real_savefig = Figure.savefig

    def savefig(self, *args, **kwargs):
        renderer = self.canvas.get_renderer()
        for t in self.findobj(lambda a: hasattr(a, "get_text") and a.get_text()):
            texts.append(t.get_window_extent(renderer=renderer))
        return real_savefig(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    network = same_lobes_network(DUSTY_GOLD)
    data, _ = pictures.preview_png(DUSTY_GOLD, size=size, network=network)
    width, height = png_size(data)
    assert len(texts) >= 4  # two panel labels and two caption lines
    for box in texts:
        assert box.x0 >= 0 and box.x1 <= width + 0.5 and box.y0 >= 0 and box.y1 <= height + 0.5


def test_plot_png_is_a_png():
    data = pictures.plot_png(DUSTY_GOLD, compare=("belcour",))
    assert png_size(data) == (1400, 480)


def test_plot_labels_legends_and_styles():
    network = same_lobes_network(DUSTY_GOLD)
    fig = plot_figure(DUSTY_GOLD, network=network, compare=("tm6", "belcour"))
    axes = fig.axes
    assert axes[0].get_ylabel() == SLICE_YLABEL and "[1/sr]" in SLICE_YLABEL
    for ax in axes[:3]:
        assert "[deg]" in ax.get_xlabel() and MIRROR_SIDE in ax.get_xlabel()
    assert "[deg]" in axes[3].get_xlabel() and axes[3].get_ylabel()
    models, channels = fig.legends
    labels = [t.get_text() for t in models.get_texts()]
    assert labels == ["tmx", "model again", "tm6", "belcour"]
    styles = [h.get_linestyle() for h in models.legend_handles]
    dashes = [tuple(h._dash_pattern[1] or ()) for h in models.legend_handles]
    assert len(set(zip(styles, dashes, strict=True))) == 4  # every model its own style
    assert [t.get_text() for t in channels.get_texts()] == ["channel R", "channel G", "channel B"]
    # the legends are below the panels, off the curves
    renderer = fig.canvas.get_renderer()
    lowest = min(ax.get_window_extent(renderer).y0 for ax in axes)
    for leg in fig.legends:
        assert leg.get_window_extent(renderer).y1 <= lowest


def test_plot_sign_convention_is_the_reports():
    from service.lobe_plot import in_plane_directions

    deg = np.array([-40.0, 0.0, 30.0, 75.0])
    wi, wo = in_plane_directions(30.0, deg)
    wi_r, wo_r = report_directions(deg, 30.0)
    np.testing.assert_allclose(wi, wi_r, atol=1e-15)
    np.testing.assert_allclose(wo, wo_r, atol=1e-15)
    # theta_o = +theta_i is the mirror direction
    mirror = wo[2]
    np.testing.assert_allclose(mirror, wi[2] * np.array([-1.0, 1.0, 1.0]), atol=1e-12)
