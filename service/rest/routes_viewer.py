"""The map viewer: the page (`GET /viewer`) and the two reads it needs, usable by any client.

    GET /v1/maps/{map_id}/trajectory?offset=&limit=   frame ids, poses, timestamps (JSON, paged)
    GET /v1/maps/{map_id}/cloud?max_points=           subsampled stored points, map frame (binary)

Both need the "read" scope on the map, like every other read. The page itself holds no data (it is
static and calls the public API with the key the user enters), so it is served without a key.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from service.map_overview import VIEWER_CLOUD_POINTS, MapCloud, cloud_of, etag, page_json, trajectory_of
from service.rest.api_docs import STATIC_DIR
from service.rest.context import Ctx, authorize
from service.rest.problems import ERRORS

router = APIRouter()

_CLOUD_BYTES = {
    "description": (
        "Little-endian float32 xyz [N x 3] (metres, map frame), then uint8 rgb [N x 3]: 15 bytes a point. "
        "Headers: X-Point-Count (N), X-Map-Version, X-Frames-Sampled."
    ),
    "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
}

_NOT_MODIFIED = {"description": "If-None-Match named this read's ETag: the map has not changed since."}


class TrajectoryPage(BaseModel):
    """One page of a map's frames, ordered by timestamp (frames without one last, by id)."""

    map_id: str
    map_version: int = Field(description="The version read; pages of one walk should all carry the same.")
    total: int = Field(description="Frames in that version.")
    offset: int
    next_offset: int | None = Field(description="The offset of the next page; null on the last page.")
    frame_ids: list[str]
    poses: list[list[float]] = Field(
        description="One per frame id: 16 numbers, row-major 4x4 camera->map, metres, OpenCV camera axes."
    )
    timestamps: list[float | None]


@router.get("/viewer", include_in_schema=False)
async def viewer_page() -> FileResponse:
    """The viewer's page (its script and style are under /static/viewer/)."""
    return FileResponse(STATIC_DIR / "viewer" / "index.html", media_type="text/html")


@router.get(
    "/v1/maps/{map_id}/trajectory",
    response_model=TrajectoryPage,
    name="map_trajectory",
    tags=["viewer"],
    responses={304: _NOT_MODIFIED, **ERRORS},
)
async def map_trajectory(
    map_id: str,
    request: Request,
    ctx: Ctx,
    offset: Annotated[int, Query(ge=0, lt=2**31, description="First frame of the page.")] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000, description="Frames per page.")] = 1000,
) -> Response:
    """Frame ids, poses and timestamps of a map's current version, a page at a time.

    The response's ETag names the version and page: a client that polls sends it back as
    If-None-Match and gets 304 until a commit changes the map."""
    authorize(request, map_id, "read")
    recognizer = ctx.require_recognizer()

    def run() -> tuple[str, bytes | None]:
        view = recognizer.snapshot(map_id)
        tag = etag(view, "trajectory", offset, limit)
        if _unchanged(request, tag):
            return tag, None
        return tag, page_json(map_id, trajectory_of(view), offset, limit)

    tag, body = await ctx.call(run)
    if body is None:
        return Response(status_code=304, headers={"ETag": tag})
    return Response(body, media_type="application/json", headers={"ETag": tag})


@router.get(
    "/v1/maps/{map_id}/cloud",
    name="map_cloud",
    tags=["viewer"],
    response_class=Response,
    responses={200: _CLOUD_BYTES, 304: _NOT_MODIFIED, **ERRORS},
)
async def map_cloud(
    map_id: str,
    request: Request,
    ctx: Ctx,
    max_points: Annotated[int, Query(ge=1, le=500_000, description="Point budget.")] = VIEWER_CLOUD_POINTS,
) -> Response:
    """A subsampled cloud of the map's stored points, in map coordinates (binary, see the 200 response).

    The points come from at most 32 frames, one from each equal run of the trajectory (the one whose
    record key hashes least, so a commit changes about one pick), each giving an even share of its
    stored points; the same version and budget give the same points.
    """
    authorize(request, map_id, "read")
    recognizer = ctx.require_recognizer()

    def run() -> tuple[str, MapCloud | None]:
        view = recognizer.snapshot(map_id)
        tag = etag(view, "cloud", max_points)
        return tag, None if _unchanged(request, tag) else cloud_of(view, max_points)

    tag, cloud = await ctx.call(run)
    if cloud is None:
        return Response(status_code=304, headers={"ETag": tag})
    return Response(
        cloud.to_bytes(),
        media_type="application/octet-stream",
        headers={
            "X-Point-Count": str(len(cloud.xyz)),
            "X-Map-Version": str(cloud.version),
            "X-Frames-Sampled": str(cloud.frames_sampled),
            "ETag": tag,
        },
    )


def _unchanged(request: Request, tag: str) -> bool:
    """Whether the request's If-None-Match names `tag` (or is "*")."""
    sent = request.headers.get("if-none-match")
    return sent is not None and any(t.strip() in (tag, "*") for t in sent.split(","))
