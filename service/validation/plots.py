"""The report's plots (matplotlib, Agg backend), each written atomically as a PNG.

* :func:`plot_stack`: ``<stack>.png``, albedo against theta_i (every model, mc error bars) and
  the in-plane slice(s) f cos(theta_o);
* :func:`plot_fig1`: ``fig1.png`` (the Fig. 1 stacks' albedo and slices) and
  ``fig1_sigma_s.png`` (albedo at normal incidence against sigma_s).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.validation.evaluate import SLICE_THETA_I_DEG, StackResult
from service.validation.summary import CHANNELS

__all__ = ["plot_fig1", "plot_stack"]

_LS = {"tm6": "-", "belcour": "--", "tmx": "-."}
_MODEL_COLORS = {"tm6": "k", "belcour": "tab:purple", "tmx": "tab:cyan"}
_COLORS = ("tab:red", "tab:green", "tab:blue")


def _save_figure(fig: Any, path: Path) -> None:
    """PNG at 110 dpi, written to a temporary name in the same directory, then renamed."""
    import io

    import matplotlib.pyplot as plt

    from usd_export import write_atomic

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _legend_handles(models: Sequence[str], with_channels: bool = True) -> list[Any]:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="k", ls=_LS.get(m, ":"), label=m) for m in models]
    handles.append(Line2D([], [], color="k", ls="none", marker="o", ms=4, label="mc (+-1 s.e.)"))
    if with_channels:
        handles += [Line2D([], [], color=c, lw=4, label=f"channel {n}")
                    for c, n in zip(_COLORS, CHANNELS, strict=True)]
    return handles


def _slice_ylim(ax: Any, *arrays: np.ndarray | None) -> None:
    """Log-axis limits that show the glossy part: a delta lobe's spike is clipped, not scaled to."""
    vals = np.concatenate([np.ravel(a) for a in arrays if a is not None and np.size(a)])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size == 0:
        return
    top = 10.0 * float(np.percentile(vals, 97))
    bottom = max(float(vals.min()) * 0.5, top * 1e-5)
    ax.set_ylim(bottom, top)


def _plot_slice(
    ax: Any, deg: np.ndarray, fcos: dict[str, np.ndarray], mc_deg: np.ndarray,
    mc: np.ndarray | None, mc_se: np.ndarray | None, models: Sequence[str],
) -> None:
    n_c = mc.shape[-1] if mc is not None else next(iter(fcos.values())).shape[-1]
    for c in range(n_c):
        color = _COLORS[c % 3]
        for model in models:
            if model in fcos:
                y = fcos[model][:, c]
                ax.plot(deg, np.where(y > 0, y, np.nan), color=color, ls=_LS.get(model, ":"))
        if mc is not None and mc_se is not None:
            y = mc[:, c]
            ok = y > 0
            ax.errorbar(mc_deg[ok], y[ok], yerr=mc_se[ok, c], color=color, ls="none",
                        marker="o", ms=3, capsize=2)
    ax.set_yscale("log")
    _slice_ylim(ax, mc, *fcos.values())
    ax.set_xlabel("theta_o [deg]  (> 0: mirror side, < 0: retro side)")
    ax.set_ylabel("f cos(theta_o)  [1/sr]")
    ax.grid(alpha=0.3, which="both")


def _plot_albedo(ax: Any, res: StackResult, models: Sequence[str]) -> None:
    n_c = res.albedo["mc"].shape[-1]
    assert res.mc_stderr is not None  # every evaluated stack has its mc albedo
    for c in range(n_c):
        color = _COLORS[c % 3]
        for model in models:
            if model in res.albedo:
                ax.plot(res.thetas_deg, res.albedo[model][:, c], color=color,
                        ls=_LS.get(model, ":"))
        ax.errorbar(
            res.thetas_deg, res.albedo["mc"][:, c], yerr=res.mc_stderr[:, c], color=color,
            ls="none", marker="o", ms=4, capsize=2,
        )
    ax.set_xlabel("theta_i [deg]")
    ax.set_ylabel("directional albedo")
    ax.set_xlim(-2, 88)
    ax.grid(alpha=0.3)


def plot_stack(res: StackResult, path: Path) -> None:
    """``path``: albedo against theta_i, then one panel per slice (30 deg, then the extras)."""
    plt = _pyplot()
    n_panels = 2 + len(res.extra_slices)
    fig, axes = plt.subplots(1, n_panels, figsize=(5.5 * n_panels, 4.2))
    _plot_albedo(axes[0], res, res.models)
    axes[0].set_title(f"{res.name}: albedo")
    slices = [(SLICE_THETA_I_DEG, res.slice_fcos, res.slice_mc, res.slice_mc_stderr)]
    slices += [(t, d["fcos"], d.get("mc"), d.get("mc_stderr")) for t, d in res.extra_slices.items()]
    for ax, (t, fcos, mc_f, mc_se) in zip(axes[1:], slices, strict=True):
        _plot_slice(ax, res.slice_deg, fcos, res.slice_mc_deg, mc_f, mc_se, res.models)
        title = f"in-plane slice, theta_i = {t:g} deg"
        if t in res.lobe:
            title += "\nrel. L1: " + ", ".join(
                f"{m} {res.lobe[t][m]:.3f}" for m in res.models if m in res.lobe[t]
            ) + f" (noise {res.lobe[t]['mc_noise']:.3f})"
        ax.set_title(title, fontsize=9)
    axes[1].legend(handles=_legend_handles(res.models), fontsize=7, loc="lower center",
                   ncol=2)
    fig.tight_layout()
    _save_figure(fig, path)


def plot_fig1(
    results: dict[float, StackResult], sweep: dict[str, Any], dir_: Path, models: Sequence[str]
) -> None:
    """``dir_/fig1.png`` from the Fig. 1 stacks ``results`` (g -> result) and
    ``dir_/fig1_sigma_s.png`` from the sweep of :func:`service.validation.evaluate.fig1_sweep`."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for col, g in enumerate(sorted(results, reverse=True)):
        res = results[g]
        _plot_albedo(axes[0, col], res, models)
        axes[0, col].set_title(f"Fig. 1 stack, g = {g:g}: albedo")
        _plot_slice(axes[1, col], res.slice_deg, res.slice_fcos, res.slice_mc_deg, res.slice_mc,
                    res.slice_mc_stderr, models)
        axes[1, col].set_title(f"g = {g:g}: slice at theta_i = {SLICE_THETA_I_DEG:g} deg")
    axes[0, 0].legend(handles=_legend_handles(models), fontsize=7, loc="lower left", ncol=2)
    fig.tight_layout()
    _save_figure(fig, dir_ / "fig1.png")

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    s = np.asarray(sweep["sigma_s"])
    for g, ls, marker in ((0.9, "-", "o"), (0.0, "--", "s")):
        data = sweep[f"g={g:g}"]
        for model in models:
            if model in data:
                ax.plot(s, np.mean(data[model], axis=-1), color=_MODEL_COLORS.get(model, "grey"),
                        ls=ls, marker=marker, ms=3, label=f"{model}, g = {g:g}")
        ax.errorbar(s, np.mean(data["mc"], axis=-1), yerr=np.mean(data["mc_stderr"], axis=-1),
                    color="tab:orange", ls="none", marker=marker, ms=6, mfc="none", capsize=2,
                    label=f"mc, g = {g:g}")
    ax.set_xlabel("sigma_s (unit thickness, no absorption)")
    ax.set_ylabel("albedo at normal incidence (channel mean)")
    ax.set_title("Fig. 1: energy vs volume scattering, smooth gold")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save_figure(fig, dir_ / "fig1_sigma_s.png")


