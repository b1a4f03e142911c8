"""Pre-start cost estimates of the service's CPU-bound jobs: CPU seconds on one idle core.

The HTTP routes use them twice (``service.routes._common.run_cpu``, which reads each job's
:class:`Work` from its named arguments with :func:`job_work`): a request whose estimate
is over ``Limits.request_seconds`` is refused before it starts (422, naming the limit and what
drives the cost), and a job estimated under ``Settings.quick_seconds`` may run in the quick CPU
slot (:mod:`service.worker_pool`), so that small requests are answered under worst-case load.

The laws are upper envelopes of measured jobs, each *cold* (a stack not seen before: the
per-stack set-up is paid) in a process with one BLAS thread on the 2-core machine:
``benchmarks/bench_cost.py`` measures a set of stacks (layers 2-64, distinct indices 1-63, rough
and smooth coats, media, thick media), prints each estimate against its measurement and, with
``--fit``, the least upper bound of the measurements (a linear programme over the terms below)
from which the coefficients here were taken. What drives each model's cost:

* ``tmx``: its discrete-ordinate set-up, per active component ``(N / 64)^2`` with ``N`` the
  ordinates (16 per segment between distinct region indices while there are at most
  ``ordinates.MAX_FULL_SEGMENTS`` of them, then about 64 in all, at least 2 per segment), the
  partial stacks ``(K / 64)^2`` (``K`` components), then per angle (or per outgoing direction)
  and component;
* ``tm6``, ``belcour``: per angle and component (no set-up to speak of);
* ``angular``: the model's own law, ``tm_core.models.angular.setup_seconds``, plus 10 us per
  direction pair;
* a conversion (``/v1/convert``) adds the lobe network's fit, per component, and 0.1 s more
  for a bare conductor's two-lobe fit (the OpenPBR target: its own fit, about 2 s per
  component); a preview the
  network's fit, 0.1 s per picture (environment, view transform, caption) and pixels x
  samples x the lobes of the stack, the filtered render (no samples) counted as 2 samples;
* a Monte Carlo job stops itself at its own deadline (``seconds``), so it is estimated at no
  more than that: paths x (a few us + 15 us per layer).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import tm_core
from service.operations.defaults import DEFAULT_MODEL, MC_MODEL
from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.models.ordinates import MAX_FULL_SEGMENTS, N_SEGMENT, region_indices

__all__ = ["Estimate", "StackCost", "Work", "estimate", "job_work"]


@dataclass(frozen=True, slots=True)
class StackCost:
    """What drives a stack's cost: its active (not null) components by kind and the distinct
    indices of its regions (``breaks``). (A medium's optical depth adds doublings to tmx's
    set-up, but measured, 31 media of optical depth 1e12 cost no more than of depth 0.5.)"""

    layers: int
    rough_interfaces: int
    smooth_interfaces: int
    media: int
    breaks: int

    @property
    def components(self) -> int:
        """Active components, the base included."""
        return self.rough_interfaces + self.smooth_interfaces + self.media + 1

    @property
    def ordinates(self) -> int:
        """About how many ordinates tmx's energy solver uses (``tm_core.models.ordinates``)."""
        if self.breaks <= MAX_FULL_SEGMENTS:
            return N_SEGMENT * self.breaks
        return max(MAX_FULL_SEGMENTS * N_SEGMENT, 2 * self.breaks)

    @classmethod
    def of(cls, stack: tm_core.Stack) -> StackCost:
        comps = stack.components()
        active = [c for c in comps if not c.is_null]
        rough = sum(c.kind == "interface" and c.alpha >= SMOOTH_ALPHA for c in active)
        smooth = sum(c.kind == "interface" and c.alpha < SMOOTH_ALPHA for c in active)
        return cls(
            layers=len(stack.layers),
            rough_interfaces=rough,
            smooth_interfaces=smooth,
            media=sum(c.kind == "medium" for c in active),
            breaks=len(region_indices(comps)[0]),
        )

    def describe(self) -> str:
        """e.g. "a 64-layer stack (63 rough interfaces, 64 distinct indices)"."""
        counts = ((self.rough_interfaces, "rough interface", "rough interfaces"),
                  (self.smooth_interfaces, "smooth interface", "smooth interfaces"),
                  (self.media, "medium", "media"))  # fmt: skip
        parts = [f"{n} {one if n == 1 else many}" for n, one, many in counts if n]
        parts.append(f"{self.breaks} distinct indices")
        return f"a {self.layers}-layer stack ({', '.join(parts)})"


