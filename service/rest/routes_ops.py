"""Operations: /healthz (the process answers), /readyz (model and maps loaded), /metrics (Prometheus)."""

from __future__ import annotations

from collections.abc import Callable

from fastapi import APIRouter, Request, Response

from service.rest.context import Ctx, RestContext, bearer_key
from service.rest.problems import ERRORS

router = APIRouter(tags=["operations"])


@router.get("/healthz", name="healthz")
@router.head("/healthz", include_in_schema=False)  # load balancers probe with HEAD
async def healthz() -> dict[str, str]:
    """Liveness: 200 while the process serves HTTP."""
    return {"status": "ok"}


@router.get("/readyz", name="readyz", responses={503: ERRORS[503]})
@router.head("/readyz", include_in_schema=False)
async def readyz(request: Request, ctx: Ctx) -> dict[str, object]:
    """Readiness: 200 once the model and the maps are loaded, else a 503 problem.

    `maps` names the open maps the request's key may read (all of them when authentication is off;
    none without a key); `map_count` counts every open map.
    """
    recognizer = ctx.require_recognizer()
    ready = recognizer.check_ready()
    names = list(ready.get("maps", []))  # type: ignore[call-overload]
    may_read = _reader(request, ctx)
    return {"status": "ready", **ready, "maps": [m for m in names if may_read(m)], "map_count": len(names)}


@router.get("/metrics", name="metrics", response_class=Response)
async def metrics(request: Request, ctx: Ctx) -> Response:
    """Prometheus text exposition: requests, latency per stage, open maps and frames in aggregate, and
    per-map sizes for the maps the request's key may read (all when authentication is off)."""
    body, content_type = ctx.metrics.render(_reader(request, ctx))
    return Response(content=body, media_type=content_type)


def _reader(request: Request, ctx: RestContext) -> Callable[[str], bool]:
    """Which map names the request's key may see; none for a missing or unknown key (probes need none)."""
    return ctx.keys.reader(bearer_key(request), strict=False)
