"""Recognizer results (`service.results`) -> placerec.v1 messages, and localize responses -> JSON dicts.

The JSON form is the REST response's shape (``status`` as its name, ``pose`` as 16 numbers or null,
``evidence`` an object or null with unset optional fields as null), so a batch job's JSON lines read the
same whichever transport produced them.
"""

from __future__ import annotations

from typing import Any

from proto.placerec.v1 import placerec_pb2 as pb
from service.results import FrameMeta, IngestOutcome, LocalizeResult, MapSummary, PoseEvidence

_STATUS = {name: pb.LocalizeResponse.Status.Value(name) for name in ("LOCALIZED", "NOT_LOCALIZED")}


def map_info(summary: MapSummary) -> pb.MapInfo:
    """A MapSummary as MapInfo."""
    return pb.MapInfo(
        map_id=summary.map_id,
        frame_count=summary.frame_count,
        version=summary.version,
        model_fingerprint=summary.model_fingerprint,
        size_bytes=summary.size_bytes,
        created_at=summary.created_at,
        compatible=summary.compatible,
    )


def frame_info(map_id: str, meta: FrameMeta) -> pb.FrameInfo:
    """A stored frame's FrameMeta as FrameInfo."""
    k = meta.intrinsics
    message = pb.FrameInfo(
        map_id=map_id,
        frame_id=meta.frame_id,
        pose=list(meta.pose),
        intrinsics=pb.Intrinsics(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"]),
        image_width=int(k.get("width", 0)),
        image_height=int(k.get("height", 0)),
        model_fingerprint=meta.model_fingerprint,
        num_points=meta.num_points,
        map_version=meta.map_version,
    )
    if meta.timestamp is not None:
        message.timestamp = meta.timestamp
    return message


def frame_outcome(outcome: IngestOutcome, index: int) -> pb.FrameOutcome:
    """One ingested frame's outcome; ``index`` is its position in the call."""
    return pb.FrameOutcome(
        index=index,
        frame_id=outcome.frame_id or "",
        stored=outcome.stored,
        error=outcome.error or "",
        field=outcome.field or "",
        pose_correction=outcome.pose_correction or 0.0,
    )


def pose_evidence(evidence: PoseEvidence) -> pb.PoseEvidence:
    """A PoseEvidence as its message (None candidate / note as empty strings, None ICP figures unset)."""
    message = pb.PoseEvidence(
        method=evidence.method,
        candidate=evidence.candidate or "",
        candidates_verified=evidence.candidates_verified,
        matches=evidence.matches,
        inliers=evidence.inliers,
        inlier_ratio=evidence.inlier_ratio,
        agreeing=evidence.agreeing,
        note=evidence.note or "",
    )
    if evidence.icp_fitness is not None:
        message.icp_fitness = evidence.icp_fitness
    if evidence.icp_rmse is not None:
        message.icp_rmse = evidence.icp_rmse
    return message


def localize_response(result: LocalizeResult, request_id: str = "") -> pb.LocalizeResponse:
    """A LocalizeResult as LocalizeResponse, echoing ``request_id``."""
    message = pb.LocalizeResponse(
        status=_STATUS[result.status],
        matches=[
            pb.Match(frame_id=m.frame_id, score=m.score, global_score=m.global_score, pose=list(m.pose))
            for m in result.matches
        ],
        pose=list(result.pose) if result.pose is not None else [],
        map_version=result.map_version,
        timing_ms=result.timing_ms,
        request_id=request_id,
        pose_candidate=result.pose_candidate or "",
        reasons=list(result.reasons),
    )
    if result.pose_confidence is not None:
        message.pose_confidence = result.pose_confidence
    if result.inliers is not None:
        message.inliers = result.inliers
    if result.evidence is not None:
        message.evidence.CopyFrom(pose_evidence(result.evidence))
    return message


def pose_evidence_dict(message: pb.PoseEvidence) -> dict[str, Any]:
    """A PoseEvidence message as the REST `evidence` object (empty strings and unset figures as null)."""
    return {
        "method": message.method,
        "candidate": message.candidate or None,
        "candidates_verified": message.candidates_verified,
        "matches": message.matches,
        "inliers": message.inliers,
        "inlier_ratio": message.inlier_ratio,
        "icp_fitness": message.icp_fitness if message.HasField("icp_fitness") else None,
        "icp_rmse": message.icp_rmse if message.HasField("icp_rmse") else None,
        "agreeing": message.agreeing,
        "note": message.note or None,
    }


def localize_response_dict(message: pb.LocalizeResponse) -> dict[str, Any]:
    """A LocalizeResponse as the REST localize response's JSON object (absent values as null)."""
    return {
        "status": pb.LocalizeResponse.Status.Name(message.status),
        "matches": [
            {
                "frame_id": m.frame_id,
                "score": m.score,
                "global_score": m.global_score,
                "pose": list(m.pose) or None,
            }
            for m in message.matches
        ],
        "pose": list(message.pose) or None,
        "pose_confidence": message.pose_confidence if message.HasField("pose_confidence") else None,
        "inliers": message.inliers if message.HasField("inliers") else None,
        "pose_candidate": message.pose_candidate or None,
        "reasons": list(message.reasons),
        "map_version": message.map_version,
        "timing_ms": dict(message.timing_ms),
        "evidence": pose_evidence_dict(message.evidence) if message.HasField("evidence") else None,
    }
