"""The report's measurements of one stack: albedo and in-plane slices, every model and mc.

:func:`evaluate_stack` fills a :class:`StackResult`; :func:`fig1_sweep` runs the sigma_s sweep
of the Fig. 1 experiment. :class:`Work` maps the progress of every Monte Carlo run onto one
overall progress bar.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import tm_core
from service.validation.metrics import lobe_l1
from service.validation.reference import mc_slice_per_direction
from service.validation.stacks import fig1_stack, in_plane_directions, is_rough, stack_class

__all__ = [
    "DEFAULT_MODELS",
    "FIG1_SIGMA_S",
    "LOBE_THETAS_DEG",
    "SLICE_DEG",
    "SLICE_MC_DEG",
    "SLICE_THETA_I_DEG",
    "THETAS_DEG",
    "StackResult",
    "Work",
    "evaluate_stack",
    "fig1_sweep",
    "work_units",
]

THETAS_DEG: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0)
#: Analytic models compared with mc by default (``layertm validate --models``).
DEFAULT_MODELS: tuple[str, ...] = ("tm6", "belcour", "tmx")
#: Incidence angle of the slice every stack has.
SLICE_THETA_I_DEG = 30.0
#: Incidence angles of the lobe-shape metric (rough stacks only).
LOBE_THETAS_DEG: tuple[float, ...] = (30.0, 60.0)
SLICE_DEG = np.arange(-85.0, 85.5, 1.0)  # analytic models
SLICE_MC_DEG = np.arange(-85.0, 85.5, 5.0)  # Monte Carlo (each point costs a run)
FIG1_SIGMA_S = (0.0, 0.25, 0.5, 0.755, 1.0, 1.5, 2.0, 3.0)

#: ``progress(done, total)`` of the whole validation.
Progress = Callable[..., None]


@dataclass
class StackResult:
    """Everything the report shows for one stack. Arrays have a trailing channel axis."""

    name: str
    stack: tm_core.Stack
    thetas_deg: np.ndarray
    albedo: dict[str, np.ndarray] = field(default_factory=dict)  # model or "mc" -> (T, C)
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
        """The stack's class (:func:`service.validation.stacks.stack_class`)."""
        return stack_class(self.stack)

    def abs_error(self, model: str) -> np.ndarray | None:
        """|albedo - mc|, (T, C), or None if the model or mc has no albedo."""
        if model not in self.albedo or "mc" not in self.albedo:
            return None
        return np.abs(self.albedo[model] - self.albedo["mc"])


class Work:
    """Maps the progress of many Monte Carlo runs onto one overall progress bar.

    ``total`` is the whole validation's work in walks (:func:`work_units` per stack); each run
    takes a :meth:`part` of it, whose callback reports the run's own progress within that part.
    """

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


def work_units(samples: int, brdf_samples: int, slices: bool, rough: bool = False) -> float:
    """Walks of one :func:`evaluate_stack` call (for :class:`Work`)."""
    units = samples * len(THETAS_DEG)
    if slices:
        n_slices = 1 + (len(LOBE_THETAS_DEG) - 1 if rough else 0)
        units += brdf_samples * len(SLICE_MC_DEG) * n_slices
    return float(units)


def _model_slice(
    stack: tm_core.Stack, model: str, theta_i_deg: float, deg: np.ndarray
) -> np.ndarray:
    wi, wo = in_plane_directions(deg, theta_i_deg)
    f = np.asarray(tm_core.brdf(stack, wi, wo, model=model), dtype=float)
    return f * wo[:, 2:3]


def _analytic_side(res: StackResult, mu: np.ndarray, slices: bool, extra: list[float]) -> None:
    """Each model's albedo and slices; a model that raises is recorded in ``res.errors``."""
    for model in res.models:
        try:
            res.albedo[model] = np.asarray(tm_core.albedo(res.stack, mu, model=model), dtype=float)
            if slices:
                res.slice_fcos[model] = _model_slice(
                    res.stack, model, SLICE_THETA_I_DEG, res.slice_deg
                )
                for t in extra:
                    res.extra_slices[t]["fcos"][model] = _model_slice(
                        res.stack, model, t, res.slice_deg
                    )
        except (ValueError, TypeError, ArithmeticError) as e:  # report it, do not hide it
            res.errors[model] = f"{type(e).__name__}: {e}"
            res.albedo.pop(model, None)
            res.slice_fcos.pop(model, None)
            for t in extra:
                res.extra_slices[t]["fcos"].pop(model, None)