@dataclass(frozen=True, slots=True)
class Work:
    """What one job computes (read from its named arguments by the routes).

    ``angles``: incident angles (lobes, albedo); ``directions``: outgoing directions (brdf);
    ``convert``: a file export (the lobe network's fit; ``openpbr``: the OpenPBR target's
    fit instead; ``pair``: without view scales, where a bare conductor is fitted as two lobes);
    ``pixels``, ``spp``, ``network``: a preview picture; ``mc_paths`` with ``mc_seconds``: a
    Monte Carlo run and its deadline.
    """

    stack: tm_core.Stack
    model: str
    angles: int = 0
    directions: int = 0
    convert: bool = False
    openpbr: bool = False
    pixels: int = 0
    spp: int = 0
    network: bool = False
    pair: bool = False
    mc_paths: int = 0
    mc_seconds: float = 0.0


@dataclass(frozen=True, slots=True)
class Estimate:
    """CPU seconds of a job: ``setup`` for the stack (the model's set-up), ``seconds`` in all;
    ``loc`` the request field that drives the cost most (``stack``, ``model``, ``theta_deg``,
    ``wo_deg``, ``spp``, ``samples``) and ``what`` the job in words, for the 422; ``bounded``
    if the job stops itself at its own deadline (a Monte Carlo run): it is never refused for
    its estimate, which then only says whether it is quick."""

    seconds: float
    setup: float
    loc: str
    what: str
    bounded: bool = False


# tmx: the least upper bound of the measured cold jobs (bench_cost.py --fit) x 1.15 (its terms; the
# per-component term is not fitted), in seconds. Refitted after tmx's first call got 0.86x as
# long (the quadratures in place, the FGD node values by one gather) and the export gained its
# energy curves: the previous law then estimated the 35 jobs at 1.28-12.5x, median 2.74, on a
# quiet machine (load 0.7-1.1); the 1.15 leaves room for a busy machine, which inflates CPU time
# (up to 1.5-2x when the other core is busy)
_TMX_BASE = 0.0124
_TMX_COMPONENT = 0.008  # per active component, whatever the ordinates (63 smooth coats: 1.55 s)
_TMX_ROUGH = 0.0082  # per rough interface x (ordinates / 64)^2
_TMX_SMOOTH = 0.0053  # per smooth interface x (ordinates / 64)^2
_TMX_MEDIUM = 0.0066  # per medium x (ordinates / 64)^2
_TMX_PARTIAL = 0.216  # x (components / 64)^2
_TMX_ANGLE = 4.5e-5  # per angle x component
_TMX_DIRECTION = 3.8e-6  # per outgoing direction x component (4096 x 64: 1.5-2.3 s)
# tm6 and belcour (one set of coefficients: the larger of the two)
_TM6_BASE = 0.022
_TM6_ANGLE = 1e-4  # per angle x component (31 coat+medium pairs, 256 angles: 0.78-1.6 s)
_TM6_DIRECTION = 3.5e-6  # per outgoing direction x component
# angular: per direction pair (table look-up and cosine series; docs/angular.md)
_ANGULAR_PAIR = 1e-5
# the lobe network's fit (convert, preview), refitted with the tmx terms above: bench_cost.py
# --fit's least upper bound moved between two runs (0.0533 + 0.00776 per component, then
# 0.0285 + 0.016), and the 3-layer conversion measured 96 and 129 ms; the base is set so that
# the latter is estimated at 1.15x. It holds the view scales, the roughness and energy curves
# and the writers' nodes (the energy curves' ~50 more nodes made the USD writers ~40 % slower)
_FIT_BASE = 0.075
_FIT_COMPONENT = 0.0089
# a lone conductor's two-lobe fit (usd_export.pair), added when the base is the only component
# and the conversion has no view scales (with them a bare conductor is one lobe): 68-101 ms of
# CPU for the pair alone, 67-116 ms for its whole fit_stack against 16-30 ms with one lobe
# (4 runs, one BLAS thread, load 1-2)
_FIT_PAIR = 0.1
# the OpenPBR target's fit (convert with target openpbr), per component: the least upper bound of
# 0.13-1.87 s per component measured on the five examples and a bare conductor (1-5 components,
# one BLAS thread, load 1)
_OPENPBR_COMPONENT = 2.0
# a preview picture: per pixel x (samples + 2) x component (2 and 64 components: 6.6e-7, 5.8e-7),
# plus a fixed part per picture; the filtered render (spp 0) costs as 2 samples. Measured on the
# previews of coated_gold, dusty_gold and two_coat_chromium at 64 and 256 px, filtered and 4 spp,
# with and without the network (best of 2, load 1-2): the filtered ones were estimated at
# 0.36-1.0x of their CPU time without these two terms, all 24 at 0.91-2.3x (median 1.6) with them
_PIXEL_SAMPLE = 7e-7
_PREVIEW_BASE = 0.1
_FILTERED_SAMPLES = 2
# Monte Carlo: per path, and per path x layer
_MC_PATH = 5e-6
_MC_PATH_LAYER = 1.5e-5


