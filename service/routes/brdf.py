"""``POST /v1/brdf``: the BRDF of a stack for one incident and many outgoing directions."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from service.http_errors import check_finite
from service.operations.brdf import brdf_json
from service.operations.defaults import MAX_THETA_DEG, MC_MODEL
from service.routes._common import ERROR_RESPONSES, LIMITS, Angle, core_stack, finite_json, run_cpu
from service.routes._mc import MCFields, mc_brdf_json
from service.schema import Number, StackSpec

router = APIRouter(tags=["model"])

ThetaO = Annotated[
    Number, Field(ge=0.0, le=MAX_THETA_DEG, description="Outgoing polar angle, degrees.")
]
PhiO = Annotated[
    Number, Field(description="Outgoing azimuth, degrees: 180 is the mirror side of wi, 0 retro.")
]


class BrdfRequest(MCFields):
    """A stack, one incident angle, outgoing directions and the model."""

    stack: StackSpec
    theta_i_deg: Angle
    wo_deg: list[tuple[ThetaO, PhiO]] = Field(
        min_length=1,
        max_length=LIMITS.max_directions,
        description=f"Outgoing directions as [theta, phi] pairs, degrees (1 to "
        f"{LIMITS.max_directions}).",
    )

    def _mc_count(self) -> int:
        return len(self.wo_deg)

    def _mc_noun(self) -> str:
        return "directions"


#: An RGB triple in an answer (a list of 3: schemathesis misreads nested tuple schemas).
RGB = Annotated[list[float], Field(min_length=3, max_length=3)]


class BrdfAnswer(BaseModel):
    """f per outgoing direction; ``stderr``, ``samples`` and ``seed`` only for ``model="mc"``."""

    model: str = Field(description="The model that computed the values.")
    theta_i_deg: float = Field(description="The incident polar angle, degrees.")
    wo_deg: list[Annotated[list[float], Field(min_length=2, max_length=2)]] = Field(
        description="The outgoing [theta, phi], degrees."
    )
    f: list[RGB] = Field(description="BRDF (without cosines) per direction, RGB, 1/sr.")
    stderr: list[RGB] | None = Field(None, description="mc only: standard error per value.")
    samples: int | None = Field(None, description="mc only: paths per direction.")
    seed: int | None = Field(None, description="mc only: the seed used.")


@router.post(
    "/v1/brdf",
    summary="BRDF values of a stack",
    responses=ERROR_RESPONSES,
    response_model=BrdfAnswer,
    response_model_exclude_none=True,
)
async def brdf(body: BrdfRequest, request: Request) -> JSONResponse:
    """f(wi, wo) without cosines, RGB, for ``wi = (sin ti, 0, cos ti)`` and each
    ``wo = (sin to cos po, sin to sin po, cos to)``; 0 at the horizon."""
    stack = core_stack(body.stack, body.model)
    wo_deg = [(float(t), float(p)) for t, p in body.wo_deg]
    if body.model == MC_MODEL:
        seconds = request.app.state.settings.limits.mc_seconds
        data = await run_cpu(
            request, mc_brdf_json, stack, body.theta_i_deg, wo_deg, body.samples, body.seed,
            seconds,
        )
    else:
        data = await run_cpu(request, brdf_json, stack, body.theta_i_deg, wo_deg, body.model)
    check_finite(data, "the BRDF")
    return finite_json(data)
