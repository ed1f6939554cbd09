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
    MatchOut,
    PoseEvidenceOut,
)
from service.rest.models import FrameOutcome as FrameOutcomeOut
from service.results import FrameMeta, IngestResult, LocalizeResult, MapSummary, PoseEvidence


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


def ingest_out(result: IngestResult, rejected_before: dict[int, FrameOutcomeOut]) -> IngestOut:
    """IngestResult (+ frames rejected while decoding their JSON) -> response body, in request order."""
    outcomes: list[FrameOutcomeOut] = []
    it = iter(result.outcomes)
    total = len(result.outcomes) + len(rejected_before)
    for index in range(total):
        if index in rejected_before:
            outcomes.append(rejected_before[index])
            continue
        o = next(it)
        outcomes.append(
            FrameOutcomeOut(
                index=index,
                frame_id=o.frame_id,
                stored=o.stored,
                error=o.error,
                field=o.field,
                pose_correction=o.pose_correction,
            )
        )
    stored = sum(o.stored for o in outcomes)
    return IngestOut(
        map_version=result.map_version,
        stored=stored,
        rejected=len(outcomes) - stored,
        frames=outcomes,
        timing_ms=result.timing_ms,
    )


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


def evidence_out(evidence: PoseEvidence) -> PoseEvidenceOut:
    """PoseEvidence -> its response object (an empty candidate or note as null, as over gRPC)."""
    return PoseEvidenceOut(
        method=evidence.method,
        candidate=evidence.candidate or None,
        candidates_verified=evidence.candidates_verified,
        matches=evidence.matches,
        inliers=evidence.inliers,
        inlier_ratio=evidence.inlier_ratio,
        icp_fitness=evidence.icp_fitness,
        icp_rmse=evidence.icp_rmse,
        agreeing=evidence.agreeing,
        note=evidence.note or None,
    )


def localize_out(result: LocalizeResult) -> LocalizeOut:
    """LocalizeResult -> response body."""
    return LocalizeOut(
        status=result.status,  # type: ignore[arg-type]
        matches=[
            MatchOut(frame_id=m.frame_id, score=m.score, global_score=m.global_score, pose=list(m.pose))
            for m in result.matches
        ],
        pose=None if result.pose is None else list(result.pose),
        pose_confidence=result.pose_confidence,
        inliers=result.inliers,
        pose_candidate=result.pose_candidate,
        reasons=result.reasons,
        map_version=result.map_version,
        timing_ms=result.timing_ms,
        evidence=None if result.evidence is None else evidence_out(result.evidence),
    )
