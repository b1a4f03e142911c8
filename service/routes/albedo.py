"""``POST /v1/albedo``: the directional albedo of a stack (the CLI's JSON)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from service.http_errors import check_finite
from service.operations.albedo import albedo_json
from service.operations.defaults import MC_MODEL
from service.routes._common import ERROR_RESPONSES, LIMITS, Angle, core_stack, finite_json, run_cpu
from service.routes._mc import MCFields, mc_albedo_json
from service.schema import StackSpec

router = APIRouter(tags=["model"])


class AlbedoRequest(MCFields):
    """A stack, the incident angles and the model (tmx by default, tm6, belcour or the mc
    reference)."""

    stack: StackSpec
    theta_deg: list[Angle] = Field(
        min_length=1,
        max_length=LIMITS.max_angles,
        description=f"Incident polar angles, degrees (1 to {LIMITS.max_angles}).",
    )

    def _mc_count(self) -> int:
        return len(self.theta_deg)

    def _mc_noun(self) -> str:
        return "angles"


#: An RGB triple in an answer (a list of 3: schemathesis misreads nested tuple schemas).
RGB = Annotated[list[float], Field(min_length=3, max_length=3)]


class AlbedoAnswer(BaseModel):
    """The albedo per angle; ``stderr``, ``samples`` and ``seed`` only for ``model="mc"``."""

    model: str = Field(description="The model that computed the values.")
    theta_deg: list[float] = Field(description="The incident angles, degrees, as asked.")
    albedo: list[RGB] = Field(description="Directional albedo per angle, RGB.")
    stderr: list[RGB] | None = Field(None, description="mc only: standard error per value.")
    samples: int | None = Field(None, description="mc only: paths per angle.")
    seed: int | None = Field(None, description="mc only: the seed used.")


@router.post(
    "/v1/albedo",
    summary="Directional albedo of a stack",
    responses=ERROR_RESPONSES,
    response_model=AlbedoAnswer,
    response_model_exclude_none=True,
)
async def albedo(body: AlbedoRequest, request: Request) -> JSONResponse:
    """The fraction of light reflected at each incident angle, RGB; with ``model="mc"`` the
    Monte Carlo estimate and its standard error."""
    stack = core_stack(body.stack, body.model)
    theta = list(body.theta_deg)
    if body.model == MC_MODEL:
        seconds = request.app.state.settings.limits.mc_seconds
        data = await run_cpu(
            request, mc_albedo_json, stack, theta, body.samples, body.seed, seconds
        )
    else:
        data = await run_cpu(request, albedo_json, stack, theta, body.model)
    check_finite(data, "the albedo")
    return finite_json(data)
