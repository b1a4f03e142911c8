"""The Monte Carlo fields shared by ``/v1/albedo`` and ``/v1/brdf``, with their budget.

Two guards keep an ``mc`` request short: a work budget checked before the run
(``samples x angles`` or ``samples x directions`` <= ``max_mc_work``) and a wall-clock deadline
during it (``mc_seconds``), because the cost of a walk grows with the stack (64 layers: ~1 ms
per path) and with the optical depth of its media (a thick lossless medium: ~3 ms per path).

The JSON is the CLI's (``layertm albedo`` / ``brdf --model mc --json``): both come from the
operations :func:`service.operations.albedo.albedo_json` and
:func:`service.operations.brdf.brdf_json`, here with a progress callback through which the
deadline works.
"""

from __future__ import annotations

import time
from typing import Any

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

import tm_core
from service.operations.albedo import albedo_json
from service.operations.brdf import brdf_json
from service.operations.defaults import DEFAULT_SAMPLES, DEFAULT_SEED, MC_MODEL
from service.routes._common import (
    DEFAULT_MODEL,
    LIMITS,
    MODEL_DESCRIPTION,
    SEED_MAX,
    MCTimeLimit,
    ModelOrMC,
    RequestModel,
    Seed,
)
from service.schema import Integer

__all__ = ["Deadline", "MCFields", "mc_albedo_json", "mc_brdf_json"]


class MCFields(RequestModel):
    """``model`` plus the Monte Carlo ``samples`` and ``seed`` (used only by ``model="mc"``)."""

    model: ModelOrMC = Field(
        DEFAULT_MODEL,
        description=MODEL_DESCRIPTION + " Or mc: the Monte Carlo reference, with stderr.",
    )
    # At least 2 paths: the standard error of 1 is undefined.
    samples: Integer = Field(
        DEFAULT_SAMPLES,
        ge=2,
        le=LIMITS.max_mc_samples,
        description=f"mc only: random-walk paths per angle or direction (2 to "
        f"{LIMITS.max_mc_samples}; samples x count <= {LIMITS.max_mc_work}).",
    )
    seed: Seed = Field(DEFAULT_SEED, ge=0, le=SEED_MAX, description="mc only: random seed.")

    def _mc_count(self) -> int:
        """The number of angles or directions the request asks for (set by each request)."""
        raise NotImplementedError

    def _mc_noun(self) -> str:
        """What :meth:`_mc_count` counts, as the budget message names it."""
        return "count"

    @model_validator(mode="after")
    def _mc_budget(self) -> MCFields:
        if self.model == MC_MODEL:
            work = self.samples * self._mc_count()
            if work > LIMITS.max_mc_work:
                msg = (
                    f"samples x {self._mc_noun()} = {work} is over the Monte Carlo budget "
                    f"{LIMITS.max_mc_work} (limit max_mc_work)"
                )
                raise PydanticCustomError(
                    "layertm_rule", "{summary}", {"summary": msg, "problems": [("samples", msg)]}
                )
        return self


class Deadline:
    """A progress callback for ``tm_core.mc`` that aborts the run after ``seconds``.

    The walks report progress as they finish (every 2 % of them, and at each chunk), so the
    run stops at the first report past the deadline: within a few seconds of it even for
    stacks whose walks are long (thick lossless media).
    """

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.end = time.monotonic() + seconds

    def __call__(self, fraction: float) -> None:
        if time.monotonic() > self.end:
            raise MCTimeLimit(
                f"the Monte Carlo run was stopped after {self.seconds:g} s at "
                f"{100 * fraction:.0f} % (limit mc_seconds): ask for fewer samples, angles or "
                "directions"
            )


def mc_albedo_json(
    stack: tm_core.Stack, theta_deg: list[float], samples: int, seed: int, seconds: float
) -> dict[str, Any]:
    """The CLI's ``albedo --model mc --json`` document, computed under a deadline."""
    return albedo_json(stack, theta_deg, MC_MODEL, samples, seed, progress=Deadline(seconds))


def mc_brdf_json(
    stack: tm_core.Stack,
    theta_i_deg: float,
    wo_deg: list[tuple[float, float]],
    samples: int,
    seed: int,
    seconds: float,
) -> dict[str, Any]:
    """The CLI's ``brdf --model mc --json`` document, computed under a deadline."""
    return brdf_json(
        stack, theta_i_deg, wo_deg, MC_MODEL, samples, seed, progress=Deadline(seconds)
    )
