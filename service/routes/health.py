"""``GET /healthz``: liveness and readiness of this worker (never needs the API key)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel

router = APIRouter(tags=["operations"])


class Health(BaseModel):
    """The answer of ``/healthz``."""

    status: Literal["ok"]
    #: True once the worker's CPU slots have started (lifespan).
    ready: bool
    pid: int
    #: Versions of USD and MaterialX the CPU slots run, once they have started.
    usd: str | None = None
    materialx: str | None = None


@router.get(
    "/healthz", summary="Health of this worker", response_model=Health,
    response_model_exclude_none=True,
)
async def healthz(request: Request) -> Health:
    """``{"status": "ok", "ready": bool, "pid": int, "usd": ..., "materialx": ...}``.

    ``ready`` is true once the worker has started its CPU slots (lifespan). Cheap: it runs on the
    event loop and touches no model.
    """
    return Health(status="ok", ready=bool(request.app.state.ready), **request.app.state.worker)
