"""``POST /v1/preview``: a PNG of the stack on a sphere, model and exported network side by side.

The picture is the CLI's ``layertm preview`` (``service.pictures.preview_png``); size, samples
per pixel and their product are capped (``Limits.max_preview_*``) so that one request stays
within a few seconds.
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from service.routes._common import (
    DEFAULT_MODEL,
    MODEL_DESCRIPTION,
    ERROR_RESPONSES,
    LIMITS,
    Angle,
    Model,
    RequestModel,
    core_stack,
    run_cpu,
)
from service.schema import Number, StackSpec

router = APIRouter(tags=["pictures"])


class PreviewRequest(RequestModel):
    """A stack and how to light and sample its preview sphere."""

    stack: StackSpec
    size: int = Field(
        256, ge=8, le=LIMITS.max_preview_size, strict=True,
        description=f"Sphere side in pixels (8 to {LIMITS.max_preview_size}).",
    )  # fmt: skip
    spp: int = Field(
        16, ge=1, le=LIMITS.max_preview_spp, strict=True,
        description=f"Environment samples per pixel (1 to {LIMITS.max_preview_spp}; size^2 x spp "
        f"<= {LIMITS.max_preview_work}).",
    )  # fmt: skip
    light: tuple[Angle, Number] | None = Field(
        (45.0, 135.0),
        description="Directional light [theta, phi] in degrees (theta from the view axis, phi "
        "counter-clockwise from the right of the image), or null for environment light only.",
    )
    env: Literal["uniform", "sky"] = Field("sky", description="Environment: uniform or sky.")
    seed: int = Field(0, ge=0, le=2**32 - 1, strict=True, description="Seed of the samples.")
    model: Model = Field(
        DEFAULT_MODEL,
        description="Model rendered on the left and fitted for the network on the right. "
        + MODEL_DESCRIPTION,
    )
    network: bool = Field(
        True, description="Also render the exported MaterialX lobe network, on the right."
    )
    max_lobes: int = Field(
        8, ge=1, le=LIMITS.max_lobes, strict=True, description="Lobes of the exported network."
    )

    @model_validator(mode="after")
    def _work_budget(self) -> PreviewRequest:
        work = self.size * self.size * self.spp
        if work > LIMITS.max_preview_work:
            msg = (
                f"size^2 x spp = {work} is over the preview budget {LIMITS.max_preview_work} "
                "(limit max_preview_work)"
            )
            raise PydanticCustomError(
                "layertm_rule", "{summary}", {"summary": msg, "problems": [("spp", msg)]}
            )
        return self


def _render(stack, body: PreviewRequest) -> bytes:  # type: ignore[no-untyped-def]
    from service import pictures

    network = (
        pictures.exported_network(stack, max_lobes=body.max_lobes, model=body.model)
        if body.network
        else None
    )
    png, _ = pictures.preview_png(
        stack,
        size=body.size,
        light=None if body.light is None else (float(body.light[0]), float(body.light[1])),
        env=body.env,
        spp=body.spp,
        seed=body.seed,
        model=body.model,
        network=network,
    )
    return png


@router.post(
    "/v1/preview",
    summary="Render a preview sphere of a stack (PNG)",
    response_class=Response,
    responses={
        200: {
            "description": "The PNG picture.",
            "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
        },
        **ERROR_RESPONSES,
    },
)
async def preview(body: PreviewRequest, request: Request) -> Response:
    """The stack on a sphere under a directional light and an environment, rendered with the
    model (left) and the exported lobe network (right), as `layertm preview` draws it."""
    stack = core_stack(body.stack, body.model)
    png = await run_cpu(request, _render, stack, body)
    return Response(png, media_type="image/png")
