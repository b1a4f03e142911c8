"""``POST /v1/lobes``: the GGX lobe mixture of a stack, per incident angle (the CLI's JSON).

The answer lists every lobe at every angle, so its size is angles x lobes x ~140 bytes, and a
64-layer stack has ~190 lobes: 256 angles made a 6.4 MB answer to a 7 kB request. The route
refuses an answer of more than :data:`MAX_LOBE_ENTRIES` lobes over all angles (~1 MB) with a 422
that names the limit (``max_lobe_entries``) and how many angles fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field, field_validator
from pydantic_core import PydanticCustomError

import tm_core
from service.http_errors import ProblemError, check_finite
from service.operations.defaults import ANALYTIC_MODELS, REFERENCE_MODELS
from service.operations.lobes import lobes_json
from service.routes._common import (
    DEFAULT_MODEL,
    ERROR_RESPONSES,
    LIMITS,
    MODEL_DESCRIPTION,
    Angle,
    Model,
    RequestModel,
    core_stack,
    finite_json,
    run_cpu,
)
from service.schema import StackSpec

__all__ = ["MAX_LOBE_ENTRIES", "AngleLobes", "Lobe", "LobesRequest", "bounded_lobes_json"]

router = APIRouter(tags=["model"])

#: Lobe entries (angles x lobes) in one answer: ~1.1 MB of JSON. A 4-lobe coated metal fits at
#: every angle (256 x 4); a 64-layer stack with 187 lobes fits at 43 angles.
MAX_LOBE_ENTRIES = 8192

#: An RGB triple in an answer (a list of 3: schemathesis misreads nested tuple schemas).
RGB = Annotated[list[float], Field(min_length=3, max_length=3)]

class LobesRequest(RequestModel):
    """A stack and the incident angles to compute its lobes at."""

    stack: StackSpec
    theta_deg: list[Angle] = Field(
        min_length=1,
        max_length=LIMITS.max_angles,
        description=f"Incident polar angles, degrees (1 to {LIMITS.max_angles}; angles x lobes "
        f"<= {MAX_LOBE_ENTRIES}, limit max_lobe_entries).",
    )
    model: Model = Field(DEFAULT_MODEL, description=MODEL_DESCRIPTION)

    @field_validator("model", mode="before")
    @classmethod
    def _lobe_model(cls, value: object) -> object:
        """A reference model (angular) has no lobes: say so, rather than "not one of"."""
        if isinstance(value, str) and value in REFERENCE_MODELS:
            msg = (f"{value} evaluates brdf and albedo only (it is not a lobe mixture): use one"
                   f" of {', '.join(ANALYTIC_MODELS)} for lobes")
            raise PydanticCustomError(
                "layertm_rule", "{summary}", {"summary": msg, "problems": [("", msg)]}
            )
        return value

class Lobe(BaseModel):
    """One GGX lobe at one incident angle."""

    weight: RGB = Field(description="RGB energy of the lobe (its share of the albedo).")
    alpha: float = Field(description="GGX roughness alpha of the lobe at this angle.")
    retro: bool = Field(description="True for a retro-reflection lobe (around -wi).")
    flux: str = Field(description="The model's flux the lobe comes from (e.g. primary).")
    component: int = Field(description="Index of the model component the lobe belongs to.")

class AngleLobes(BaseModel):
    """The lobes at one incident angle and the mixture's directional albedo."""

    theta_deg: float = Field(description="Incident polar angle, degrees.")
    lobes: list[Lobe]
    albedo: RGB = Field(description="Directional albedo of the lobe mixture, RGB.")

def bounded_lobes_json(
    stack: tm_core.Stack, theta_deg: Sequence[float], model: str
) -> list[dict[str, object]]:
    """:func:`service.operations.lobes.lobes_json`, refused (422) past ``MAX_LOBE_ENTRIES``."""
    out = lobes_json(stack, theta_deg, model)
    per_angle = [len(angle["lobes"]) for angle in out]  # zero-weight lobes may be left out
    entries = sum(per_angle)
    if entries > MAX_LOBE_ENTRIES:
        fit = max(MAX_LOBE_ENTRIES // max(per_angle), 1)
        raise ProblemError([(
            "theta_deg",
            f"{len(out)} angles with up to {max(per_angle)} lobes each = {entries} lobes is over "
            f"the answer limit {MAX_LOBE_ENTRIES} (limit max_lobe_entries): ask for at most "
            f"{fit} angles",
        )])  # fmt: skip
    check_finite(out, "the lobes")
    return out

@router.post(
    "/v1/lobes",
    summary="Lobes of a stack per incident angle",
    responses=ERROR_RESPONSES,
    response_model=list[AngleLobes],
)
async def lobes(body: LobesRequest, request: Request) -> JSONResponse:
    """For each angle: the lobes (RGB weight, GGX alpha, retro flag, flux, component) and the
    mixture's directional albedo."""
    stack = core_stack(body.stack, body.model)
    data = await run_cpu(request, bounded_lobes_json, stack, list(body.theta_deg), body.model)
    return finite_json(data)
