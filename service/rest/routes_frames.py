"""Frames: POST /v1/maps/{map_id}/frames, GET/DELETE /v1/maps/{map_id}/frames/{frame_id}."""

from __future__ import annotations

from fastapi import APIRouter, Request
from starlette.convertors import PathConvertor, register_url_convertor

from service.errors import InvalidInput
from service.rest.context import Ctx
from service.rest.convert import frame_input, frame_out, ingest_out
from service.rest.models import DeletedOut, FrameOut, IngestOut, IngestRequest
from service.rest.problems import ERRORS, no_frame_stored
from service.results import IngestOutcome

router = APIRouter(prefix="/v1/maps/{map_id}/frames", tags=["frames"])


class FrameIdConvertor(PathConvertor):
    """A frame id in a path: may hold `/` (7-Scenes ids are `seq-01/frame-000000`) but not end in
    `/points`, so `.../frames/{frame_id}/points` names only the points form (routes_points.py)."""

    regex = r"(?!.*/points$).+"


register_url_convertor("frame_id", FrameIdConvertor())


@router.post("", response_model=IngestOut, name="ingest_frames", responses=ERRORS)
async def ingest_frames(map_id: str, body: IngestRequest, request: Request, ctx: Ctx):
    """Add frames (images or points, each with a pose) to a map in one commit.

    Each frame is stored or rejected with the reason and the field at fault; valid frames are stored
    even when others are rejected. When no frame could be stored, the answer is a 422 problem whose
    `errors` list every frame's reason. A frame id already in the map is replaced.
    """
    recognizer = ctx.require_recognizer()
    # Before base64 decoding, and on every frame sent: ingest sees only the frames that decoded.
    recognizer.check_frame_count(len(body.frames))

    def run(check) -> IngestOut:
        # base64 decoding runs here, on a worker thread, so the event loop only parses JSON.
        frames = []
        rejected: dict[int, IngestOutcome] = {}
        for index, item in enumerate(body.frames):
            try:
                frames.append(frame_input(item))
            except InvalidInput as exc:
                rejected[index] = IngestOutcome(item.frame_id, False, exc.message, exc.field)
        return ingest_out(recognizer.ingest(map_id, frames, check=check), rejected)

    out = await ctx.call_staged("ingest", run)
    return out if out.stored else no_frame_stored(out.frames, request.url.path)


@router.get("/{frame_id:frame_id}", response_model=FrameOut, name="get_frame", responses=ERRORS)
async def get_frame(map_id: str, frame_id: str, request: Request, ctx: Ctx) -> FrameOut:
    """A stored frame's pose, intrinsics, timestamp and model fingerprint."""
    return frame_out(await ctx.call(ctx.require_recognizer().get_frame, map_id, frame_id))


@router.delete("/{frame_id:frame_id}", response_model=DeletedOut, name="delete_frame", responses=ERRORS)
async def delete_frame(map_id: str, frame_id: str, request: Request, ctx: Ctx) -> DeletedOut:
    """Delete one frame; returns the new map version."""
    return DeletedOut(map_version=await ctx.call(ctx.require_recognizer().delete_frame, map_id, frame_id))
