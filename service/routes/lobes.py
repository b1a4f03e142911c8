"""``POST /v1/lobes``: the GGX lobe mixture of a stack, per incident angle (the CLI's JSON)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import Field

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

router = APIRouter(tags=["model"])


class LobesRequest(RequestModel):
    """A stack and the incident angles to compute its lobes at."""

    stack: StackSpec
    theta_deg: list[Angle] = Field(
        min_length=1,
        max_length=LIMITS.max_angles,
        description=f"Incident polar angles, degrees (1 to {LIMITS.max_angles}).",
    )
    model: Model = Field(DEFAULT_MODEL, description=MODEL_DESCRIPTION)


@router.post(
    "/v1/lobes", summary="Lobes of a stack per incident angle", responses=ERROR_RESPONSES
)
async def lobes(body: LobesRequest, request: Request) -> JSONResponse:
    """For each angle: the lobes (RGB weight, GGX alpha, retro flag, flux, component) and the
    mixture's directional albedo."""
    stack = core_stack(body.stack, body.model)
    return finite_json(await run_cpu(request, lobes_json, stack, list(body.theta_deg), body.model))
