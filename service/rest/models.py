"""Request and response bodies of the REST API (pydantic; they are the OpenAPI schema at /docs).

Binary data travel as standard base64 strings. Poses are 16 numbers, row-major 4x4 camera->map,
metres, OpenCV camera axes (x right, y down, z forward). Scores are higher-is-better.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from index.names import MAP_NAME_PATTERN, MAX_FRAME_ID_LENGTH
from service.decode import MAX_PIXELS, MIN_FOCAL

# Hard caps of the schema; the served OpenAPI document states the (lower) configured limits
# (service/rest/openapi.py), which the routes enforce with 413.
MAX_FRAMES_CAP = 1024
MAX_TOP_CAP = 10_000
MAP_ID_PATTERN = MAP_NAME_PATTERN.pattern
# What the store accepts as a frame id (1-256 characters, no control characters), not ending in
# `/points`: /v1/maps/{map_id}/frames/{frame_id}/points is the points form of the frame `frame_id`.
FRAME_ID_PATTERN = rf"^(?!.*/points$)[^\x00-\x1f\x7f]{{1,{MAX_FRAME_ID_LENGTH}}}$"

# Non-finite floats (JSON NaN / Infinity, which Python's parser accepts) are refused at the schema.
# Python's re for patterns: the frame-id pattern needs a lookahead.
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, regex_engine="python-re")

Pose16 = list[float]


class IntrinsicsIn(BaseModel):
    """Pinhole intrinsics of the depth image, pixels."""

    model_config = _STRICT
    fx: float = Field(ge=MIN_FOCAL, le=MAX_PIXELS, description="Focal length x, pixels.")
    fy: float = Field(ge=MIN_FOCAL, le=MAX_PIXELS, description="Focal length y, pixels.")
    cx: float = Field(ge=-MAX_PIXELS, le=MAX_PIXELS, description="Principal point x, pixels.")
    cy: float = Field(ge=-MAX_PIXELS, le=MAX_PIXELS, description="Principal point y, pixels.")


class PointsIn(BaseModel):
    """A camera-frame point cloud instead of images."""

    model_config = _STRICT
    xyz: str = Field(description="base64 of float32 little-endian N x 3, metres, camera frame (OpenCV axes).")
    rgb: str | None = Field(None, description="base64 of uint8 N x 3 (0-255) or float32 N x 3 in [0, 1].")
    normals: str | None = Field(
        None, description="base64 of float32 N x 3 unit normals (validated; the service recomputes normals)."
    )
    width: int | None = Field(None, gt=0, lt=2**31, description="Sensor image width (default 2 cx + 1).")
    height: int | None = Field(None, gt=0, lt=2**31, description="Sensor image height (default 2 cy + 1).")


class FrameFields(BaseModel):
    """The fields of one RGB-D frame (images or points)."""

    model_config = _STRICT
    color: str | None = Field(None, description="base64 JPEG or PNG colour image (optional).")
    depth: str | None = Field(None, description="base64 16-bit single-channel PNG depth image.")
    depth_scale: float = Field(1000.0, gt=0, description="Depth units per metre (TUM 5000, most 1000).")
    intrinsics: IntrinsicsIn
    timestamp: float | None = Field(None, description="Capture time, seconds (any epoch).")
    points: PointsIn | None = Field(None, description="A point cloud instead of color + depth.")


class FrameIn(FrameFields):
    """One frame to add to a map (a pose is required)."""

    frame_id: str | None = Field(
        None,
        min_length=1,
        max_length=MAX_FRAME_ID_LENGTH,
        pattern=FRAME_ID_PATTERN,
        description="The frame's id in the map (default: generated); no control characters.",
    )
    pose: Pose16 = Field(min_length=16, max_length=16, description="Row-major 4x4 camera->map, metres.")


class IngestRequest(BaseModel):
    """Frames to add to a map in one commit."""

    model_config = _STRICT
    frames: list[FrameIn] = Field(
        min_length=1, max_length=MAX_FRAMES_CAP, description="The frames (at most max_frames_per_request)."
    )


class LocalizeRequest(FrameFields):
    """A query frame and how to answer it."""

    top_n: int | None = Field(
        None, ge=1, le=MAX_TOP_CAP, description="Retrieval candidates reranked (default 20)."
    )
    top_k: int | None = Field(
        None, ge=1, le=MAX_TOP_CAP, description="Matches returned (<= top_n; default min(5, top_n))."
    )
    rerank: bool = Field(True, description="Rerank the candidates with CSCC (else: global order).")
    return_pose: bool = Field(True, description="Estimate the query camera's pose in the map.")


class CreateMapRequest(BaseModel):
    """A new, empty map."""

    model_config = _STRICT
    map_id: str = Field(
        min_length=1,
        max_length=64,
        pattern=MAP_ID_PATTERN,
        description="Lower-case letters, digits, `_ . -`; starts with a letter or digit.",
    )


class MapOut(BaseModel):
    """A map."""

    map_id: str
    frame_count: int
    version: int
    model_fingerprint: str
    size_bytes: int
    created_at: float
    compatible: bool = Field(description="False when another model encoded the map (it is not served).")


class MapList(BaseModel):
    """The maps the caller may read."""

    maps: list[MapOut]


class FrameOutcome(BaseModel):
    """What happened to one frame of an ingest request."""

    index: int = Field(description="Position of the frame in the request.")
    frame_id: str | None
    stored: bool
    error: str | None = None
    field: str | None = Field(None, description="The frame's field at fault, e.g. `depth`, `pose`.")
    pose_correction: float | None = Field(
        None,
        description="Stored frames: the largest change of a pose entry made by projecting the given pose "
        "onto a rotation (SVD); poses within 1e-2 of rigid (|det R - 1|, max |R^T R - I|) are accepted "
        "and stored projected, others rejected. Null for rejected frames.",
    )


class IngestOut(BaseModel):
    """The outcome of an ingest request, per frame."""

    map_version: int
    stored: int
    rejected: int
    frames: list[FrameOutcome]
    timing_ms: dict[str, float]


class FrameIntrinsicsOut(BaseModel):
    """Stored intrinsics and image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class FrameOut(BaseModel):
    """A stored frame's record (descriptors and points left out)."""

    frame_id: str
    pose: Pose16
    intrinsics: FrameIntrinsicsOut
    timestamp: float | None
    model_fingerprint: str
    map_version: int
    num_points: int


