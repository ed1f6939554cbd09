"""What the recognizer answers, transport-neutral, and its one JSON form.

`to_json()` is the JSON object of a result: the REST response body (service/rest/convert.py validates it
against the OpenAPI models), the CLI's `--json` output and a batch job's JSON lines. The gRPC messages
are that object parsed by protobuf's json_format (placerec.v1 names its fields like it), and `from_json`
reads one back from a message (service/grpc/result_messages.py), so every transport says the same.
Absent values are null (None); gRPC leaves them unset, and empty strings read back as null.

Poses are 16 floats, row-major 4x4 camera->map, metres, OpenCV camera axes. Scores are
higher-is-better: `score` is the CSCC rerank score in (0, 1) (equal to `global_score` when the query
asked for rerank=false), `global_score` the cosine similarity of the global descriptors in [-1, 1].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

LOCALIZED = "LOCALIZED"
NOT_LOCALIZED = "NOT_LOCALIZED"


@dataclass(frozen=True)
class MapSummary:
    """A map as the service sees it; `compatible` is False when another model encoded it."""

    map_id: str
    frame_count: int
    version: int
    model_fingerprint: str
    size_bytes: int
    created_at: float
    compatible: bool

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the map (REST `MapOut`)."""
        return asdict(self)


@dataclass(frozen=True)
class IngestOutcome:
    """One frame of an ingest request: stored, or rejected with the reason and the field at fault.

    pose_correction: for a stored frame, the largest change of a pose entry made by projecting the
    given near-rigid pose onto SO(3) (0 for an exactly rigid one; None when rejected).
    """

    frame_id: str | None
    stored: bool
    error: str | None = None
    field: str | None = None
    pose_correction: float | None = None

    def to_json(self, index: int) -> dict[str, Any]:
        """The JSON object of the outcome; `index` is the frame's position in the request."""
        return {"index": index, **asdict(self)}


@dataclass(frozen=True)
class IngestResult:
    """All frames of one ingest request, in request order, and the map version after it."""

    outcomes: list[IngestOutcome]
    map_version: int
    timing_ms: dict[str, float] = field(default_factory=dict)

    @property
    def stored(self) -> int:
        """Number of frames stored."""
        return sum(o.stored for o in self.outcomes)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the request's outcome (REST `IngestOut`, `placerec ingest --json`)."""
        stored = self.stored
        return {
            "map_version": self.map_version,
            "stored": stored,
            "rejected": len(self.outcomes) - stored,
            "frames": [o.to_json(i) for i, o in enumerate(self.outcomes)],
            "timing_ms": dict(self.timing_ms),
        }


@dataclass(frozen=True)
class FrameMeta:
    """A stored frame's metadata (the record without its descriptors and points)."""

    frame_id: str
    pose: tuple[float, ...]
    intrinsics: dict[str, float]  # fx, fy, cx, cy, width, height
    timestamp: float | None
    model_fingerprint: str
    map_version: int
    num_points: int


