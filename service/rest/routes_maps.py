"""Map lifecycle: POST/GET /v1/maps, GET/DELETE /v1/maps/{map_id}."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from service.rest.context import Ctx, authorize, bearer_key
from service.rest.convert import map_out
from service.rest.models import CreateMapRequest, MapList, MapOut
from service.rest.problems import ERRORS

router = APIRouter(prefix="/v1/maps", tags=["maps"])


@router.post("", status_code=201, response_model=MapOut, name="create_map", responses=ERRORS)
async def create_map(body: CreateMapRequest, request: Request, response: Response, ctx: Ctx) -> MapOut:
    """Create an empty map for the served model (409 if the name is taken)."""
    authorize(request, body.map_id, "write")
    summary = await ctx.call(ctx.require_recognizer().create_map, body.map_id)
    response.headers["Location"] = f"/v1/maps/{summary.map_id}"
    return map_out(summary)


@router.get("", response_model=MapList, name="list_maps", responses=ERRORS)
async def list_maps(request: Request, ctx: Ctx) -> MapList:
    """The maps the caller may read, sorted by name."""
    may_read = ctx.keys.reader(bearer_key(request))  # 401 for a missing/unknown key
    maps = await ctx.call(ctx.require_recognizer().list_maps)
    return MapList(maps=[map_out(m) for m in maps if may_read(m.map_id)])


@router.get("/{map_id}", response_model=MapOut, name="describe_map", responses=ERRORS)
async def describe_map(map_id: str, request: Request, ctx: Ctx) -> MapOut:
    """Frame count, version and model fingerprint of a map."""
    return map_out(await ctx.call(ctx.require_recognizer().describe_map, map_id))


@router.delete("/{map_id}", status_code=204, name="delete_map", responses=ERRORS)
async def delete_map(map_id: str, request: Request, ctx: Ctx) -> Response:
    """Delete a map and all its versions."""
    await ctx.call(ctx.require_recognizer().delete_map, map_id)
    return Response(status_code=204)
