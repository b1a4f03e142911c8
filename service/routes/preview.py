"""``POST /v1/preview``: a PNG of the stack on a sphere, model and exported network side by side.

The picture is the CLI's ``layertm preview``: both come from the operation
:func:`service.operations.preview.preview`, with the same defaults: ``spp`` null (absent) is the
filtered render (noise-free), ``spp`` N the Monte Carlo reference with N samples per pixel.
Size, samples per pixel and their product are capped (``Limits.max_preview_*``), and the cost
estimated from the stack as well (:mod:`service.cost`, by
:func:`service.routes._common.run_cpu`: the model's set-up, the network's fit, pixels x
(samples + 2) x components) must fit in ``Limits.request_seconds``, else 422 before any work.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import Field, StrictBool, WithJsonSchema, model_validator
from pydantic_core import PydanticCustomError

import tm_core
from service.operations.defaults import (
    DEFAULT_MAX_LOBES,
    DEFAULT_SEED,
    PREVIEW_ENV,
    PREVIEW_LIGHT,
    PREVIEW_SIZE,
)
from service.operations.preview import ENVIRONMENTS
from service.operations.preview import preview as render_preview  # the route is named preview
from service.routes._common import (
    DEFAULT_MODEL,
    ERROR_RESPONSES,
    LIMITS,
    MODEL_DESCRIPTION,
    SEED_MAX,
    Angle,
    Model,
    RequestModel,
    Seed,
    core_stack,
    run_cpu,
)
from service.schema import Integer, Number, StackSpec

router = APIRouter(tags=["pictures"])

#: The environments of the preview (a ``str`` for the type checker, which cannot read a
#: ``Literal`` built at run time).
if TYPE_CHECKING:
    Environment = str
else:
    Environment = Literal[ENVIRONMENTS]
#: Default side of the sphere, pixels (the CLI's).
SIZE = PREVIEW_SIZE


#: ``spp`` when given: an Integer in [1, max_preview_spp]. The JSON Schema is stated, because
#: pydantic writes the bounds of a validated integer inside a union as non-standard "ge"/"le"
#: keys (which neither schemathesis nor a client reads).
SamplesPerPixel = Annotated[
    Integer,
    Field(ge=1, le=LIMITS.max_preview_spp),
    WithJsonSchema({"type": "integer", "minimum": 1, "maximum": LIMITS.max_preview_spp}),
]


class PreviewRequest(RequestModel):
    """A stack and how to light and sample its preview sphere."""

    stack: StackSpec
    size: Integer = Field(
        SIZE, ge=8, le=LIMITS.max_preview_size,
        description=f"Sphere side in pixels (8 to {LIMITS.max_preview_size}).",
    )  # fmt: skip
    spp: SamplesPerPixel | None = Field(
        None,
        description="null (the default): the filtered render, noise-free, as `layertm preview` "
        "draws it by default; N: the Monte Carlo reference with N environment samples per "
        f"pixel (1 to {LIMITS.max_preview_spp}; size^2 x spp <= {LIMITS.max_preview_work}).",
    )  # fmt: skip
    light: tuple[Angle, Number] | None = Field(
        PREVIEW_LIGHT,
        description="Directional light [theta, phi] in degrees (theta from the view axis, phi "
        "counter-clockwise from the right of the image), or null for environment light only.",
    )
    env: Environment = Field(PREVIEW_ENV, description="Environment: studio (the default: a "
                             "photographic studio with softboxes), sky, or uniform (a furnace).")
    seed: Seed = Field(DEFAULT_SEED, ge=0, le=SEED_MAX,
                       description="Seed of the samples (with spp).")
    model: Model = Field(
        DEFAULT_MODEL,
        description="Model rendered on the left and fitted for the network on the right. "
        + MODEL_DESCRIPTION,
    )
    network: StrictBool = Field(
        True, description="Also render the exported MaterialX lobe network, on the right."
    )
    max_lobes: Integer = Field(
        DEFAULT_MAX_LOBES, ge=1, le=LIMITS.max_lobes,
        description="Lobes of the exported network.",
    )  # fmt: skip

    @model_validator(mode="after")
    def _work_budget(self) -> PreviewRequest:
        work = self.size * self.size * (self.spp or 0)
        if work > LIMITS.max_preview_work:
            msg = (
                f"size^2 x spp = {work} is over the preview budget {LIMITS.max_preview_work} "
                "(limit max_preview_work)"
            )
            raise PydanticCustomError(
                "layertm_rule", "{summary}", {"summary": msg, "problems": [("spp", msg)]}
            )
        return self


def render_png(
    stack: tm_core.Stack,
    size: int,
    light: tuple[float, float] | None,
    env: str,
    spp: int | None,
    seed: int,
    model: str,
    network: bool,
    max_lobes: int,
) -> bytes:
    """The PNG (a CPU job: its cost is estimated from these argument names, see ``run_cpu``)."""
    png, _ = render_preview(
        stack, size=size, light=light, env=env, spp=spp, seed=seed, model=model,
        network=network, max_lobes=max_lobes,
    )  # fmt: skip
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
    model (left) and the exported lobe network (right), as `layertm preview` draws it:
    filtered by default, the Monte Carlo reference with `spp`."""
    stack = core_stack(body.stack, body.model)
    light = None if body.light is None else (float(body.light[0]), float(body.light[1]))
    png = await run_cpu(
        request, render_png, stack, size=body.size, light=light, env=body.env, spp=body.spp,
        seed=body.seed, model=body.model, network=body.network, max_lobes=body.max_lobes,
    )  # fmt: skip
    return Response(png, media_type="image/png")
