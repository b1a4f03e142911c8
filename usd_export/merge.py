"""Fit targets -> at most ``max_lobes`` targets: drop empty lobes, merge negligible, alike, surplus.

A tmx or tm6 stack gives one lobe per flux class and component, often more than a renderer
should evaluate and some of them alike or negligible. :func:`merge_targets` reduces them:

1. lobes whose energy never exceeds ``ZERO`` are dropped;
2. a negligible lobe (peak energy below ``NEGLIGIBLE``) is merged into a lobe with the same retro
   flag, the cheapest such pair first (cost below);
3. alike lobes (same retro flag, representative roughnesses within ``ALIKE_LOG_ALPHA`` in log)
   are merged, cheapest pair first;
4. while more than ``max_lobes`` remain, the cheapest pair is merged, a pair with the same retro
   flag if there is one, else any pair.

The cost of merging lobes i and j is ``(min(W_i, W_j) + 1e-12) * (|log a_i - log a_j| + 1e-3)``,
times 5 if either holds the exact top-interface roughness: W is a lobe's energy integrated over
the cosine-weighted incident hemisphere (how much it contributes under uniform light), a its
representative roughness (:func:`usd_export.fit.representative_alpha`). A merged target is the
sum of the energies, the energy-weighted mean of the roughness curves, and the retro flag (and
exact roughness) of the partner with the larger W. Ties go to the first pair in lobe order, so
the result is deterministic.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from usd_export.fit import (
    DEFAULT_MAX_LOBES,
    FIT_THETA_DEG,
    LobeTarget,
    representative_alpha,
    theta_weights,
)

__all__ = ["ALIKE_LOG_ALPHA", "NEGLIGIBLE", "ZERO", "given_groups", "merge_targets",
           "topology_groups"]

#: A lobe whose energy never exceeds this (any channel, any angle) is merged into a neighbour
#: with the same retro flag.
NEGLIGIBLE = 2e-3
#: Lobes whose roughnesses differ by less than this in log (about 15 %) are merged.
ALIKE_LOG_ALPHA = float(np.log(1.15))
#: Lobes whose energy never exceeds this are dropped (below float32 noise of the colours).
ZERO = 1e-7
#: Cost factor of a merge that involves the exact top-interface lobe (worth keeping apart).
TOP_PENALTY = 5.0


class _Stats(NamedTuple):
    """What the merge cost needs of a group, computed once per group."""

    log_alpha: float   # log of the representative roughness
    weight: float      # energy integrated over the cosine-weighted incident hemisphere
    peak: float        # largest energy, any angle and channel


def _merge_two(a: LobeTarget, b: LobeTarget, theta_deg: np.ndarray) -> LobeTarget:
    ea, eb = a.energy.mean(-1), b.energy.mean(-1)
    tot = ea + eb
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = np.where(tot > 0, (ea * a.alpha + eb * b.alpha) / np.where(tot > 0, tot, 1.0),
                         0.5 * (a.alpha + b.alpha))
    wa = float((theta_weights(theta_deg) * ea).sum())
    wb = float((theta_weights(theta_deg) * eb).sum())
    retro = a.retro if wa >= wb else b.retro
    fixed = None
    if a.fixed_alpha is not None and b.fixed_alpha is not None:
        fixed = a.fixed_alpha if wa >= wb else b.fixed_alpha
    members = tuple(sorted(a.members + b.members))
    return LobeTarget(a.energy + b.energy, alpha, retro, members, fixed)


def merge_targets(targets: Sequence[LobeTarget], max_lobes: int = DEFAULT_MAX_LOBES,
                  theta_deg: np.ndarray = FIT_THETA_DEG) -> list[LobeTarget]:
    """Drop and merge ``targets`` (module docstring) down to at most ``max_lobes`` (>= 1).

    ``max_lobes`` is not checked here: ``usd_export.fit_stack`` validates it.
    """
    groups = [t for t in targets if t.peak > ZERO]
    if not groups:
        return []
    tw = theta_weights(theta_deg)

    def stats(t: LobeTarget) -> _Stats:
        return _Stats(float(np.log(representative_alpha(t, theta_deg))),
                      float((tw * t.energy.mean(-1)).sum()), t.peak)

    info = [stats(g) for g in groups]

    def best_pair(require_same_retro: bool, max_dist: float | None, small_only: bool
                  ) -> tuple[int, int] | None:
        best, best_cost = None, np.inf
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                gi, gj = groups[i], groups[j]
                if require_same_retro and gi.retro != gj.retro:
                    continue
                if small_only and min(info[i].peak, info[j].peak) >= NEGLIGIBLE:
                    continue
                d = abs(info[i].log_alpha - info[j].log_alpha)
                if max_dist is not None and d > max_dist:
                    continue
                top = gi.fixed_alpha is not None or gj.fixed_alpha is not None
                penalty = 1.0 + (TOP_PENALTY - 1.0) * top
                cost = (min(info[i].weight, info[j].weight) + 1e-12) * (d + 1e-3) * penalty
                if cost < best_cost:
                    best, best_cost = (i, j), cost
        return best

    def merge(pair: tuple[int, int]) -> None:
        i, j = pair
        groups[i] = _merge_two(groups[i], groups[j], theta_deg)
        info[i] = stats(groups[i])
        del groups[j]
        del info[j]

    while (pair := best_pair(True, None, True)) is not None:            # 2. negligible
        merge(pair)
    while (pair := best_pair(True, ALIKE_LOG_ALPHA, False)) is not None:  # 3. alike
        merge(pair)
    while len(groups) > max_lobes:                                       # 4. surplus
        pair = best_pair(True, None, False) or best_pair(False, None, False)
        assert pair is not None  # >= 2 groups, finite positive costs (fit_lobes checks)
        merge(pair)
    return groups


def given_groups(targets: Sequence[LobeTarget], members: Sequence[Sequence[int]],
                 retro: Sequence[bool], theta_deg: np.ndarray = FIT_THETA_DEG
                 ) -> list[LobeTarget]:
    """The groups ``members`` (model lobe indices, e.g. another stack's ``MaterialFit.groups``)
    of ``targets``, merged as :func:`merge_targets` merges them, with retro flags ``retro``.

    No decision is taken: each group is the sum of its members' energies and the energy-weighted
    mean of their roughness curves (the same for neighbouring stacks). A target in no group is
    left out (the merge drops lobes whose energy never exceeds ``ZERO``); an index that is not a
    target is ignored; a group with no target left is black.
    """
    if len(members) != len(retro):
        raise ValueError(f"groups: {len(members)} groups for {len(retro)} lobes")
    by_index = {t.members[0]: t for t in targets if len(t.members) == 1}
    like = targets[0] if targets else None
    out = []
    for group, flag in zip(members, retro, strict=True):
        parts = [by_index[j] for j in sorted(group) if j in by_index]
        if not parts:
            if like is None:
                raise ValueError("groups: the stack has no lobes to fit")
            out.append(LobeTarget(np.zeros_like(like.energy), np.ones_like(like.alpha), flag,
                                  tuple(group)))
            continue
        merged = parts[0]
        for part in parts[1:]:
            merged = _merge_two(merged, part, theta_deg)
        out.append(LobeTarget(merged.energy, merged.alpha, flag, tuple(sorted(group)),
                              merged.fixed_alpha))
    return out


#: Roughness centres of the topology-constrained groups (:func:`topology_groups`): n groups of
#: one retro flag sit log-uniformly on this range.
TOPOLOGY_ALPHA_RANGE = (0.03, 1.0)


def topology_groups(targets: Sequence[LobeTarget], retro: Sequence[bool],
                    theta_deg: np.ndarray = FIT_THETA_DEG) -> list[LobeTarget]:
    """Exactly ``len(retro)`` groups, the i-th with retro flag ``retro[i]``, by a soft split.

    For the topology-constrained fit. The groups of one retro flag have fixed roughness centres,
    log-uniform on ``TOPOLOGY_ALPHA_RANGE``; each target's energy is split between them with
    Gaussian weights in the distance of its representative log-roughness to each centre
    (width: half the centres' spacing, at least 0.35), normalised. A target whose flag has no
    group goes to the groups of the other flag. The weights are smooth functions of the targets'
    values and nothing else is chosen, so neighbouring stacks get neighbouring groups (no merge
    decision to flip). Each group's roughness curve is the energy-weighted mean of its shares'.
    """
    if not targets:
        raise ValueError("topology: the stack has no lobes to fit")
    like = targets[0]
    la = np.log([representative_alpha(t, theta_deg) for t in targets])
    share = np.zeros((len(retro), len(targets)))
    for flag in (False, True):
        slots = [i for i, r in enumerate(retro) if r == flag]
        if not slots:
            continue
        lo, hi = (float(np.log(v)) for v in TOPOLOGY_ALPHA_RANGE)
        centres = np.linspace(lo, hi, len(slots)) if len(slots) > 1 else np.array([0.5 * (lo + hi)])
        width = max(0.5 * (hi - lo) / max(len(slots) - 1, 1), 0.35)
        mine = [j for j, t in enumerate(targets)
                if t.retro == flag or not any(r == t.retro for r in retro)]
        q = -0.5 * ((la[mine][None, :] - centres[:, None]) / width) ** 2
        g = np.exp(q - q.max(0, keepdims=True))
        share[np.ix_(slots, mine)] = g / g.sum(0, keepdims=True)
    out = []
    for i, flag in enumerate(retro):
        energy = np.sum([share[i, j] * t.energy for j, t in enumerate(targets)], axis=0)
        ew = np.array([share[i, j] * t.energy.mean(-1) for j, t in enumerate(targets)])
        tot = ew.sum(0)
        alphas = np.array([t.alpha for t in targets])
        with np.errstate(invalid="ignore", divide="ignore"):
            alpha = np.where(tot > 0, (ew * alphas).sum(0) / np.where(tot > 0, tot, 1.0),
                             np.exp(np.log(alphas).mean(0)))
        members = tuple(sorted(m for j, t in enumerate(targets) if share[i, j] > 1e-3
                               for m in t.members))
        out.append(LobeTarget(np.zeros_like(like.energy) + energy, alpha, flag, members))
    return out
