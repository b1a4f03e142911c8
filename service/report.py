"""The validation report: tm6, Belcour 2018 and tmx against the Monte Carlo reference.

:func:`run_validation` evaluates every stack (directional albedo at ``THETAS_DEG`` for the
analytic models chosen, default ``DEFAULT_MODELS`` = tm6, belcour, tmx, and mc, and in-plane BRDF
slices f cos(theta_o) at theta_i = 30 deg, plus theta_i = 60 deg on the rough stacks, see
:func:`is_rough`), the Fig. 1 experiment of
Randrianandrasana et al. 2021 (air over a unit-depth non-absorbing medium, sigma_s = 0.755,
g = 0.9 and 0, over smooth gold, plus a sigma_s sweep at normal incidence), and writes into the
output directory:

* ``report.md``: per-stack albedo tables (each model, mc +- standard error, absolute errors),
  the summary of max and mean absolute albedo errors against mc, the same per stack class
  (:func:`stack_class`), the lobe-shape metric (:func:`lobe_l1`) and links to the plots;
* ``<stack>.png``: albedo vs angle (all models, mc error bars) and the BRDF slice(s);
* ``fig1.png``, ``fig1_sigma_s.png``: the Fig. 1 experiment;
* ``results.json``: every number of the report, machine-readable.

Each file is written to a temporary name and renamed into place; ``report.md`` is written last,
so its presence means the report is complete. matplotlib runs with the Agg backend.

In-plane slices use a signed outgoing angle t: wo = (-sin t, 0, cos t) with
wi = (sin 30deg, 0, cos 30deg), so t > 0 is the mirror side (phi = 180) and t < 0 the
retro-reflection side (phi = 0). Smooth (delta) reflections appear in tm6/belcour as very narrow
lobes; the Monte Carlo BRDF estimate (next-event estimation) contains only the non-delta part.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import tm_core

__all__ = [
    "ANALYTIC",
    "DEFAULT_MODELS",
    "LOBE_THETAS_DEG",
    "THETAS_DEG",
    "StackResult",
    "evaluate_stack",
    "fig1_stack",
    "is_rough",
    "lobe_l1",
    "run_validation",
    "stack_class",
    "summarize",
    "summarize_classes",
    "summarize_lobes",
]

THETAS_DEG: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0)
#: Analytic models compared with mc by default (``layertm validate --models``).
DEFAULT_MODELS: tuple[str, ...] = ("tm6", "belcour", "tmx")
ANALYTIC = DEFAULT_MODELS  # the former name
SLICE_THETA_I_DEG = 30.0
#: Incidence angles of the lobe-shape metric (issue 7); 30 deg is the slice every stack has.
LOBE_THETAS_DEG: tuple[float, ...] = (30.0, 60.0)
#: GGX alpha below which ``tm_core.mc`` treats an interface as smooth (a delta event).
SMOOTH_ALPHA = 1e-3
#: Minimum single-scattering albedo (any channel) of a medium that counts as non-absorbing.
ABSORBING_SSA = 0.9
#: Normal-incidence conductor reflectance (every channel) from which a base counts as a mirror.
MIRROR_F0 = 0.99
_LS = {"tm6": "-", "belcour": "--", "tmx": "-."}
_MODEL_COLORS = {"tm6": "k", "belcour": "tab:purple", "tmx": "tab:cyan"}
SLICE_DEG = np.arange(-85.0, 85.5, 1.0)  # analytic models
SLICE_MC_DEG = np.arange(-85.0, 85.5, 5.0)  # Monte Carlo (each point costs a run)
FIG1_SIGMA_S = (0.0, 0.25, 0.5, 0.755, 1.0, 1.5, 2.0, 3.0)
CHANNELS = ("R", "G", "B")
_COLORS = ("tab:red", "tab:green", "tab:blue")

Progress = Callable[..., None]


# --------------------------------------------------------------------------- computation


@dataclass
class StackResult:
    """Everything the report shows for one stack. Arrays have a trailing channel axis."""

    name: str
    stack: tm_core.Stack
    thetas_deg: np.ndarray
    albedo: dict[str, np.ndarray] = field(default_factory=dict)  # model -> (T, C)
    mc_stderr: np.ndarray | None = None  # (T, C)
    slice_deg: np.ndarray = field(default_factory=lambda: SLICE_DEG.copy())
    slice_fcos: dict[str, np.ndarray] = field(default_factory=dict)  # model -> (N, C)
    slice_mc_deg: np.ndarray = field(default_factory=lambda: SLICE_MC_DEG.copy())
    slice_mc: np.ndarray | None = None  # (M, C) f cos
    slice_mc_stderr: np.ndarray | None = None
    errors: dict[str, str] = field(default_factory=dict)  # model -> error message
    seconds: float = 0.0
    models: tuple[str, ...] = DEFAULT_MODELS
    #: Extra slices (rough stacks): theta_i -> {"fcos": {model: (N, C)}, "mc": (M, C),
    #: "mc_stderr": (M, C)} on ``slice_deg`` / ``slice_mc_deg``.
    extra_slices: dict[float, dict[str, Any]] = field(default_factory=dict)
    #: Lobe-shape metric: theta_i -> {model: relative L1, "mc_noise": its noise floor}.
    lobe: dict[float, dict[str, float]] = field(default_factory=dict)

    @property
    def cls(self) -> str:
        return stack_class(self.stack)

    def abs_error(self, model: str) -> np.ndarray | None:
        if model not in self.albedo or "mc" not in self.albedo:
            return None
        return np.abs(self.albedo[model] - self.albedo["mc"])


def _slice_directions(
    deg: np.ndarray, theta_i_deg: float = SLICE_THETA_I_DEG
) -> tuple[np.ndarray, np.ndarray]:
    ti = math.radians(theta_i_deg)
    t = np.radians(deg)
    wo = np.stack([-np.sin(t), np.zeros_like(t), np.cos(t)], axis=-1)
    wi = np.broadcast_to(np.array([math.sin(ti), 0.0, math.cos(ti)]), wo.shape).copy()
    return wi, wo


def _interfaces(stack: tm_core.Stack) -> list[Any]:
    return [ly for ly in stack.layers if isinstance(ly, (tm_core.Dielectric, tm_core.Conductor))]


def is_rough(stack: tm_core.Stack) -> bool:
    """True if every interface (coats and conductor base) is rough for ``tm_core.mc``.

    Such a stack has no delta (mirror) component, so the Monte Carlo BRDF (which omits delta
    events) is its whole response and the lobe-shape metric :func:`lobe_l1` is meaningful.
    """
    return all(ly.alpha >= SMOOTH_ALPHA for ly in _interfaces(stack))


def _absorbing(medium: Any) -> bool:
    ss = np.atleast_1d(np.asarray(medium.sigma_s, dtype=float))
    sa = np.atleast_1d(np.asarray(medium.sigma_a, dtype=float))
    st = ss + sa
    with np.errstate(divide="ignore", invalid="ignore"):
        ssa = np.where(st > 0, ss / np.where(st > 0, st, 1.0), 1.0)
    return bool(np.any(ssa < ABSORBING_SSA))


def _mirror_base(stack: tm_core.Stack) -> bool:
    from tm_core.kernels.fresnel import fresnel_conductor

    base = stack.layers[-1]
    if not isinstance(base, tm_core.Conductor):
        return False
    n_above = stack.ambient_ior
    for ly in stack.layers[:-1]:
        if isinstance(ly, tm_core.Dielectric):
            n_above = ly.ior
    eta = np.atleast_1d(np.asarray(base.ior, dtype=float)) / n_above
    kappa = np.atleast_1d(np.asarray(base.k, dtype=float)) / n_above
    f0 = np.asarray(fresnel_conductor(np.ones_like(eta), eta, kappa), dtype=float)
    return bool(np.all(f0 >= MIRROR_F0))


def stack_class(stack: tm_core.Stack) -> str:
    """The stack class of the per-class summary, derived from the layers alone.

    The first rule that applies wins:

    1. no coat (dielectric layer) and no medium: ``"bare conductor"``;
    2. no medium absorbs (single-scattering albedo >= ``ABSORBING_SSA`` in every channel, or no
       medium) and the base reflects at least ``MIRROR_F0`` at normal incidence in every
       channel: ``"lossless furnace"``;
    3. two or more coats: ``"two or more coats"``;
    4. an absorbing medium (single-scattering albedo below ``ABSORBING_SSA`` in some channel)
       over a rough base (alpha >= ``SMOOTH_ALPHA``): ``"absorbing medium, rough base"``;
    5. media without a coat: ``"uncoated media, smooth base"`` or ``"uncoated media, rough base"``;
    6. one coat: ``"smooth coat"`` (alpha < ``SMOOTH_ALPHA``) or ``"rough coat"``, followed by
       ``" over media"`` if there are media below it.
    """
    coats = [ly for ly in stack.layers if isinstance(ly, tm_core.Dielectric)]
    media = [ly for ly in stack.layers if isinstance(ly, tm_core.Medium)]
    base = stack.layers[-1]
    rough_base = getattr(base, "alpha", 0.0) >= SMOOTH_ALPHA
    absorbing = any(_absorbing(m) for m in media)
    if not coats and not media:
        return "bare conductor"
    if not absorbing and _mirror_base(stack):
        return "lossless furnace"
    if len(coats) >= 2:
        return "two or more coats"
    if absorbing and rough_base:
        return "absorbing medium, rough base"
    if not coats:
        return "uncoated media, " + ("rough base" if rough_base else "smooth base")
    coat = "smooth coat" if coats[0].alpha < SMOOTH_ALPHA else "rough coat"
    return coat + (" over media" if media else "")


def lobe_l1(
    model_fcos: np.ndarray, mc_fcos: np.ndarray, mc_stderr: np.ndarray
) -> tuple[float, float]:
    """Relative L1 distance of an in-plane f cos slice to the mc slice, and its noise floor.

    Parameters
    ----------
    model_fcos, mc_fcos, mc_stderr : (M, C) arrays on the same outgoing directions.

    Returns
    -------
    (sum |f_model - f_mc| / sum f_mc, sqrt(2/pi) sum s.e. / sum f_mc): the second number is the
    expected value of the first for a model equal to the true BRDF (Gaussian mc noise), the
    floor below which the metric cannot resolve a difference.
    """
    total = float(np.sum(mc_fcos))
    if not total > 0:
        return float("nan"), float("nan")
    return (float(np.sum(np.abs(model_fcos - mc_fcos)) / total),
            float(math.sqrt(2.0 / math.pi) * np.sum(mc_stderr) / total))


class _Work:
    """Maps the progress of one Monte Carlo run onto one overall progress bar."""

    def __init__(self, total: float, progress: Progress | None) -> None:
        self.total = max(total, 1.0)
        self.done = 0.0
        self.progress = progress

    def part(self, weight: float) -> Callable[..., None]:
        start = self.done
        self.done += weight

        def report(done: float, total: float | None = None) -> None:
            fraction = done / total if total else done
            if self.progress is not None:
                self.progress(start + weight * min(max(float(fraction), 0.0), 1.0), self.total)

        return report

    def finish_part(self) -> None:
        if self.progress is not None:
            self.progress(self.done, self.total)


def _work_units(samples: int, brdf_samples: int, slices: bool, rough: bool = False) -> float:
    units = samples * len(THETAS_DEG)
    if slices:
        n_slices = 1 + (len(LOBE_THETAS_DEG) - 1 if rough else 0)
        units += brdf_samples * len(SLICE_MC_DEG) * n_slices
    return float(units)


def _mc_slice(
    stack: tm_core.Stack, theta_i_deg: float, deg: np.ndarray, *, brdf_samples: int,
    seed: int, work: _Work,
) -> tuple[np.ndarray, np.ndarray]:
    """mc f cos(theta_o) and its standard error on the in-plane directions ``deg``, (M, C)."""
    from tm_core import mc

    wi, wo = _slice_directions(deg, theta_i_deg)
    values, errors = [], []
    # One run per direction, each with its own seed, so that neighbouring points of the
    # slice have independent noise (a shared stream would correlate them).
    for j in range(len(wo)):
        est = mc.brdf(
            stack, wi[j], wo[j], n_samples=brdf_samples, seed=seed + j,
            progress=work.part(brdf_samples),
        )
        values.append(np.asarray(est.value, dtype=float).reshape(-1))
        errors.append(np.asarray(est.stderr, dtype=float).reshape(-1))
    work.finish_part()
    return np.stack(values) * wo[:, 2:3], np.stack(errors) * wo[:, 2:3]


def _model_slice(
    stack: tm_core.Stack, model: str, theta_i_deg: float, deg: np.ndarray
) -> np.ndarray:
    wi, wo = _slice_directions(deg, theta_i_deg)
    f = np.asarray(tm_core.brdf(stack, wi, wo, model=model), dtype=float)
    return f * wo[:, 2:3]


def evaluate_stack(
    name: str,
    stack: tm_core.Stack,
    *,
    samples: int,
    brdf_samples: int,
    seed: int,
    thetas_deg: Sequence[float] = THETAS_DEG,
    slices: bool = True,
    work: _Work | None = None,
    models: Sequence[str] = DEFAULT_MODELS,
) -> StackResult:
    """Albedo at ``thetas_deg`` and the in-plane slices for ``models`` and mc.

    Every stack gets the theta_i = 30 deg slice; rough stacks (:func:`is_rough`) also get the
    other ``LOBE_THETAS_DEG`` slices and the lobe-shape metric at every ``LOBE_THETAS_DEG``.
    """
    from tm_core import mc

    t0 = time.perf_counter()
    rough = slices and is_rough(stack)
    work = work or _Work(_work_units(samples, brdf_samples, slices, rough), None)
    thetas = np.asarray(thetas_deg, dtype=float)
    mu = np.cos(np.radians(thetas))
    res = StackResult(name=name, stack=stack, thetas_deg=thetas, models=tuple(models))
    extra = [t for t in LOBE_THETAS_DEG if t != SLICE_THETA_I_DEG] if rough else []
    for t in extra:
        res.extra_slices[t] = {"fcos": {}}
    for model in models:
        try:
            res.albedo[model] = np.asarray(tm_core.albedo(stack, mu, model=model), dtype=float)
            if slices:
                res.slice_fcos[model] = _model_slice(stack, model, SLICE_THETA_I_DEG, res.slice_deg)
                for t in extra:
                    res.extra_slices[t]["fcos"][model] = _model_slice(
                        stack, model, t, res.slice_deg
                    )
        except (ValueError, TypeError, ArithmeticError) as e:  # report it, do not hide it
            res.errors[model] = f"{type(e).__name__}: {e}"
            res.albedo.pop(model, None)
            res.slice_fcos.pop(model, None)
            for t in extra:
                res.extra_slices[t]["fcos"].pop(model, None)
    est = mc.albedo(stack, mu, n_samples=samples, seed=seed, progress=work.part(samples * len(mu)))
    work.finish_part()
    res.albedo["mc"] = np.asarray(est.value, dtype=float)
    res.mc_stderr = np.asarray(est.stderr, dtype=float)
    if slices:
        res.slice_mc, res.slice_mc_stderr = _mc_slice(
            stack, SLICE_THETA_I_DEG, res.slice_mc_deg, brdf_samples=brdf_samples,
            seed=seed + 1, work=work,
        )
        for k, t in enumerate(extra):
            mc_f, mc_se = _mc_slice(
                stack, t, res.slice_mc_deg, brdf_samples=brdf_samples,
                seed=seed + 1 + (k + 1) * 1000, work=work,
            )
            res.extra_slices[t]["mc"], res.extra_slices[t]["mc_stderr"] = mc_f, mc_se
    if rough:
        on_grid = np.isin(res.slice_deg, res.slice_mc_deg)
        for t in LOBE_THETAS_DEG:
            if t == SLICE_THETA_I_DEG:
                fcos, mc_f, mc_se = res.slice_fcos, res.slice_mc, res.slice_mc_stderr
            else:
                d = res.extra_slices[t]
                fcos, mc_f, mc_se = d["fcos"], d["mc"], d["mc_stderr"]
            entry: dict[str, float] = {}
            for model, f in fcos.items():
                entry[model], entry["mc_noise"] = lobe_l1(f[on_grid], mc_f, mc_se)
            if not fcos:
                entry["mc_noise"] = lobe_l1(mc_f, mc_f, mc_se)[1]
            res.lobe[t] = entry
    res.seconds = time.perf_counter() - t0
    return res


def fig1_stack(g: float, sigma_s: float = 0.755) -> tm_core.Stack:
    """Fig. 1 of the paper: air over a unit-depth non-absorbing HG medium over smooth gold."""
    from tm_core.presets import PRESETS

    n, k = PRESETS["gold"]
    return tm_core.Stack(
        layers=(
            tm_core.Medium(thickness=1.0, sigma_s=sigma_s, sigma_a=0.0, g=g),
            tm_core.Conductor(ior=n, k=k, alpha=0.0),
        ),
        ambient_ior=1.0,
        name=f"fig1_g{g:g}",
    )


def summarize(
    results: Sequence[StackResult], models: Sequence[str] = DEFAULT_MODELS
) -> dict[str, Any]:
    """Max and mean absolute albedo error of each analytic model against mc over the suite.

    Also counts how many values lie within 3 mc standard errors and names the worst case.
    """
    out: dict[str, Any] = {}
    for model in models:
        errs, within, worst = [], 0, None
        for r in results:
            e = r.abs_error(model)
            if e is None:
                continue
            errs.append(e.ravel())
            if r.mc_stderr is not None:
                within += int(np.sum(e <= 3 * r.mc_stderr))
            i, c = np.unravel_index(int(np.argmax(e)), e.shape)
            if worst is None or e[i, c] > worst["abs_error"]:
                worst = {
                    "stack": r.name,
                    "theta_deg": float(r.thetas_deg[i]),
                    "channel": CHANNELS[c] if e.shape[-1] == 3 else int(c),
                    "abs_error": float(e[i, c]),
                }
        if errs:
            flat = np.concatenate(errs)
            same_angles = len({tuple(r.thetas_deg) for r in results}) == 1
            by_theta = (
                np.stack([r.abs_error(model) for r in results if r.abs_error(model) is not None])
                .mean(axis=(0, 2))
                .tolist()
                if same_angles
                else None
            )
            out[model] = {
                "max_abs_error": float(flat.max()),
                "mean_abs_error": float(flat.mean()),
                "n_values": int(flat.size),
                "within_3_stderr": within,
                "worst": worst,
                "mean_abs_error_by_theta": by_theta,
            }
        else:
            out[model] = {"max_abs_error": None, "mean_abs_error": None, "n_values": 0}
    se = [r.mc_stderr for r in results if r.mc_stderr is not None]
    out["mc_max_stderr"] = float(max(s.max() for s in se)) if se else None
    return out


def _error_stats(results: Sequence[StackResult], model: str) -> dict[str, Any]:
    errs, within = [], 0
    for r in results:
        e = r.abs_error(model)
        if e is None:
            continue
        errs.append(e.ravel())
        if r.mc_stderr is not None:
            within += int(np.sum(e <= 3 * r.mc_stderr))
    if not errs:
        return {"mean_abs_error": None, "max_abs_error": None, "n_values": 0, "within_3_stderr": 0}
    flat = np.concatenate(errs)
    return {
        "mean_abs_error": float(flat.mean()),
        "max_abs_error": float(flat.max()),
        "n_values": int(flat.size),
        "within_3_stderr": within,
    }


def summarize_classes(
    results: Sequence[StackResult], models: Sequence[str] = DEFAULT_MODELS
) -> dict[str, Any]:
    """Mean and max absolute albedo error per stack class (:func:`stack_class`) and overall.

    Returns ``{class: {"stacks": [names], model: {"mean_abs_error", "max_abs_error",
    "n_values", "within_3_stderr"}}}`` in order of first appearance, then ``"all"``.
    """
    groups: dict[str, list[StackResult]] = {}
    for r in results:
        groups.setdefault(stack_class(r.stack), []).append(r)
    groups["all"] = list(results)
    return {
        cls: {"stacks": [r.name for r in rs], **{m: _error_stats(rs, m) for m in models}}
        for cls, rs in groups.items()
    }


def summarize_lobes(
    results: Sequence[StackResult], models: Sequence[str] = DEFAULT_MODELS
) -> dict[str, Any]:
    """Mean lobe-shape error (:func:`lobe_l1`) over the rough stacks, per model and theta_i.

    Returns ``{"stacks": [names], "theta_i_deg": [...], model: [mean per theta_i],
    "mc_noise": [mean noise floor per theta_i]}``.
    """
    rough = [r for r in results if r.lobe]
    out: dict[str, Any] = {"stacks": [r.name for r in rough], "theta_i_deg": list(LOBE_THETAS_DEG)}
    for key in (*models, "mc_noise"):
        vals = []
        for t in LOBE_THETAS_DEG:
            v = [r.lobe[t][key] for r in rough if key in r.lobe.get(t, {})]
            vals.append(float(np.mean(v)) if v else None)
        out[key] = vals
    return out


# --------------------------------------------------------------------------- output


def _atomic_write(path: Path, data: bytes) -> None:
    """Temporary file in the same directory, then rename (``usd_export.write_atomic``)."""
    from usd_export import write_atomic

    write_atomic(path, data)


def _save_figure(fig: Any, path: Path) -> None:
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    _atomic_write(path, buf.getvalue())


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _legend_handles(plt: Any, models: Sequence[str], with_channels: bool = True) -> list[Any]:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="k", ls=_LS.get(m, ":"), label=m) for m in models]
    handles.append(Line2D([], [], color="k", ls="none", marker="o", ms=4, label="mc (+-1 s.e.)"))
    if with_channels:
        handles += [
            Line2D([], [], color=c, lw=4, label=f"channel {n}") for c, n in zip(_COLORS, CHANNELS)
        ]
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
        if mc is not None:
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


def _plot_stack(res: StackResult, path: Path) -> None:
    plt = _pyplot()
    n_panels = 2 + len(res.extra_slices)
    fig, axes = plt.subplots(1, n_panels, figsize=(5.5 * n_panels, 4.2))
    _plot_albedo(axes[0], res, res.models)
    axes[0].set_title(f"{res.name}: albedo")
    slices = [(SLICE_THETA_I_DEG, res.slice_fcos, res.slice_mc, res.slice_mc_stderr)]
    slices += [(t, d["fcos"], d.get("mc"), d.get("mc_stderr")) for t, d in res.extra_slices.items()]
    for ax, (t, fcos, mc_f, mc_se) in zip(axes[1:], slices):
        _plot_slice(ax, res.slice_deg, fcos, res.slice_mc_deg, mc_f, mc_se, res.models)
        title = f"in-plane slice, theta_i = {t:g} deg"
        if t in res.lobe:
            title += "\nrel. L1: " + ", ".join(
                f"{m} {res.lobe[t][m]:.3f}" for m in res.models if m in res.lobe[t]
            ) + f" (noise {res.lobe[t]['mc_noise']:.3f})"
        ax.set_title(title, fontsize=9)
    axes[1].legend(handles=_legend_handles(plt, res.models), fontsize=7, loc="lower center",
                   ncol=2)
    fig.tight_layout()
    _save_figure(fig, path)


def _plot_fig1(
    results: dict[float, StackResult], sweep: dict[str, Any], dir_: Path, models: Sequence[str]
) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for col, g in enumerate(sorted(results, reverse=True)):
        res = results[g]
        _plot_albedo(axes[0, col], res, models)
        axes[0, col].set_title(f"Fig. 1 stack, g = {g:g}: albedo")
        _plot_slice(axes[1, col], res.slice_deg, res.slice_fcos, res.slice_mc_deg, res.slice_mc,
                    res.slice_mc_stderr, models)
        axes[1, col].set_title(f"g = {g:g}: slice at theta_i = {SLICE_THETA_I_DEG:g} deg")
    axes[0, 0].legend(handles=_legend_handles(plt, models), fontsize=7, loc="lower left", ncol=2)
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


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.{digits}f}"


def _stack_table(res: StackResult) -> str:
    models = res.models
    lines = [
        "| theta | ch | " + " | ".join(models) + " | mc +- s.e. | "
        + " | ".join(f"abs err {m}" for m in models) + " |",
        "|---:|:-:|" + "---:|" * (2 * len(models) + 1),
    ]
    n_c = res.albedo["mc"].shape[-1]
    errs = {m: res.abs_error(m) for m in models}
    for i, t in enumerate(res.thetas_deg):
        for c in range(n_c):
            ch = CHANNELS[c] if n_c == 3 else str(c)
            vals = [_fmt(res.albedo[m][i, c] if m in res.albedo else None) for m in models]
            mc = f"{res.albedo['mc'][i, c]:.4f} +- {res.mc_stderr[i, c]:.4f}"
            es = [_fmt(None if errs[m] is None else errs[m][i, c]) for m in models]
            lines.append(f"| {t:g} | {ch} | " + " | ".join(vals) + f" | {mc} | "
                         + " | ".join(es) + " |")
    return "\n".join(lines)


def _describe(stack: tm_core.Stack) -> str:
    parts = []
    for layer in stack.layers:
        if isinstance(layer, tm_core.Dielectric):
            parts.append(f"dielectric n {layer.ior:g}, alpha {layer.alpha:g}")
        elif isinstance(layer, tm_core.Medium):
            parts.append(
                f"medium d {layer.thickness:g}, sigma_s {_spectral(layer.sigma_s)}, "
                f"sigma_a {_spectral(layer.sigma_a)}, g {layer.g:g}"
            )
        elif isinstance(layer, tm_core.Conductor):
            parts.append(
                f"conductor n {_spectral(layer.ior)}, k {_spectral(layer.k)}, alpha {layer.alpha:g}"
            )
        else:
            parts.append(f"diffuse albedo {_spectral(layer.albedo)}")
    return " / ".join(parts)


def _spectral(v: Any) -> str:
    vals = tuple(np.atleast_1d(v).tolist())
    if len(set(vals)) == 1:
        return f"{vals[0]:g}"
    return "(" + ", ".join(f"{x:g}" for x in vals) + ")"


def _result_json(res: StackResult) -> dict[str, Any]:
    return {
        "name": res.name,
        "theta_deg": res.thetas_deg.tolist(),
        "albedo": {m: v.tolist() for m, v in res.albedo.items()},
        "mc_stderr": None if res.mc_stderr is None else res.mc_stderr.tolist(),
        "slice": {
            "theta_i_deg": SLICE_THETA_I_DEG,
            "theta_o_deg": res.slice_deg.tolist(),
            "fcos": {m: v.tolist() for m, v in res.slice_fcos.items()},
            "mc_theta_o_deg": res.slice_mc_deg.tolist(),
            "mc_fcos": None if res.slice_mc is None else res.slice_mc.tolist(),
            "mc_fcos_stderr": None if res.slice_mc_stderr is None else res.slice_mc_stderr.tolist(),
        },
        "extra_slices": {
            f"theta_i={t:g}": {
                "theta_i_deg": t,
                "theta_o_deg": res.slice_deg.tolist(),
                "fcos": {m: v.tolist() for m, v in d["fcos"].items()},
                "mc_theta_o_deg": res.slice_mc_deg.tolist(),
                "mc_fcos": d["mc"].tolist() if "mc" in d else None,
                "mc_fcos_stderr": d["mc_stderr"].tolist() if "mc_stderr" in d else None,
            }
            for t, d in res.extra_slices.items()
        },
        "class": stack_class(res.stack),
        "rough": is_rough(res.stack),
        "lobe_l1": {f"theta_i={t:g}": v for t, v in res.lobe.items()},
        "errors": res.errors,
        "seconds": res.seconds,
    }


def _markdown(
    results: Sequence[StackResult],
    fig1: dict[float, StackResult],
    sweep: dict[str, Any],
    summary: dict[str, Any],
    meta: dict[str, Any],
) -> str:
    models = tuple(meta["models"])
    out = [
        "# layertm validation report",
        "",
        f"Generated {meta['date']} by `{meta['command']}` in {meta['seconds']:.1f} s wall-clock "
        f"({meta['cpu_seconds']:.1f} s CPU of this process; Monte Carlo: {meta['samples']} walks "
        f"per albedo angle, {meta['brdf_samples']} per BRDF direction, seed {meta['seed']}).",
        "",
        "Directional albedo of " + ", ".join(models) + " against "
        "the Monte Carlo random-walk reference (mc, mean +- one standard error). tm6 is the "
        "six-flux transfer-matrix model, belcour Belcour 2018, tmx the improved transfer-matrix "
        "model (docs/tmx.md). Errors are absolute, per channel. No tolerance is applied: this "
        "report states what it measures.",
        "",
        "## Summary over the suite",
        "",
        f"{len(results)} stacks x {len(THETAS_DEG)} angles "
        f"({', '.join(f'{t:g}' for t in THETAS_DEG)} deg) x 3 channels.",
        "",
        "| model | max abs error | mean abs error | within 3 s.e. of mc | worst case |",
        "|---|---:|---:|---:|---|",
    ]
    for model in models:
        s = summary[model]
        if not s.get("n_values"):
            out.append(f"| {model} | n/a | n/a | n/a | model failed on every stack |")
            continue
        w = s["worst"]
        out.append(
            f"| {model} | {s['max_abs_error']:.4f} | {s['mean_abs_error']:.4f} | "
            f"{s['within_3_stderr']}/{s['n_values']} | {w['stack']}, {w['theta_deg']:g} deg, "
            f"{w['channel']} |"
        )
    if results and all(summary[m].get("mean_abs_error_by_theta") for m in models):
        thetas = results[0].thetas_deg
        out += [
            "",
            "Mean absolute error by incidence angle (over stacks and channels):",
            "",
            "| model | " + " | ".join(f"{t:g} deg" for t in thetas) + " |",
            "|---|" + "---:|" * len(thetas),
        ]
        for model in models:
            vals = summary[model]["mean_abs_error_by_theta"]
            out.append(f"| {model} | " + " | ".join(f"{v:.4f}" for v in vals) + " |")
    out += [
        "",
        f"Largest mc standard error in the suite: {_fmt(summary['mc_max_stderr'])}.",
        "",
        "## Per stack class",
        "",
        "Classes come from the layers (`service.report.stack_class`, first rule that applies): "
        "no coat and no medium = bare conductor; no absorbing medium (single-scattering albedo "
        f">= {ABSORBING_SSA:g} in every channel) over a base reflecting >= {MIRROR_F0:g} = "
        "lossless furnace; two or more dielectric coats; an absorbing medium over a rough base; "
        "media without a coat over a smooth or rough base; otherwise one smooth or rough coat "
        f"(without media, or over media). Rough means GGX alpha >= {SMOOTH_ALPHA:g} (mc's delta "
        "threshold). Cells: mean / max absolute albedo error, and the share of values within "
        "3 mc standard errors.",
        "",
        "| class | stacks | " + " | ".join(f"{m} mean / max | {m} within 3 s.e." for m in models)
        + " |",
        "|---|---|" + "---:|---:|" * len(models),
    ]
    for cls, entry in summary["classes"].items():
        cells = []
        for m in models:
            e = entry[m]
            if not e["n_values"]:
                cells += ["n/a", "n/a"]
                continue
            cells += [f"{e['mean_abs_error']:.4f} / {e['max_abs_error']:.4f}",
                      f"{e['within_3_stderr']}/{e['n_values']} "
                      f"({100.0 * e['within_3_stderr'] / e['n_values']:.0f} %)"]
        label = f"**{cls}**" if cls == "all" else cls
        names = f"{len(entry['stacks'])}" if cls == "all" else ", ".join(entry["stacks"])
        out.append(f"| {label} | {names} | " + " | ".join(cells) + " |")
    lobes = summary["lobes"]
    out += [
        "",
        "## Lobe shapes",
        "",
        "In-plane f cos(theta_o) relative L1 error against mc, sum |f_model - f_mc| / sum f_mc "
        f"over theta_o = {SLICE_MC_DEG[0]:g} .. {SLICE_MC_DEG[-1]:g} deg in steps of "
        f"{SLICE_MC_DEG[1] - SLICE_MC_DEG[0]:g} deg and the 3 channels, on the rough stacks "
        f"(every interface alpha >= {SMOOTH_ALPHA:g}: no delta component, which the mc BRDF "
        "omits). mc noise = sqrt(2/pi) sum s.e. / sum f_mc, the value an exact model would "
        f"score on average ({meta['brdf_samples']} walks per direction): differences below it "
        "are not resolved.",
        "",
    ]
    if not lobes["stacks"]:
        out.append("No rough stack in this run.")
    else:
        head = [f"{m} {t:g} deg" for t in LOBE_THETAS_DEG for m in (*models, "mc noise")]
        out += ["| stack | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
        for r in results:
            if not r.lobe:
                continue
            cells = [_fmt(r.lobe[t].get(m), 3) for t in LOBE_THETAS_DEG
                     for m in (*models, "mc_noise")]
            out.append(f"| {r.name} | " + " | ".join(cells) + " |")
        cells = [_fmt(lobes[m][k], 3) for k, _ in enumerate(LOBE_THETAS_DEG)
                 for m in (*models, "mc_noise")]
        out.append("| **mean** | " + " | ".join(cells) + " |")
    out += [
        "",
        "## Per stack",
        "",
        "| stack | class | " + " | ".join(f"max / mean {m}" for m in models) + " |",
        "|---|---|" + "---:|" * len(models),
    ]
    for r in results:
        cells = []
        for m in models:
            e = r.abs_error(m)
            cells.append("n/a" if e is None else f"{float(e.max()):.4f} / {float(e.mean()):.4f}")
        out.append(f"| [{r.name}](#{r.name.lower()}) | {stack_class(r.stack)} | "
                   + " | ".join(cells) + " |")
    out += [
        "",
        "## Fig. 1 experiment",
        "",
        "Air over a unit-depth non-absorbing medium (sigma_s = 0.755, HG g = 0.9 and g = 0) over "
        "smooth gold (preset), no top interface: albedo and in-plane slices, all models.",
        "",
        "![Fig. 1](fig1.png)",
        "",
        "Albedo at normal incidence (channel mean) as volume scattering grows:",
        "",
        "![sigma_s sweep](fig1_sigma_s.png)",
        "",
        "| sigma_s | g | " + " | ".join(models) + " | mc +- s.e. |",
        "|---:|---:|" + "---:|" * (len(models) + 1),
    ]
    for g in (0.9, 0.0):
        data = sweep[f"g={g:g}"]
        for i, s in enumerate(sweep["sigma_s"]):
            vals = [_fmt(float(np.mean(data[m][i])) if m in data else None) for m in models]
            mc = float(np.mean(data["mc"][i]))
            se = float(np.mean(data["mc_stderr"][i]))
            out.append(f"| {s:g} | {g:g} | " + " | ".join(vals) + f" | {mc:.4f} +- {se:.4f} |")
    for g in sorted(fig1, reverse=True):
        out += ["", f"### Fig. 1 stack, g = {g:g}", "", _stack_table(fig1[g])]
    out += ["", "## Stacks", ""]
    for r in results:
        out += [
            f"### {r.name}",
            "",
            f"{_describe(r.stack)} (class: {stack_class(r.stack)})",
            "",
            f"![{r.name}]({r.name}.png)",
            "",
            _stack_table(r),
            "",
        ]
        for model, msg in r.errors.items():
            out += [f"**{model} failed on this stack:** `{msg}`", ""]
    out += [
        "## Notes",
        "",
        "* In-plane slices: wo = (-sin t, 0, cos t), t > 0 on the mirror side. Smooth (delta) "
        "reflections appear in the analytic models as very narrow lobes (clipped at the top of "
        "the plots); the mc BRDF estimate contains only the non-delta part, so near the mirror "
        "direction of smooth stacks the curves differ by construction. mc slice points use "
        "independent seeds. Rough stacks also get a theta_i = 60 deg slice (third panel).",
        f"* Monte Carlo: seed {meta['seed']}; rerunning with the same arguments reproduces every "
        "number.",
        "",
    ]
    return "\n".join(out)


def run_validation(
    stacks: Sequence[tuple[str, tm_core.Stack]],
    out_dir: str | Path,
    *,
    samples: int,
    brdf_samples: int,
    seed: int = 0,
    progress: Progress | None = None,
    command: str = "layertm validate",
    models: Sequence[str] = DEFAULT_MODELS,
) -> dict[str, Any]:
    """Evaluate ``stacks`` and the Fig. 1 experiment and write the report into ``out_dir``.

    ``models`` are the analytic models compared with mc (names of ``tm_core.api.MODELS``).
    Returns the summary (as in ``results.json["summary"]``) with ``"seconds"`` and the paths.
    """
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    models = tuple(models)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sweep_units = samples * len(FIG1_SIGMA_S) * 2
    units = sum(_work_units(samples, brdf_samples, True, is_rough(st)) for _, st in stacks)
    units += 2 * _work_units(samples, brdf_samples, True, False)
    work = _Work(units + sweep_units, progress)

    results = [
        evaluate_stack(
            name, stack, samples=samples, brdf_samples=brdf_samples, seed=seed, work=work,
            models=models,
        )
        for name, stack in stacks
    ]
    fig1 = {
        g: evaluate_stack(
            f"fig1_g{g:g}", fig1_stack(g), samples=samples, brdf_samples=brdf_samples, seed=seed,
            work=work, models=models,
        )
        for g in (0.9, 0.0)
    }
    sweep: dict[str, Any] = {"sigma_s": list(FIG1_SIGMA_S)}
    for g in (0.9, 0.0):
        data: dict[str, list[Any]] = {m: [] for m in (*models, "mc", "mc_stderr")}
        for s in FIG1_SIGMA_S:
            r = evaluate_stack(
                f"fig1_g{g:g}_s{s:g}", fig1_stack(g, s), samples=samples, brdf_samples=0,
                seed=seed, thetas_deg=(0.0,), slices=False, work=_Work(1, None), models=models,
            )
            work.part(samples)(1.0)
            for model in (*models, "mc"):
                if model in r.albedo:
                    data[model].append(r.albedo[model][0].tolist())
            data["mc_stderr"].append(r.mc_stderr[0].tolist())
        sweep[f"g={g:g}"] = {k: np.asarray(v) for k, v in data.items() if v}

    summary = summarize(results, models)
    summary["classes"] = summarize_classes(results, models)
    summary["lobes"] = summarize_lobes(results, models)
    for r in results:
        _plot_stack(r, out / f"{r.name}.png")
    _plot_fig1(fig1, sweep, out, models)
    seconds = time.perf_counter() - t0
    meta = {
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "command": command,
        "seconds": seconds,
        "cpu_seconds": time.process_time() - cpu0,
        "samples": samples,
        "brdf_samples": brdf_samples,
        "seed": seed,
        "models": list(models),
    }
    doc = {
        "meta": meta,
        "summary": summary,
        "stacks": [_result_json(r) for r in results],
        "fig1": {f"g={g:g}": _result_json(r) for g, r in fig1.items()},
        "fig1_sigma_s_sweep": {
            k: (v if k == "sigma_s" else {m: np.asarray(a).tolist() for m, a in v.items()})
            for k, v in sweep.items()
        },
    }
    _atomic_write(out / "results.json", (json.dumps(doc, indent=1) + "\n").encode())
    _atomic_write(out / "report.md", _markdown(results, fig1, sweep, summary, meta).encode())
    if progress is not None:
        progress(1.0)
    return {**summary, "seconds": seconds, "cpu_seconds": meta["cpu_seconds"],
            "report": str(out / "report.md")}
