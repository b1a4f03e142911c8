"""Lobe plots of a material (``layertm plot``): in-plane slices of f cos(theta_o) and albedo.

Conventions, shared with the validation report (:mod:`service.validation.plots`): an in-plane
slice at incidence theta_i has wi = (sin theta_i, 0, cos theta_i) and wo = (-sin t, 0, cos t), so
**theta_o = t > 0 is the mirror side** and t < 0 the retro-reflection side; the mirror direction
is at theta_o = +theta_i. The slices plot f cos(theta_o) in 1/sr on a symmetric-log axis.

Colours are the channels (red, green, blue lines for R, G, B); line styles are the models, each
its own: the model solid, the exported network long dashes, the compared analytic models
dash-dot, dotted and dash-dot-dot, the Monte Carlo reference dots with +-1 standard error bars.
Two legends below the panels, off the curves: one for the models, one for the channels.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from service.operations.defaults import DEFAULT_MODEL, DEFAULT_SEED, MC_MODEL, MODELS, PLOT_SAMPLES
from tm_core.stack import Stack

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from service.pictures import Network

__all__ = [
    "COMPARE_MODELS",
    "MIRROR_SIDE",
    "PLOT_THETA_I",
    "SLICE_YLABEL",
    "in_plane_directions",
    "plot_figure",
    "plot_png",
]

#: Incident angles of the in-plane slices.
PLOT_THETA_I = (0.0, 30.0, 60.0)
#: Models that can be overlaid: every analytic model (the default first) and "mc" (error bars).
COMPARE_MODELS = MODELS
#: The slices' y label and the x label's sign convention (as the validation report's).
SLICE_YLABEL = "f cos(\u03b8o)  [1/sr]"
MIRROR_SIDE = "\u03b8o > 0: mirror side"
#: A matplotlib line style: a name ("-", "--") or an (offset, dash pattern) pair.
LineStyle = str | tuple[int, tuple[float, ...]]
#: Style of the model and of the exported network.
MODEL_STYLE: LineStyle = "-"
NETWORK_STYLE: LineStyle = (0, (7.0, 3.0))
#: Line styles of the overlaid analytic models, in the order given: none is the network's.
_COMPARE_STYLES: tuple[LineStyle, ...] = (
    (0, (5.0, 2.0, 1.0, 2.0)), (0, (1.0, 1.5)), (0, (4.0, 1.5, 1.0, 1.5, 1.0, 1.5)),
)  # fmt: skip
#: Colours and names of the R, G and B channels.
_CHANNEL_COLORS = ("tab:red", "tab:green", "tab:blue")
_CHANNEL_NAMES = ("R", "G", "B")


def in_plane_directions(
    theta_i_deg: float, theta_o_deg: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """wi = (sin ti, 0, cos ti) and in-plane wo = (-sin to, 0, cos to): theta_o > 0 is the mirror
    side (phi = 180 deg from wi), as in the validation report."""
    ti = np.radians(theta_i_deg)
    to = np.radians(np.asarray(theta_o_deg, dtype=float))
    wo = np.stack([-np.sin(to), np.zeros_like(to), np.cos(to)], axis=-1)
    wi = np.broadcast_to(np.array([np.sin(ti), 0.0, np.cos(ti)]), wo.shape).copy()
    return wi, wo


class _Curve(NamedTuple):
    """One series of a plot: ``values`` (N, C), and standard errors (N, C) for Monte Carlo."""

    label: str
    values: np.ndarray
    style: LineStyle
    err: np.ndarray | None = None


@dataclass(frozen=True)
class _Overlay:
    """What the plot draws in every panel: the model, the network, the compared models."""

    stack: Stack
    model: str
    network: Network | None
    compare: tuple[str, ...]
    styles: dict[str, LineStyle]
    mc_samples: int
    seed: int

    def slice(self, theta_i: float, theta_o: np.ndarray, tick: Callable[[], None]) -> list[_Curve]:
        """In-plane f cos(theta_o) at incidence ``theta_i`` (degrees); ticks after each mc run."""
        from tm_core import brdf as core_brdf

        wi, wo = in_plane_directions(theta_i, theta_o)
        cos_o = wo[:, 2:3]
        curves = [_Curve(self.model, core_brdf(self.stack, wi, wo, model=self.model) * cos_o,
                         MODEL_STYLE)]
        if self.network is not None:
            curves.append(_Curve(self.network.label, self.network.fcos(wi, wo), NETWORK_STYLE))
        for name in self.compare:
            if name == MC_MODEL:
                from tm_core import mc

                est = mc.brdf(self.stack, wi, wo, n_samples=self.mc_samples, seed=self.seed)
                curves.append(_Curve(MC_MODEL, est.value * cos_o, ":", est.stderr * cos_o))
                tick()
            else:
                f = core_brdf(self.stack, wi, wo, model=name)
                curves.append(_Curve(name, f * cos_o, self.styles[name]))
        return curves

    def albedo(self, mu: np.ndarray) -> list[_Curve]:
        """Directional albedo at incident cosines ``mu``."""
        from tm_core import albedo as core_albedo

        curves = [_Curve(self.model, core_albedo(self.stack, mu, model=self.model), MODEL_STYLE)]
        if self.network is not None:
            curves.append(_Curve(self.network.label, self.network.albedo(mu), NETWORK_STYLE))
        for name in self.compare:
            if name == MC_MODEL:
                from tm_core import mc

                est = mc.albedo(self.stack, mu, n_samples=self.mc_samples, seed=self.seed)
                curves.append(_Curve(MC_MODEL, est.value, ":", est.stderr))
            else:
                curves.append(_Curve(name, core_albedo(self.stack, mu, model=name),
                                     self.styles[name]))
        return curves


def _draw(
    ax: Any, x: np.ndarray, curves: list[_Curve], line: dict[str, Any], bars: dict[str, Any]
) -> None:
    """Draw each channel of each curve: a line (``line`` options) or error bars (``bars``)."""
    for curve in curves:
        for c in range(curve.values.shape[-1]):
            color = _CHANNEL_COLORS[c % 3]
            if curve.err is None:
                lw = 1.7 if curve.style == MODEL_STYLE else 1.3
                ax.plot(x, curve.values[:, c], linestyle=curve.style, color=color, lw=lw, **line)
            else:
                ax.errorbar(x, curve.values[:, c], yerr=curve.err[:, c], color=color, ls="none",
                            **bars)


def _legends(fig: Any, curves: list[_Curve], n_channels: int) -> None:
    """The models' legend (black samples of each style) and the channels' legend (colours),
    both below the panels."""
    from matplotlib.lines import Line2D

    models = []
    for curve in curves:
        if curve.err is None:
            models.append(Line2D([], [], color="k", ls=curve.style, lw=1.5, label=curve.label))
        else:
            models.append(Line2D([], [], color="k", ls="none", marker="o", ms=4, mfc="none",
                                 label=f"{curve.label} (\u00b11 s.e.)"))
    channels = [Line2D([], [], color=_CHANNEL_COLORS[c % 3], lw=4,
                       label=f"channel {_CHANNEL_NAMES[c % 3]}") for c in range(n_channels)]
    first = fig.legend(handles=models, title="models", loc="lower left",
                       bbox_to_anchor=(0.01, 0.0), ncol=min(len(models), 3), fontsize=8,
                       title_fontsize=8, frameon=False, handlelength=4.0)
    fig.legend(handles=channels, title="colours: channels", loc="lower right",
               bbox_to_anchor=(0.99, 0.0), ncol=len(channels), fontsize=8, title_fontsize=8,
               frameon=False)
    fig.add_artist(first)


def plot_figure(
    stack: Stack,
    *,
    model: str = DEFAULT_MODEL,
    network: Network | None = None,
    compare: tuple[str, ...] = (),
    mc_samples: int = PLOT_SAMPLES,
    seed: int = DEFAULT_SEED,
    progress: Callable[[float], None] | None = None,
) -> Figure:
    """The matplotlib figure of :func:`plot_png` (its arguments)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    for name in compare:
        if name not in COMPARE_MODELS:
            raise ValueError(f"compare: must be among {COMPARE_MODELS}, got {name!r}")
    analytic = [name for name in compare if name != MC_MODEL]
    styles = {n: _COMPARE_STYLES[i % len(_COMPARE_STYLES)] for i, n in enumerate(analytic)}
    overlay = _Overlay(stack, model, network, compare, styles, mc_samples, seed)
    theta_o = np.linspace(-85.0, 85.0, 69)
    theta_a = np.linspace(0.0, 85.0, 18)
    steps = len(PLOT_THETA_I) * (1 + (MC_MODEL in compare)) + 1
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done / steps)

    fig = Figure(figsize=(14, 4.8), dpi=100)
    FigureCanvasAgg(fig)  # a canvas with a renderer, for the layout and the callers' checks
    axes = fig.subplots(1, len(PLOT_THETA_I) + 1)
    slice_bars = {"marker": "o", "ms": 3, "mfc": "none", "elinewidth": 0.6, "alpha": 0.8}
    curves: list[_Curve] = []
    for k, (ax, ti) in enumerate(zip(axes[:-1], PLOT_THETA_I, strict=False)):
        curves = overlay.slice(ti, theta_o, tick)
        _draw(ax, theta_o, curves, {}, slice_bars)
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.set_title(f"in-plane slice, \u03b8i = {ti:g}\u00b0", fontsize=10)
        ax.set_xlabel(f"\u03b8o [deg]  ({MIRROR_SIDE})")
        if k == 0:
            ax.set_ylabel(SLICE_YLABEL)
        ax.axvline(ti, color="0.6", lw=0.6)  # the mirror direction
        ax.grid(alpha=0.3)
        tick()

    ax = axes[-1]
    _draw(ax, theta_a, overlay.albedo(np.cos(np.radians(theta_a))), {},
          {"marker": "o", "ms": 4, "mfc": "none"})
    ax.set_title("directional albedo", fontsize=10)
    ax.set_xlabel("\u03b8i [deg]")
    ax.set_ylabel("albedo  [1]")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    tick()
    from usd_export.names import sanitize

    fig.suptitle(f"{sanitize(stack.name, 'material')}: lobes of {model}", fontsize=11)
    fig.tight_layout(rect=(0.0, 0.13, 1.0, 1.0))
    _legends(fig, curves, curves[0].values.shape[-1])
    return fig


def plot_png(
    stack: Stack,
    *,
    model: str = DEFAULT_MODEL,
    network: Network | None = None,
    compare: tuple[str, ...] = (),
    mc_samples: int = PLOT_SAMPLES,
    seed: int = DEFAULT_SEED,
    progress: Callable[[float], None] | None = None,
) -> bytes:
    """Lobe plots as PNG bytes: in-plane f cos(theta_o) at theta_i = 0, 30, 60 degrees, and
    albedo against theta_i, for ``model``, the exported ``network`` and the ``compare`` models.

    Slices are drawn on a symmetric-log axis so that sharp peaks and the broad lobes both show.
    Monte Carlo curves carry +-1 standard error bars (``mc_samples`` walks per point).
    ``progress`` receives the fraction of the panels done.
    """
    fig = plot_figure(stack, model=model, network=network, compare=compare,
                      mc_samples=mc_samples, seed=seed, progress=progress)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()