def _tmx_setup(sc: StackCost) -> float:
    n2 = (sc.ordinates / 64) ** 2
    return (
        _TMX_BASE
        + _TMX_COMPONENT * sc.components
        + n2 * (_TMX_ROUGH * sc.rough_interfaces + _TMX_SMOOTH * sc.smooth_interfaces
                + _TMX_MEDIUM * sc.media)
        + _TMX_PARTIAL * (sc.components / 64) ** 2
    )  # fmt: skip


def _setup(sc: StackCost, work: Work) -> tuple[float, float, float]:
    """(set-up, per angle, per direction) of ``work.model``, seconds."""
    k = sc.components
    if work.model == "tmx":
        return _tmx_setup(sc), _TMX_ANGLE * k, _TMX_DIRECTION * k
    if work.model == "angular":
        from tm_core.models import angular

        return angular.setup_seconds(work.stack), _ANGULAR_PAIR, _ANGULAR_PAIR
    # tm6, belcour and any other lobe model: no set-up, per angle and component
    return _TM6_BASE, _TM6_ANGLE * k, _TM6_DIRECTION * k


def estimate(work: Work) -> Estimate:
    """The estimated CPU seconds of ``work`` on one idle core, cold (see the module's laws)."""
    sc = StackCost.of(work.stack)
    stack_words = sc.describe()
    if work.mc_paths:
        law = work.mc_paths * (_MC_PATH + _MC_PATH_LAYER * sc.layers)
        seconds = min(law, work.mc_seconds) if work.mc_seconds > 0 else law
        return Estimate(seconds, 0.0, "samples", f"{work.mc_paths} Monte Carlo paths through "
                        f"{stack_words}", bounded=work.mc_seconds > 0)  # fmt: skip
    setup, per_angle, per_direction = _setup(sc, work)
    # (cost, field, words) of each part of the request's own work
    parts: list[tuple[float, str, str]] = []
    if work.angles:
        parts.append((per_angle * work.angles, "theta_deg", f"at {work.angles} angles"))
    if work.directions:
        parts.append((per_direction * work.directions, "wo_deg",
                      f"at {work.directions} directions"))  # fmt: skip
    if work.convert and work.openpbr:
        parts.append((_OPENPBR_COMPONENT * sc.components, "stack", "as an OpenPBR surface"))
    elif work.convert or work.network:
        fit = (_FIT_BASE + _FIT_COMPONENT * sc.components
               + (_FIT_PAIR if sc.components == 1 and work.pair else 0.0))
        parts.append((fit, "stack", "with its lobe network"))
    if work.pixels:
        pictures = 2 if work.network else 1
        samples = work.spp or _FILTERED_SAMPLES
        render = (_PIXEL_SAMPLE * work.pixels * (samples + 2) * sc.components + _PREVIEW_BASE
                  ) * pictures
        side = math.isqrt(work.pixels)
        how = f"{work.spp} samples" if work.spp else "filtered"
        parts.append((render, "spp", f"as a preview of {side}^2 pixels x {how}"))
    seconds = setup + sum(p[0] for p in parts)
    loc = "model" if work.model == "angular" else "stack"
    if parts:
        biggest = max(parts)
        if biggest[0] > setup:
            loc = biggest[1]
    words = " ".join(p[2] for p in parts)
    advice = "; use tmx for large stacks" if work.model == "angular" else ""
    what = f"{stack_words} (model {work.model}{advice}){' ' + words if words else ''}"
    return Estimate(seconds, setup, loc, what)


def job_work(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Work | None:
    """What a job computes, read from its arguments by name (None without a ``stack``).

    The names are the operations' parameters, which are the request fields: ``stack``,
    ``model``, ``theta_deg`` (angles), ``wo_deg`` (directions), ``fmt``, ``target`` and
    ``view_scale`` (a conversion),
    ``size``, ``spp`` and ``network`` (a preview), ``samples`` with ``seconds`` (a Monte Carlo
    run, which stops itself at that deadline).
    """
    try:
        bound = inspect.signature(fn).bind(*args, **kwargs)
    except (TypeError, ValueError):
        return None
    bound.apply_defaults()
    a = bound.arguments
    stack = a.get("stack")
    if not isinstance(stack, tm_core.Stack):
        return None
    angles = len(a.get("theta_deg") or ())
    directions = len(a.get("wo_deg") or ())
    if "samples" in a and "seconds" in a:  # a Monte Carlo run with its own deadline
        paths = int(a["samples"]) * max(1, angles + directions)
        return Work(stack, MC_MODEL, mc_paths=paths, mc_seconds=float(a["seconds"]))
    size = int(a.get("size") or 0)
    return Work(
        stack,
        str(a.get("model", DEFAULT_MODEL)),
        angles=angles,
        directions=directions,
        convert="fmt" in a,
        openpbr=a.get("target") == "openpbr",
        pixels=size * size,
        spp=int(a.get("spp") or 0),
        network=bool(a.get("network")) and size > 0,
        pair=a.get("view_scale", True) is False,
    )
