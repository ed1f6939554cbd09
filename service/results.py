"""What the recognizer answers, transport-neutral (REST and gRPC turn these into their own messages).

Poses are 16 floats, row-major 4x4 camera->map, metres, OpenCV camera axes. Scores are
higher-is-better: `score` is the CSCC rerank score in (0, 1) (equal to `global_score` when the query
asked for rerank=false), `global_score` the cosine similarity of the global descriptors in [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