@dataclass(frozen=True)
class Match:
    """One retrieved (and reranked) database frame."""

    frame_id: str
    score: float
    global_score: float
    pose: tuple[float, ...]
    # The share of the query's points this frame holds under the estimated pose, when the ranking ordered
    # the matches by it (pose_order "overlap", model.ranking); None otherwise.
    overlap: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the match (REST `MatchOut`)."""
        return {
            "frame_id": self.frame_id,
            "score": self.score,
            "global_score": self.global_score,
            "pose": list(self.pose),
            "overlap": self.overlap,
        }

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Match:
        """The match `to_json` (or a message's JSON, zero values omitted) describes."""
        return cls(
            body["frame_id"],
            float(body.get("score", 0.0)),
            float(body.get("global_score", 0.0)),
            tuple(float(v) for v in body.get("pose") or ()),
            None if body.get("overlap") is None else float(body["overlap"]),
        )


@dataclass(frozen=True)
class PoseEvidence:
    """What the pose of a LOCALIZED / NOT_LOCALIZED answer rests on.

    method: "keypoints" (RGB-D keypoints of the query matched with the candidates' stored ones, RANSAC,
        then point-to-plane ICP on the stored points) or "centres" (geometry only: the query's SCC
        centres matched with the candidate's, for maps stored without keypoints and queries without
        colour).
    candidate: frame id of the candidate the pose came from (None when no candidate verified).
    candidates_verified: candidates whose matches were counted; matches: putative correspondences with
        `candidate`; inliers: RANSAC inliers among them; inlier_ratio = inliers / matches.
    icp_fitness: share of query points within the ICP gate of the candidate's points after refinement;
        icp_rmse: point-to-plane RMS residual of those pairs, metres (None when ICP did not run).
    agreeing: verified candidates whose poses agree with the chosen one (itself included).
    note: why the geometry-only method was used, when it was (e.g. "the map has no keypoints").
    """

    method: str
    candidate: str | None
    candidates_verified: int
    matches: int
    inliers: int
    inlier_ratio: float
    icp_fitness: float | None = None
    icp_rmse: float | None = None
    agreeing: int = 0
    note: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the evidence (REST `PoseEvidenceOut`; an empty candidate or note as null)."""
        return {**asdict(self), "candidate": self.candidate or None, "note": self.note or None}

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> PoseEvidence:
        """The evidence `to_json` (or a message's JSON, zero values omitted) describes."""
        return cls(
            method=body.get("method", ""),
            candidate=body.get("candidate") or None,
            candidates_verified=int(body.get("candidates_verified", 0)),
            matches=int(body.get("matches", 0)),
            inliers=int(body.get("inliers", 0)),
            inlier_ratio=float(body.get("inlier_ratio", 0.0)),
            icp_fitness=body.get("icp_fitness"),
            icp_rmse=body.get("icp_rmse"),
            agreeing=int(body.get("agreeing", 0)),
            note=body.get("note") or None,
        )


@dataclass(frozen=True)
class LocalizeResult:
    """The answer to one query; `NOT_LOCALIZED` is an answer, not an error."""

    status: str
    matches: list[Match]
    map_version: int
    timing_ms: dict[str, float]
    pose: tuple[float, ...] | None = None
    pose_confidence: float | None = None
    inliers: int | None = None
    pose_candidate: str | None = None
    # Why the answer is NOT_LOCALIZED (failed criteria, e.g. "inliers 4 < 8"); empty when LOCALIZED.
    reasons: list[str] = field(default_factory=list)
    # The evidence of the pose stage (None when no pose was asked for or the map is empty).
    evidence: PoseEvidence | None = None

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the answer (REST `LocalizeOut`, `placerec localize --json`, batch lines)."""
        return {
            "status": self.status,
            "matches": [m.to_json() for m in self.matches],
            "pose": None if self.pose is None else list(self.pose),
            "pose_confidence": self.pose_confidence,
            "inliers": self.inliers,
            "pose_candidate": self.pose_candidate or None,
            "reasons": list(self.reasons),
            "map_version": self.map_version,
            "timing_ms": dict(self.timing_ms),
            "evidence": None if self.evidence is None else self.evidence.to_json(),
        }

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> LocalizeResult:
        """The answer `to_json` describes, or a LocalizeResponse's json_format form (zero values and unset
        fields omitted, int64 as a string)."""
        pose = body.get("pose")
        evidence = body.get("evidence")
        inliers = body.get("inliers")
        confidence = body.get("pose_confidence")
        return cls(
            status=body["status"],
            matches=[Match.from_json(m) for m in body.get("matches") or ()],
            map_version=int(body.get("map_version", 0)),
            timing_ms={k: float(v) for k, v in (body.get("timing_ms") or {}).items()},
            pose=tuple(float(v) for v in pose) if pose else None,
            pose_confidence=None if confidence is None else float(confidence),
            inliers=None if inliers is None else int(inliers),
            pose_candidate=body.get("pose_candidate") or None,
            reasons=list(body.get("reasons") or ()),
            evidence=None if evidence is None else PoseEvidence.from_json(evidence),
        )
