"""Operations: /healthz (the process answers), /readyz (model and maps loaded), /metrics (Prometheus)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from service.rest.context import Ctx
from service.rest.responses import ERRORS

router = APIRouter(tags=["operations"])


@router.get("/healthz", name="healthz")
@router.head("/healthz", include_in_schema=False)  # load balancers probe with HEAD
async def healthz() -> dict[str, str]:
    """Liveness: 200 while the process serves HTTP."""
    return {"status": "ok"}


@router.get("/readyz", name="readyz", responses={503: ERRORS[503]})
@router.head("/readyz", include_in_schema=False)
async def readyz(ctx: Ctx) -> dict[str, object]:
    """Readiness: 200 once the model and the maps are loaded, else a 503 problem."""
    recognizer = ctx.require_recognizer()
    return {"status": "ready", **recognizer.check_ready()}


@router.get("/metrics", name="metrics", response_class=Response)
async def metrics(ctx: Ctx) -> Response:
    """Prometheus text exposition: requests, latency per stage, map sizes."""
    body, content_type = ctx.metrics.render()
    return Response(content=body, media_type=content_type)
