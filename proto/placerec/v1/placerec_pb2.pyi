from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Intrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ...) -> None: ...

class Points(_message.Message):
    __slots__ = ("xyz", "rgb", "normals", "image_width", "image_height")
    XYZ_FIELD_NUMBER: _ClassVar[int]
    RGB_FIELD_NUMBER: _ClassVar[int]
    NORMALS_FIELD_NUMBER: _ClassVar[int]
    IMAGE_WIDTH_FIELD_NUMBER: _ClassVar[int]
    IMAGE_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    xyz: bytes
    rgb: bytes
    normals: bytes
    image_width: int
    image_height: int
    def __init__(self, xyz: _Optional[bytes] = ..., rgb: _Optional[bytes] = ..., normals: _Optional[bytes] = ..., image_width: _Optional[int] = ..., image_height: _Optional[int] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("frame_id", "color", "depth", "depth_scale", "intrinsics", "pose", "timestamp", "points")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    COLOR_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    DEPTH_SCALE_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    color: bytes
    depth: bytes
    depth_scale: float
    intrinsics: Intrinsics
    pose: _containers.RepeatedScalarFieldContainer[float]
    timestamp: float
    points: Points
    def __init__(self, frame_id: _Optional[str] = ..., color: _Optional[bytes] = ..., depth: _Optional[bytes] = ..., depth_scale: _Optional[float] = ..., intrinsics: _Optional[_Union[Intrinsics, _Mapping]] = ..., pose: _Optional[_Iterable[float]] = ..., timestamp: _Optional[float] = ..., points: _Optional[_Union[Points, _Mapping]] = ...) -> None: ...

class MapInfo(_message.Message):
    __slots__ = ("map_id", "frame_count", "version", "model_fingerprint", "size_bytes", "created_at", "compatible")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_COUNT_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    MODEL_FINGERPRINT_FIELD_NUMBER: _ClassVar[int]
    SIZE_BYTES_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_FIELD_NUMBER: _ClassVar[int]
    COMPATIBLE_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    frame_count: int
    version: int
    model_fingerprint: str
    size_bytes: int
    created_at: float
    compatible: bool
    def __init__(self, map_id: _Optional[str] = ..., frame_count: _Optional[int] = ..., version: _Optional[int] = ..., model_fingerprint: _Optional[str] = ..., size_bytes: _Optional[int] = ..., created_at: _Optional[float] = ..., compatible: _Optional[bool] = ...) -> None: ...

class CreateMapRequest(_message.Message):
    __slots__ = ("map_id",)
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    def __init__(self, map_id: _Optional[str] = ...) -> None: ...

class ListMapsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListMapsResponse(_message.Message):
    __slots__ = ("maps",)
    MAPS_FIELD_NUMBER: _ClassVar[int]
    maps: _containers.RepeatedCompositeFieldContainer[MapInfo]
    def __init__(self, maps: _Optional[_Iterable[_Union[MapInfo, _Mapping]]] = ...) -> None: ...

class GetMapRequest(_message.Message):
    __slots__ = ("map_id",)
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    def __init__(self, map_id: _Optional[str] = ...) -> None: ...

class DeleteMapRequest(_message.Message):
    __slots__ = ("map_id",)
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    def __init__(self, map_id: _Optional[str] = ...) -> None: ...

class DeleteMapResponse(_message.Message):
    __slots__ = ("map_id",)
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    def __init__(self, map_id: _Optional[str] = ...) -> None: ...

class IngestFramesRequest(_message.Message):
    __slots__ = ("map_id", "frames")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    frames: _containers.RepeatedCompositeFieldContainer[Frame]
    def __init__(self, map_id: _Optional[str] = ..., frames: _Optional[_Iterable[_Union[Frame, _Mapping]]] = ...) -> None: ...

class FrameOutcome(_message.Message):
    __slots__ = ("frame_id", "stored", "error", "field", "index", "pose_correction")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    STORED_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    POSE_CORRECTION_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    stored: bool
    error: str
    field: str
    index: int
    pose_correction: float
    def __init__(self, frame_id: _Optional[str] = ..., stored: _Optional[bool] = ..., error: _Optional[str] = ..., field: _Optional[str] = ..., index: _Optional[int] = ..., pose_correction: _Optional[float] = ...) -> None: ...

class IngestFramesResponse(_message.Message):
    __slots__ = ("map_id", "outcomes", "stored_count", "rejected_count", "map_version", "timing_ms")
    class TimingMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    OUTCOMES_FIELD_NUMBER: _ClassVar[int]
    STORED_COUNT_FIELD_NUMBER: _ClassVar[int]
    REJECTED_COUNT_FIELD_NUMBER: _ClassVar[int]
    MAP_VERSION_FIELD_NUMBER: _ClassVar[int]
    TIMING_MS_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    outcomes: _containers.RepeatedCompositeFieldContainer[FrameOutcome]
    stored_count: int
    rejected_count: int
    map_version: int
    timing_ms: _containers.ScalarMap[str, float]
    def __init__(self, map_id: _Optional[str] = ..., outcomes: _Optional[_Iterable[_Union[FrameOutcome, _Mapping]]] = ..., stored_count: _Optional[int] = ..., rejected_count: _Optional[int] = ..., map_version: _Optional[int] = ..., timing_ms: _Optional[_Mapping[str, float]] = ...) -> None: ...

class GetFrameRequest(_message.Message):
    __slots__ = ("map_id", "frame_id")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    frame_id: str
    def __init__(self, map_id: _Optional[str] = ..., frame_id: _Optional[str] = ...) -> None: ...

class FrameInfo(_message.Message):
    __slots__ = ("map_id", "frame_id", "pose", "intrinsics", "image_width", "image_height", "timestamp", "model_fingerprint", "num_points", "map_version")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    IMAGE_WIDTH_FIELD_NUMBER: _ClassVar[int]
    IMAGE_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    MODEL_FINGERPRINT_FIELD_NUMBER: _ClassVar[int]
    NUM_POINTS_FIELD_NUMBER: _ClassVar[int]
    MAP_VERSION_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    frame_id: str
    pose: _containers.RepeatedScalarFieldContainer[float]
    intrinsics: Intrinsics
    image_width: int
    image_height: int
    timestamp: float
    model_fingerprint: str
    num_points: int
    map_version: int
    def __init__(self, map_id: _Optional[str] = ..., frame_id: _Optional[str] = ..., pose: _Optional[_Iterable[float]] = ..., intrinsics: _Optional[_Union[Intrinsics, _Mapping]] = ..., image_width: _Optional[int] = ..., image_height: _Optional[int] = ..., timestamp: _Optional[float] = ..., model_fingerprint: _Optional[str] = ..., num_points: _Optional[int] = ..., map_version: _Optional[int] = ...) -> None: ...

class DeleteFrameRequest(_message.Message):
    __slots__ = ("map_id", "frame_id")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    frame_id: str
    def __init__(self, map_id: _Optional[str] = ..., frame_id: _Optional[str] = ...) -> None: ...

class DeleteFrameResponse(_message.Message):
    __slots__ = ("map_id", "frame_id", "map_version")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    MAP_VERSION_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    frame_id: str
    map_version: int
    def __init__(self, map_id: _Optional[str] = ..., frame_id: _Optional[str] = ..., map_version: _Optional[int] = ...) -> None: ...

class LocalizeRequest(_message.Message):
    __slots__ = ("map_id", "frame", "top_n", "top_k", "rerank", "return_pose", "request_id")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    TOP_N_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    RERANK_FIELD_NUMBER: _ClassVar[int]
    RETURN_POSE_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    frame: Frame
    top_n: int
    top_k: int
    rerank: bool
    return_pose: bool
    request_id: str
    def __init__(self, map_id: _Optional[str] = ..., frame: _Optional[_Union[Frame, _Mapping]] = ..., top_n: _Optional[int] = ..., top_k: _Optional[int] = ..., rerank: _Optional[bool] = ..., return_pose: _Optional[bool] = ..., request_id: _Optional[str] = ...) -> None: ...

class Match(_message.Message):
    __slots__ = ("frame_id", "score", "global_score", "pose", "overlap")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    GLOBAL_SCORE_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    OVERLAP_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    score: float
    global_score: float
    pose: _containers.RepeatedScalarFieldContainer[float]
    overlap: float
    def __init__(self, frame_id: _Optional[str] = ..., score: _Optional[float] = ..., global_score: _Optional[float] = ..., pose: _Optional[_Iterable[float]] = ..., overlap: _Optional[float] = ...) -> None: ...

class LocalizeResponse(_message.Message):
    __slots__ = ("status", "matches", "pose", "pose_confidence", "inliers", "map_version", "timing_ms", "request_id", "pose_candidate", "reasons", "evidence")
    class Status(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        STATUS_UNSPECIFIED: _ClassVar[LocalizeResponse.Status]
        LOCALIZED: _ClassVar[LocalizeResponse.Status]
        NOT_LOCALIZED: _ClassVar[LocalizeResponse.Status]
    STATUS_UNSPECIFIED: LocalizeResponse.Status
    LOCALIZED: LocalizeResponse.Status
    NOT_LOCALIZED: LocalizeResponse.Status
    class TimingMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    STATUS_FIELD_NUMBER: _ClassVar[int]
    MATCHES_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    POSE_CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    INLIERS_FIELD_NUMBER: _ClassVar[int]
    MAP_VERSION_FIELD_NUMBER: _ClassVar[int]
    TIMING_MS_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    POSE_CANDIDATE_FIELD_NUMBER: _ClassVar[int]
    REASONS_FIELD_NUMBER: _ClassVar[int]
    EVIDENCE_FIELD_NUMBER: _ClassVar[int]
    status: LocalizeResponse.Status
    matches: _containers.RepeatedCompositeFieldContainer[Match]
    pose: _containers.RepeatedScalarFieldContainer[float]
    pose_confidence: float
    inliers: int
    map_version: int
    timing_ms: _containers.ScalarMap[str, float]
    request_id: str
    pose_candidate: str
    reasons: _containers.RepeatedScalarFieldContainer[str]
    evidence: PoseEvidence
    def __init__(self, status: _Optional[_Union[LocalizeResponse.Status, str]] = ..., matches: _Optional[_Iterable[_Union[Match, _Mapping]]] = ..., pose: _Optional[_Iterable[float]] = ..., pose_confidence: _Optional[float] = ..., inliers: _Optional[int] = ..., map_version: _Optional[int] = ..., timing_ms: _Optional[_Mapping[str, float]] = ..., request_id: _Optional[str] = ..., pose_candidate: _Optional[str] = ..., reasons: _Optional[_Iterable[str]] = ..., evidence: _Optional[_Union[PoseEvidence, _Mapping]] = ...) -> None: ...

class PoseEvidence(_message.Message):
    __slots__ = ("method", "candidate", "candidates_verified", "matches", "inliers", "inlier_ratio", "icp_fitness", "icp_rmse", "agreeing", "note")
    METHOD_FIELD_NUMBER: _ClassVar[int]
    CANDIDATE_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_VERIFIED_FIELD_NUMBER: _ClassVar[int]
    MATCHES_FIELD_NUMBER: _ClassVar[int]
    INLIERS_FIELD_NUMBER: _ClassVar[int]
    INLIER_RATIO_FIELD_NUMBER: _ClassVar[int]
    ICP_FITNESS_FIELD_NUMBER: _ClassVar[int]
    ICP_RMSE_FIELD_NUMBER: _ClassVar[int]
    AGREEING_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    method: str
    candidate: str
    candidates_verified: int
    matches: int
    inliers: int
    inlier_ratio: float
    icp_fitness: float
    icp_rmse: float
    agreeing: int
    note: str
    def __init__(self, method: _Optional[str] = ..., candidate: _Optional[str] = ..., candidates_verified: _Optional[int] = ..., matches: _Optional[int] = ..., inliers: _Optional[int] = ..., inlier_ratio: _Optional[float] = ..., icp_fitness: _Optional[float] = ..., icp_rmse: _Optional[float] = ..., agreeing: _Optional[int] = ..., note: _Optional[str] = ...) -> None: ...

class ItemError(_message.Message):
    __slots__ = ("code", "message", "field")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    code: str
    message: str
    field: str
    def __init__(self, code: _Optional[str] = ..., message: _Optional[str] = ..., field: _Optional[str] = ...) -> None: ...

class LocalizeStreamResponse(_message.Message):
    __slots__ = ("request_id", "result", "error")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    RESULT_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    result: LocalizeResponse
    error: ItemError
    def __init__(self, request_id: _Optional[str] = ..., result: _Optional[_Union[LocalizeResponse, _Mapping]] = ..., error: _Optional[_Union[ItemError, _Mapping]] = ...) -> None: ...