class DeletedOut(BaseModel):
    """The map version after a deletion."""

    map_version: int


class MatchOut(BaseModel):
    """A matching database frame."""

    frame_id: str
    score: float = Field(description="CSCC rerank score in (0, 1) (the global score when rerank=false).")
    global_score: float = Field(description="Cosine similarity of the global descriptors, [-1, 1].")
    pose: Pose16 = Field(description="The matched frame's stored camera->map pose.")
    overlap: float | None = Field(
        None,
        description="Share of the query's points that this frame holds under the estimated pose, [0, 1]; "
        "set when the matches are ordered by it (the model's ranking, pose_order 'overlap', after a "
        "keypoint pose), else null.",
    )


class PoseEvidenceOut(BaseModel):
    """What the pose of an answer (or its refusal) rests on: the geometric verification of the candidates."""

    method: str = Field(
        description="`keypoints`: the query's RGB-D keypoints matched with the candidates' stored ones, 3D "
        "RANSAC, then point-to-plane ICP on the stored points; `centres`: geometry only, the query's SCC "
        "centres matched with the candidate's (maps stored without keypoints, queries without colour)."
    )
    candidate: str | None = Field(
        None, description="Frame id of the candidate the pose came from; null when no candidate verified."
    )
    candidates_verified: int = Field(description="Candidates whose matches were counted.")
    matches: int = Field(description="Putative correspondences between the query and `candidate`.")
    inliers: int = Field(description="RANSAC inliers among those matches.")
    inlier_ratio: float = Field(description="inliers / matches, in [0, 1].")
    icp_fitness: float | None = Field(
        None,
        description="Share of query points within the ICP gate of the candidate's points after refinement, "
        "in [0, 1]; null when ICP did not run.",
    )
    icp_rmse: float | None = Field(
        None,
        description="Point-to-plane RMS residual of those point pairs, metres; null when ICP did not run.",
    )
    agreeing: int = Field(
        0, description="Verified candidates whose poses agree with the chosen one (itself included)."
    )
    note: str | None = Field(
        None,
        description="Why the geometry-only method was used, when it was (e.g. `the map has no keypoints`); "
        "else null.",
    )


class LocalizeOut(BaseModel):
    """The answer to a query (NOT_LOCALIZED is an answer, not an error)."""

    status: Literal["LOCALIZED", "NOT_LOCALIZED"]
    matches: list[MatchOut]
    pose: Pose16 | None = Field(None, description="Estimated query camera->map pose, when available.")
    pose_confidence: float | None = Field(
        None,
        description="Calibrated probability that the pose is within 10 cm / 10 degrees of the truth (keypoint "
        "verification; the model folder's localization.json, model card); None without a pose and for the "
        "geometry-only (centres) method, whose confidence is not calibrated.",
    )
    inliers: int | None = Field(
        None, description="RANSAC inliers of the pose (keypoint or centre matches, see evidence.method)."
    )
    pose_candidate: str | None = Field(None, description="The match the pose was registered against.")
    reasons: list[str] = Field(default_factory=list, description="Why NOT_LOCALIZED: the failed criteria.")
    map_version: int
    timing_ms: dict[str, float] = Field(
        description="Milliseconds per stage: decode, preprocess, embed, search, rerank, fetch (the matches' stored poses and points), pose, total."
    )
    evidence: PoseEvidenceOut | None = Field(
        None,
        description="The geometric verification the answer rests on (LOCALIZED or NOT_LOCALIZED); null when "
        "no pose was asked for or the map is empty.",
    )


class Problem(BaseModel):
    """An RFC 9457 problem detail (media type application/problem+json)."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    field: str | None = Field(None, description="The request field at fault, when there is one.")
    request_id: str | None = None
    errors: list[dict] | None = Field(
        None, description="Per-field (validation, at most 20) or per-frame details."
    )
    errors_omitted: int | None = Field(None, description="Validation errors left out of `errors`.")
