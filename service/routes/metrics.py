"""``GET /metrics``: Prometheus text exposition of this worker's request metrics."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from service.metrics import CONTENT_TYPE

router = APIRouter(tags=["operations"])


@router.get(
    "/metrics",
    summary="Prometheus metrics of this worker",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE: {}}, "description": "text exposition 0.0.4"}},
)
async def metrics(request: Request) -> Response:
    """Request counts by method, route and status; a latency histogram; error counts; the CPU
    slots (busy, queue, jobs killed at their deadline or on disconnect, refusals)."""
    text = request.app.state.metrics.render()
    cpu = getattr(request.app.state, "cpu_pool", None)
    if cpu is not None:
        text += cpu.metrics_text()
    return Response(text, media_type=CONTENT_TYPE)
