"""The binary points form: a camera-frame cloud as the raw request body (no JSON, no base64).

    PUT  /v1/maps/{map_id}/frames/{frame_id}/points?fx=&fy=&cx=&cy=&pose=&colour=uint8   add one frame
    POST /v1/maps/{map_id}/localize/points?fx=&fy=&cx=&cy=&colour=uint8&top_n=...        query

Body (``Content-Type: application/octet-stream``), little-endian: xyz float32 [N x 3] (metres, camera
frame, OpenCV axes), then the colours: uint8 [N x 3] (``colour=uint8``, 15 bytes a point), float32
[N x 3] in [0, 1] (``colour=float32``, 24 bytes a point) or nothing (``colour=none``, 12 bytes a
point). ``pose`` is 16 comma-separated numbers, row-major 4x4 camera->map. A 640 x 480 coloured cloud
is 4.6 MB this way against 6.1 MB as base64 JSON, and needs no decoding.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request

from service.decode import MAX_PIXELS, MIN_FOCAL
from service.errors import InvalidInput
from service.frames import FrameInput
from service.rest.context import Ctx
from service.rest.convert import ingest_out, localize_out
from service.rest.models import IngestOut, LocalizeOut
from service.rest.problems import ERRORS, no_frame_stored

router = APIRouter(prefix="/v1/maps/{map_id}", tags=["points"])

Colour = Literal["none", "uint8", "float32"]
_BYTES_PER_POINT = {"none": 12, "uint8": 15, "float32": 24}
_BINARY_BODY = {
    "requestBody": {
        "required": True,
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
    }
}
_FOCAL = {"ge": MIN_FOCAL, "le": MAX_PIXELS, "allow_inf_nan": False}
_CENTRE = {"ge": -MAX_PIXELS, "le": MAX_PIXELS, "allow_inf_nan": False}
Fx = Annotated[float, Query(**_FOCAL, description="Focal length x, pixels.")]
Fy = Annotated[float, Query(**_FOCAL, description="Focal length y, pixels.")]
Cx = Annotated[float, Query(**_CENTRE, description="Principal point x, pixels.")]
Cy = Annotated[float, Query(**_CENTRE, description="Principal point y, pixels.")]
Size = Annotated[int | None, Query(gt=0, lt=2**31, description="Sensor image size (default 2 c + 1).")]
ColourQ = Annotated[Colour, Query(description="Colour block after xyz: uint8, float32 or none.")]


async def _cloud(request: Request, colour: Colour) -> tuple[bytes, bytes | None]:
    """The body split into xyz and colour bytes."""
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind != "application/octet-stream":
        raise InvalidInput("the points form needs Content-Type: application/octet-stream", "content-type")
    body = await request.body()
    per_point = _BYTES_PER_POINT[colour]
    if not body or len(body) % per_point:
        raise InvalidInput(
            f"body of {len(body)} bytes is not a whole number of {per_point}-byte points (colour={colour})",
            "body",
        )
    count = len(body) // per_point
    return body[: 12 * count], None if colour == "none" else body[12 * count :]


def _pose(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise InvalidInput("pose must be 16 comma-separated numbers (row-major 4x4)", "pose") from exc
    return values


@router.put(
    "/frames/{frame_id:path}/points",
    response_model=IngestOut,
    name="ingest_points",
    responses=ERRORS,
    openapi_extra=_BINARY_BODY,
)
async def ingest_points(
    map_id: str,
    frame_id: str,
    request: Request,
    ctx: Ctx,
    fx: Fx,
    fy: Fy,
    cx: Cx,
    cy: Cy,
    pose: Annotated[str, Query(description="16 comma-separated numbers, row-major 4x4 camera->map.")],
    colour: ColourQ = "uint8",
    width: Size = None,
    height: Size = None,
    timestamp: Annotated[float | None, Query(allow_inf_nan=False)] = None,
):
    """Add (or replace) one frame sent as a binary point cloud (see the module docstring)."""
    recognizer = ctx.require_recognizer()
    xyz, rgb = await _cloud(request, colour)
    frame = FrameInput(
        frame_id=frame_id,
        intrinsics=(fx, fy, cx, cy),
        pose=_pose(pose),
        timestamp=timestamp,
        points_xyz=xyz,
        points_rgb=rgb,
        image_size=(width, height) if width is not None and height is not None else None,
    )
    out = ingest_out(await ctx.call_staged("ingest", recognizer.ingest, map_id, [frame]), {})
    return out if out.stored else no_frame_stored(out.frames, request.url.path, in_body_list=False)


@router.post(
    "/localize/points",
    response_model=LocalizeOut,
    name="localize_points",
    responses=ERRORS,
    openapi_extra=_BINARY_BODY,
)
async def localize_points(
    map_id: str,
    request: Request,
    ctx: Ctx,
    fx: Fx,
    fy: Fy,
    cx: Cx,
    cy: Cy,
    colour: ColourQ = "uint8",
    width: Size = None,
    height: Size = None,
    top_n: Annotated[int | None, Query(ge=1, le=10_000)] = None,
    top_k: Annotated[int | None, Query(ge=1, le=10_000)] = None,
    rerank: bool = True,
    return_pose: bool = True,
) -> LocalizeOut:
    """Localize a query sent as a binary point cloud (see the module docstring)."""
    recognizer = ctx.require_recognizer()
    xyz, rgb = await _cloud(request, colour)
    frame = FrameInput(
        intrinsics=(fx, fy, cx, cy),
        points_xyz=xyz,
        points_rgb=rgb,
        image_size=(width, height) if width is not None and height is not None else None,
    )
    result = await ctx.call_staged(
        "localize",
        recognizer.localize,
        map_id,
        frame,
        top_n=top_n,
        top_k=top_k,
        rerank=rerank,
        return_pose=return_pose,
    )
    return localize_out(result)
