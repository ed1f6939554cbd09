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
    """One frame of an ingest request: stored, or rejected with the reason and the field at fault."""

    frame_id: str | None
    stored: bool
    error: str | None = None
    field: str | None = None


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
