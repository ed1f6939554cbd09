"""REST bodies <-> the recognizer's transport-neutral types (base64 decoding, field names)."""

from __future__ import annotations

import base64
import binascii

from service.errors import InvalidInput
from service.frames import FrameInput
from service.rest.models import (
    FrameFields,
    FrameIn,
    FrameIntrinsicsOut,
    FrameOut,
    IngestOut,
    LocalizeOut,
    MapOut,
)
from service.results import FrameMeta, IngestOutcome, IngestResult, LocalizeResult, MapSummary


def b64(value: str | None, field: str) -> bytes | None:
    """Standard base64 (padding required, no whitespace inside) -> bytes; InvalidInput naming `field`."""
    if value is None:
        return None
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidInput(f"{field} is not valid base64 ({exc})", field) from exc


def frame_input(body: FrameFields, prefix: str = "") -> FrameInput:
    """A frame body (ingest item or localize query) -> FrameInput; base64 errors name `prefix` + field."""
    points = body.points
    image_size = None
    if points is not None and points.width is not None and points.height is not None:
        image_size = (points.width, points.height)
    k = body.intrinsics
    return FrameInput(
        frame_id=getattr(body, "frame_id", None),
        color=b64(body.color, prefix + "color"),
        depth=b64(body.depth, prefix + "depth"),
        depth_scale=body.depth_scale,
        intrinsics=(k.fx, k.fy, k.cx, k.cy),
        pose=tuple(body.pose) if isinstance(body, FrameIn) else None,
        timestamp=body.timestamp,
        points_xyz=None if points is None else b64(points.xyz, prefix + "points.xyz"),
        points_rgb=None if points is None else b64(points.rgb, prefix + "points.rgb"),
        points_normals=None if points is None else b64(points.normals, prefix + "points.normals"),
        image_size=image_size,
    )


def map_out(summary: MapSummary) -> MapOut:
    """MapSummary -> response body."""
    return MapOut(**summary.__dict__)


def ingest_out(result: IngestResult, rejected_before: dict[int, IngestOutcome]) -> IngestOut:
    """IngestResult (+ frames rejected while decoding their JSON, by request index) -> response body."""
    it = iter(result.outcomes)
    total = len(result.outcomes) + len(rejected_before)
    outcomes = [rejected_before[i] if i in rejected_before else next(it) for i in range(total)]
    return IngestOut.model_validate(IngestResult(outcomes, result.map_version, result.timing_ms).to_json())


def frame_out(meta: FrameMeta) -> FrameOut:
    """FrameMeta -> response body."""
    return FrameOut(
        frame_id=meta.frame_id,
        pose=list(meta.pose),
        intrinsics=FrameIntrinsicsOut(**meta.intrinsics),
        timestamp=meta.timestamp,
        model_fingerprint=meta.model_fingerprint,
        map_version=meta.map_version,
        num_points=meta.num_points,
    )


def localize_out(result: LocalizeResult) -> LocalizeOut:
    """LocalizeResult -> response body (its JSON form, service/results.py, checked against the model)."""
    return LocalizeOut.model_validate(result.to_json())
