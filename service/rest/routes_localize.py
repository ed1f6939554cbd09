"""POST /v1/maps/{map_id}/localize: which stored frames see what the query sees, and where it is."""

from __future__ import annotations

from fastapi import APIRouter, Request

from service.rest.context import Ctx
from service.rest.convert import frame_input, localize_out
from service.rest.models import LocalizeOut, LocalizeRequest
from service.rest.problems import ERRORS

router = APIRouter(prefix="/v1/maps/{map_id}", tags=["localize"])


@router.post("/localize", response_model=LocalizeOut, name="localize", responses=ERRORS)
async def localize(map_id: str, body: LocalizeRequest, request: Request, ctx: Ctx) -> LocalizeOut:
    """Retrieve the top_n frames by global descriptor, rerank them with CSCC, return the best top_k.

    `status` is LOCALIZED when the best match passes the service's decision threshold (see
    `Settings.localize_threshold`), NOT_LOCALIZED otherwise (an answer, not an error).
    """
    recognizer = ctx.require_recognizer()

    def run(check) -> LocalizeOut:
        # base64 decoding runs here, on a worker thread, so the event loop only parses JSON.
        result = recognizer.localize(
            map_id,
            frame_input(body),
            top_n=body.top_n,
            top_k=body.top_k,
            rerank=body.rerank,
            return_pose=body.return_pose,
            check=check,
        )
        return localize_out(result)

    return await ctx.call_staged("localize", run)