def _mc_side(
    res: StackResult, mu: np.ndarray, *, samples: int, brdf_samples: int, seed: int,
    slices: bool, extra: list[float], work: Work,
) -> None:
    """mc albedo (seed ``seed``) and slices: the 30 deg one from ``seed + 1``, the extra
    slice k (0-based) from ``seed + 1 + (k + 1) * 1000``."""
    from tm_core import mc

    est = mc.albedo(res.stack, mu, n_samples=samples, seed=seed,
                    progress=work.part(samples * len(mu)))
    work.finish_part()
    res.albedo["mc"] = np.asarray(est.value, dtype=float)
    res.mc_stderr = np.asarray(est.stderr, dtype=float)
    if not slices:
        return
    res.slice_mc, res.slice_mc_stderr = mc_slice_per_direction(
        res.stack, SLICE_THETA_I_DEG, res.slice_mc_deg, samples=brdf_samples, seed=seed + 1,
        part=work.part, finish=work.finish_part,
    )
    for k, t in enumerate(extra):
        mc_f, mc_se = mc_slice_per_direction(
            res.stack, t, res.slice_mc_deg, samples=brdf_samples,
            seed=seed + 1 + (k + 1) * 1000, part=work.part, finish=work.finish_part,
        )
        res.extra_slices[t]["mc"], res.extra_slices[t]["mc_stderr"] = mc_f, mc_se


def _lobe_metrics(res: StackResult) -> None:
    """:func:`lobe_l1` of every model at every ``LOBE_THETAS_DEG`` on the mc grid."""
    on_grid = np.isin(res.slice_deg, res.slice_mc_deg)
    for t in LOBE_THETAS_DEG:
        if t == SLICE_THETA_I_DEG:
            fcos, mc_f, mc_se = res.slice_fcos, res.slice_mc, res.slice_mc_stderr
        else:
            d = res.extra_slices[t]
            fcos, mc_f, mc_se = d["fcos"], d["mc"], d["mc_stderr"]
        assert mc_f is not None and mc_se is not None  # the slices were computed
        entry: dict[str, float] = {}
        for model, f in fcos.items():
            entry[model], entry["mc_noise"] = lobe_l1(f[on_grid], mc_f, mc_se)
        if not fcos:
            entry["mc_noise"] = lobe_l1(mc_f, mc_f, mc_se)[1]
        res.lobe[t] = entry


def evaluate_stack(
    name: str,
    stack: tm_core.Stack,
    *,
    samples: int,
    brdf_samples: int,
    seed: int,
    thetas_deg: Sequence[float] = THETAS_DEG,
    slices: bool = True,
    work: Work | None = None,
    models: Sequence[str] = DEFAULT_MODELS,
) -> StackResult:
    """Albedo at ``thetas_deg`` and the in-plane slices for ``models`` and mc.

    Every stack gets the theta_i = 30 deg slice; rough stacks (:func:`is_rough`) also get the
    other ``LOBE_THETAS_DEG`` slices and the lobe-shape metric at every ``LOBE_THETAS_DEG``.
    ``slices=False`` computes the albedo only.
    """
    t0 = time.perf_counter()
    rough = slices and is_rough(stack)
    work = work or Work(work_units(samples, brdf_samples, slices, rough), None)
    thetas = np.asarray(thetas_deg, dtype=float)
    mu = np.cos(np.radians(thetas))
    res = StackResult(name=name, stack=stack, thetas_deg=thetas, models=tuple(models))
    extra = [t for t in LOBE_THETAS_DEG if t != SLICE_THETA_I_DEG] if rough else []
    for t in extra:
        res.extra_slices[t] = {"fcos": {}}
    _analytic_side(res, mu, slices, extra)
    _mc_side(res, mu, samples=samples, brdf_samples=brdf_samples, seed=seed, slices=slices,
             extra=extra, work=work)
    if rough:
        _lobe_metrics(res)
    res.seconds = time.perf_counter() - t0
    return res


def fig1_sweep(
    models: Sequence[str], *, samples: int, seed: int, work: Work
) -> dict[str, Any]:
    """Albedo at normal incidence of the Fig. 1 stacks for every ``FIG1_SIGMA_S``, g = 0.9, 0.

    Returns ``{"sigma_s": [...], "g=0.9": {model or "mc" or "mc_stderr": (S, C)}, "g=0":
    {...}}``; a model that failed on some sigma_s has fewer rows, one that failed on all none.
    """
    sweep: dict[str, Any] = {"sigma_s": list(FIG1_SIGMA_S)}
    for g in (0.9, 0.0):
        data: dict[str, list[Any]] = {m: [] for m in (*models, "mc", "mc_stderr")}
        for s in FIG1_SIGMA_S:
            r = evaluate_stack(
                f"fig1_g{g:g}_s{s:g}", fig1_stack(g, s), samples=samples, brdf_samples=0,
                seed=seed, thetas_deg=(0.0,), slices=False, work=Work(1, None), models=models,
            )
            work.part(samples)(1.0)
            for model in (*models, "mc"):
                if model in r.albedo:
                    data[model].append(r.albedo[model][0].tolist())
            assert r.mc_stderr is not None
            data["mc_stderr"].append(r.mc_stderr[0].tolist())
        sweep[f"g={g:g}"] = {k: np.asarray(v) for k, v in data.items() if v}
    return sweep
