"""The accuracy study: analytic models against cached Monte Carlo on the suite and random stacks.

Where ``layertm validate`` (:mod:`service.report`) measures a handful of stacks with fresh Monte
Carlo runs and writes a report, the study measures many stacks against a long-lived cache of
high-sample reference values, so that re-running the model side takes seconds:

* stacks (:func:`study_stacks`): the validation suite, then ``n_random`` draws of
  :func:`service.validation.stacks.random_stack`; stack ``i`` of that list has the albedo seed
  ``1000 + i`` and the slice seed ``5000 + 10 i + int(theta_i)``;
* references (:func:`albedo_jobs`, :func:`slice_jobs`, :func:`complete_references`): mc albedo at
  ``thetas_deg`` for every stack, and mc in-plane slices f cos(theta_o) at ``lobe_thetas_deg``
  for the rough suite stacks, in two :class:`~service.validation.reference.McCache` files under
  ``cache_dir``. :func:`complete_references` computes what the caches lack (the script calls it
  before any comparison); the comparisons read the caches and skip what is missing;
* comparisons: :func:`albedo_rows` / :func:`summarize_rows` (absolute albedo error per
  structure class, :func:`~service.validation.stacks.structure_class`), :func:`lobe_study`
  (relative L1 distance of in-plane f cos(theta_o) slices, as in the report) and
  :func:`reciprocity_study`;
* :func:`golden_document`: the suite's reference albedos for ``tests/tm_core/test_tmx.py``.

Model variants (:func:`model_variants`) are callables built with ``functools.partial``, passed
to ``tm_core.albedo`` / ``tm_core.brdf`` as ``model=``; nothing is registered or switched
globally.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

import tm_core
from service.validation.metrics import lobe_l1, reciprocity_error, reciprocity_pairs
from service.validation.reference import McCache, McJob, cache_key, fill
from service.validation.stacks import (
    in_plane_directions,
    is_rough,
    load_suite,
    random_stack,
    structure_class,
)
from tm_core.api import LobeModel

__all__ = [
    "GOLDEN_STACKS",
    "StudyConfig",
    "StudyStack",
    "albedo_jobs",
    "albedo_rows",
    "complete_references",
    "golden_document",
    "lobe_study",
    "model_variants",
    "reciprocity_study",
    "slice_jobs",
    "study_stacks",
    "summarize_rows",
]

#: Analytic models of the study by default.
STUDY_MODELS: tuple[str, ...] = ("tm6", "tmx")
#: Suite stacks on which tests/tm_core/test_tmx.py requires tmx to beat tm6 by 3 standard errors.
GOLDEN_STACKS = ("lossless_rough_coat_mirror", "rough_coat_copper", "scattering_absorbing_copper",
                 "fig1_g000", "two_coats_titanium", "thin_medium_aluminium")
#: Order of the groups in the printed table.
GROUP_ORDER = ("ALL", "[suite]", "[random]", "bare", "media (no coat)", "coat only",
               "coated media", "two+ coats")


@dataclass(frozen=True)
class StudyConfig:
    """Everything that determines the study's stacks and reference values.

    The defaults are the study of docs/tmx.md: 70 000 walks per albedo angle (standard error at
    most about 0.0019 for an albedo in [0, 1], whose variance is at most 1/4), 8 000 per slice
    direction. The cache keys contain the angles, walks and seeds, so a smaller configuration
    can share ``cache_dir`` without reading the full study's values.
    """

    thetas_deg: tuple[float, ...] = (0.0, 30.0, 60.0, 75.0, 85.0)
    samples: int = 70_000
    n_random: int = 44
    random_seed: int = 20261213
    lobe_thetas_deg: tuple[float, ...] = (30.0, 60.0)
    lobe_deg: tuple[float, ...] = tuple(np.arange(-85.0, 85.5, 5.0).tolist())
    lobe_samples: int = 8_000
    #: Directory of the two cache files (relative paths are relative to the working directory).
    cache_dir: Path = Path("out") / "tmx"

    @property
    def albedo_cache(self) -> Path:
        return self.cache_dir / "mc_cache.json"

    @property
    def lobe_cache(self) -> Path:
        return self.cache_dir / "mc_lobe_cache.json"

    def albedo_key(self, s: StudyStack) -> str:
        return cache_key(s.stack, f"{self.thetas_deg}|{self.samples}|{1000 + s.idx}")

    def slice_key(self, s: StudyStack, theta_i: float) -> str:
        return cache_key(s.stack, f"lobe|{theta_i}|{list(self.lobe_deg)}|{self.lobe_samples}")


class StudyStack(NamedTuple):
    """Stack ``idx`` of the study (its seeds derive from it); ``source``: ``"suite"`` or
    ``"random"``."""

    idx: int
    source: str
    name: str
    stack: tm_core.Stack


def study_stacks(config: StudyConfig) -> list[StudyStack]:
    """The suite (file stems, sorted), then ``config.n_random`` random stacks ``random<i>``."""
    rng = np.random.default_rng(config.random_seed)
    named = [("suite", n, s) for n, s in load_suite()]
    named += [("random", f"random{i:02d}", random_stack(rng, i)) for i in range(config.n_random)]
    return [StudyStack(i, src, n, s) for i, (src, n, s) in enumerate(named)]


def lobe_stacks(stacks: Iterable[StudyStack]) -> list[StudyStack]:
    """The suite stacks without delta events (:func:`~service.validation.stacks.is_rough`)."""
    return [s for s in stacks if s.source == "suite" and is_rough(s.stack)]


# --------------------------------------------------------------------------- references


def _media_depth(stack: tm_core.Stack) -> float:
    return sum(float(np.max(x.sigma_s)) for x in stack.layers if isinstance(x, tm_core.Medium))


def albedo_jobs(config: StudyConfig, stacks: Iterable[StudyStack]) -> list[McJob]:
    """The mc albedo run of every stack, the most scattering first (so workers finish together)."""
    jobs = [McJob(config.albedo_key(s), s.stack, "albedo", config.thetas_deg, config.samples,
                  1000 + s.idx) for s in stacks]
    jobs.sort(key=lambda j: -_media_depth(j.stack))
    return jobs


def slice_jobs(config: StudyConfig, stacks: Iterable[StudyStack]) -> list[McJob]:
    """The mc slices of the rough suite stacks at every ``config.lobe_thetas_deg``."""
    return [McJob(config.slice_key(s, t), s.stack, "slice", config.lobe_deg, config.lobe_samples,
                  5000 + 10 * s.idx + int(t), theta_i_deg=t)
            for s in lobe_stacks(stacks) for t in config.lobe_thetas_deg]


def complete_references(
    config: StudyConfig, stacks: Sequence[StudyStack], *, albedo: bool = True,
    slices: bool = True, workers: int = 1,
) -> None:
    """Compute the reference values the caches lack (albedo, slices, or both)."""
    if albedo:
        fill(albedo_jobs(config, stacks), McCache(config.albedo_cache), workers, "albedo")
    if slices:
        fill(slice_jobs(config, stacks), McCache(config.lobe_cache), workers, "lobe")


# --------------------------------------------------------------------------- models


def model_variants(
    names: Sequence[str], *, ablate: Sequence[str] = (), enable: Sequence[str] = (),
    n_segment: int | None = None,
) -> dict[str, str | LobeModel]:
    """The study's models by label: a name of ``tm_core.api.MODELS`` or ``"tmx-classes"``.

    ``"tmx-classes"`` is tmx's four flux classes alone (its energies before the ordinates).
    ``ablate`` / ``enable`` name fields of ``tm_core.models.tmx.Features`` to switch off / on in
    both tmx variants, ``n_segment`` sets tmx's ordinates per segment of the Snell invariant;
    the tmx values are then ``functools.partial`` callables. Raises ValueError for an unknown
    model or feature, or an ``n_segment`` this tmx does not take.
    """
    from tm_core.api import MODELS
    from tm_core.models import tmx

    known = {f.name for f in dataclasses.fields(tmx.Features)}
    for name in (*ablate, *enable):
        if name not in known:
            raise ValueError(f"unknown feature {name!r}; known: {sorted(known)}")
    switches = {**dict.fromkeys(ablate, False), **dict.fromkeys(enable, True)}
    options: dict[str, Any] = {"features": dataclasses.replace(tmx.Features(), **switches)}
    if n_segment is not None:
        if "n_segment" not in inspect.signature(tmx.stack_to_lobes).parameters:
            raise ValueError("n_segment: tm_core.models.tmx.stack_to_lobes takes no n_segment")
        options["n_segment"] = n_segment
    out: dict[str, str | LobeModel] = {}
    for name in names:
        if name == "tmx-classes":
            out[name] = functools.partial(tmx.class_lobes, features=options["features"])
        elif name == "tmx" and (switches or n_segment is not None):
            out[name] = functools.partial(tmx.stack_to_lobes, **options)
        elif name in MODELS:
            out[name] = name
        else:
            raise ValueError(f"unknown model {name!r}; known: {[*MODELS, 'tmx-classes']}")
    return out


# --------------------------------------------------------------------------- comparisons


def albedo_rows(
    config: StudyConfig, stacks: Sequence[StudyStack], models: Mapping[str, str | LobeModel]
) -> list[dict[str, Any]]:
    """One row per stack with a cached albedo reference: mc, each model, |model - mc|, (T, C)."""
    cache = McCache(config.albedo_cache)
    mu = np.cos(np.radians(config.thetas_deg))
    rows = []
    for s in stacks:
        ref = cache.get(config.albedo_key(s))
        if ref is None:
            continue
        mc_v, mc_e = np.array(ref["value"]), np.array(ref["stderr"])
        row: dict[str, Any] = {
            "source": s.source, "name": s.name, "class": structure_class(s.stack),
            "stack": repr(s.stack), "thetas_deg": list(config.thetas_deg), "mc": mc_v.tolist(),
            "mc_stderr": mc_e.tolist(),
        }
        for label, model in models.items():
            a = np.asarray(tm_core.albedo(s.stack, mu, model=model), dtype=float)
            row[label] = a.tolist()
            row[f"{label}_abs_err"] = np.abs(a - mc_v).tolist()
        rows.append(row)
    return rows


def summarize_rows(rows: Sequence[dict[str, Any]], models: Iterable[str]) -> dict[str, Any]:
    """Per group (each structure class, ``[suite]``, ``[random]``, ``ALL``): stack count,
    largest mc standard error, each model's mean and max error over stacks, angles and channels,
    and by angle the mean over stacks and channels and the max over both."""
    models = tuple(models)
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r["class"], []).append(r)
        groups.setdefault(f"[{r['source']}]", []).append(r)
        groups.setdefault("ALL", []).append(r)
    out = {}
    for g, rs in groups.items():
        d: dict[str, Any] = {"n_stacks": len(rs),
                             "max_mc_stderr": float(max(np.max(r["mc_stderr"]) for r in rs))}
        for m in models:
            e = np.concatenate([np.ravel(r[f"{m}_abs_err"]) for r in rs])
            d[m] = {"mean": float(e.mean()), "max": float(e.max())}
        for m in models:
            errs = [np.array(r[f"{m}_abs_err"]) for r in rs]  # each (T, C)
            d[f"{m}_mean_by_angle"] = np.mean(np.stack([np.mean(e, axis=-1) for e in errs]),
                                              axis=0).tolist()
            d[f"{m}_max_by_angle"] = np.stack([np.max(e, axis=-1) for e in errs]).max(
                axis=0).tolist()
        out[g] = d
    return out


def lobe_study(
    config: StudyConfig, stacks: Sequence[StudyStack], models: Mapping[str, str | LobeModel]
) -> dict[str, dict[str, float]]:
    """``"<stack>@<theta_i>"`` -> each model's relative L1 distance to the cached mc slice
    (:func:`~service.validation.metrics.lobe_l1`) and ``mc_rel_noise``, the relative standard
    error of the slice's sum (sqrt of the summed squared standard errors over sum |mc|)."""
    cache = McCache(config.lobe_cache)
    deg = np.asarray(config.lobe_deg)
    out = {}
    for s in lobe_stacks(stacks):
        for t in config.lobe_thetas_deg:
            ref = cache.get(config.slice_key(s, t))
            if ref is None:
                continue
            mc_v, mc_e = np.array(ref["value"]), np.array(ref["stderr"])
            wi, wo = in_plane_directions(deg, t)
            d = {}
            for label, model in models.items():
                f = np.asarray(tm_core.brdf(s.stack, wi, wo, model=model)) * wo[:, 2:3]
                d[label] = lobe_l1(f, mc_v, mc_e)[0]
            d["mc_rel_noise"] = float(np.sqrt(np.sum(mc_e**2)) / np.sum(np.abs(mc_v)))
            out[f"{s.name}@{t:g}"] = d
    return out


def reciprocity_study(
    stacks: Sequence[StudyStack], models: Mapping[str, str | LobeModel], n_pairs: int = 400,
    seed: int = 7,
) -> dict[str, dict[str, dict[str, float]]]:
    """model -> group (structure class or ``ALL``) -> mean and max over stacks of
    :func:`~service.validation.metrics.reciprocity_error` on ``n_pairs`` random pairs."""
    wi, wo = reciprocity_pairs(n_pairs, seed)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for label, model in models.items():
        per: dict[str, list[float]] = {}
        for s in stacks:
            e = reciprocity_error(s.stack, model, wi, wo)
            per.setdefault(structure_class(s.stack), []).append(e)
            per.setdefault("ALL", []).append(e)
        out[label] = {k: {"mean": float(np.mean(v)), "max": float(np.max(v))}
                      for k, v in per.items()}
    return out


def golden_document(config: StudyConfig, stacks: Sequence[StudyStack]) -> dict[str, Any]:
    """The contents of ``tests/tm_core/data/tmx_golden.json``: the suite's cached mc albedo.

    Raises KeyError if a suite stack has no cached albedo reference.
    """
    cache = McCache(config.albedo_cache)
    out: dict[str, Any] = {
        "command": "scripts/accuracy_study.py --mc-only && scripts/accuracy_study.py --golden",
        "mc": f"tm_core.mc.albedo(stack, cos(thetas), n_samples={config.samples}, "
              "seed=1000 + index)",
        "thetas_deg": list(config.thetas_deg), "closer_than_tm6": list(GOLDEN_STACKS),
        "stacks": {},
    }
    for s in stacks:
        if s.source == "suite":
            ref = cache.get(config.albedo_key(s))
            if ref is None:
                raise KeyError(f"{s.name}: no cached mc albedo")
            out["stacks"][s.name] = {"file": f"examples/validation/{s.name}.json",
                                     "value": ref["value"], "stderr": ref["stderr"]}
    return out
