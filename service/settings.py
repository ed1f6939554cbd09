"""Service settings (pydantic-settings): every knob of `placerec serve`, from flags or ``PLACEREC_*``.

Environment variables use the prefix ``PLACEREC_`` and the nested delimiter ``__``, e.g.
``PLACEREC_STORE=/data``, ``PLACEREC_HTTP_PORT=0`` (0 picks a free port), ``PLACEREC_API_KEYS='["k1 read:*"]'``.
Settings name artifacts and runtime knobs, never the architecture (that travels with the model folder).

The localization decision: with a pose, the model folder's calibrated operating point decides
(localization.json; `keypoint_min_*`, `pose_min_*` override single values); without one
(return_pose=false), the best match must score at least the threshold of the score it is ranked by
(`localize_threshold`, `global_threshold`).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The model folder `placerec serve` runs by default (model/weights/<name>). The previous one,
#: model/weights/cpu, stays shipped: cpu_fast's weights come from its checkpoint, and maps ingested with
#: it are served with `--model-dir model/weights/cpu` until they are re-ingested (docs/model_card.md).
SHIPPED_MODEL = "cpu_fast"


def shipped_model_dir() -> Path:
    """The folder of the shipped CPU model, ``model/weights/<SHIPPED_MODEL>`` of the installed package.

    Found without importing `model` (serving stays light); the folder may not exist yet, which
    `Recognizer.open` reports clearly.
    """
    spec = importlib.util.find_spec("model")
    if spec is None or not spec.submodule_search_locations:
        return Path("model") / "weights" / SHIPPED_MODEL
    return Path(next(iter(spec.submodule_search_locations))) / "weights" / SHIPPED_MODEL


def shipped_model_named(fingerprint: str) -> Path | None:
    """The shipped model folder (model/weights/*) whose model has this fingerprint, if one has it.

    Read from the encoder sidecars only (JSON), so a refusal can say which folder serves an old map.
    """
    root = shipped_model_dir().parent
    for sidecar in sorted(root.glob("*/encoder.onnx.json")):
        try:
            if json.loads(sidecar.read_text(encoding="utf-8")).get("fingerprint") == fingerprint:
                return sidecar.parent
        except (OSError, ValueError):
            continue
    return None


class Settings(BaseSettings):
    """Everything `placerec serve` can be told; see the module docstring for the environment form."""

    model_config = SettingsConfigDict(env_prefix="PLACEREC_", env_nested_delimiter="__", extra="ignore")

    store: Path = Field(Path("placerec-store"), description="Folder of the embedded map store.")
    model_dir: Path = Field(default_factory=shipped_model_dir, description="Exported model folder.")
    host: str = Field("127.0.0.1", description="Interface both servers bind.")
    http_port: int = Field(8000, ge=0, le=65535, description="REST port; 0 picks a free one.")
    grpc_port: int = Field(50051, ge=0, le=65535, description="gRPC port; 0 picks a free one.")
    enable_grpc: bool = Field(True, description="Start the gRPC server beside REST.")
    api_key_file: Path | None = Field(None, description="File of API keys: one `KEY SCOPE...` per line.")
    api_keys: list[str] = Field(
        default_factory=list, description="API keys given inline, each `KEY SCOPE...` like a file line."
    )
    auth: Literal["auto", "required", "off"] = Field(
        "auto",
        description="Without any key: `auto` serves unauthenticated, `required` refuses to start (the "
        "Docker image), `off` serves unauthenticated and refuses keys beside it.",
    )
    intra_op_threads: int = Field(1, ge=1, description="ONNX Runtime threads per inference.")
    worker_threads: int = Field(4, ge=1, description="Threads running recognizer calls for both transports.")
    parallel_stages: bool = Field(
        True,
        description="Decode depth and colour, and compute normals and the sampling pyramid, on two threads "
        "per request (same results; lower latency when a core is free).",
    )
    max_body_bytes: int = Field(
        64 * 1024 * 1024, ge=1024, description="Largest request body (REST) / message (gRPC), bytes."
    )
    # The upper bounds are the REST schema's hard caps (service/rest/models.py).
    max_frames_per_request: int = Field(64, ge=1, le=1024, description="Most frames in one ingest request.")
    max_image_pixels: int = Field(
        4096 * 4096, ge=1, description="Largest decoded colour or depth image (width x height)."
    )
    max_points: int = Field(2_000_000, ge=1, description="Most points in one point-cloud frame.")
    top_n: int = Field(20, ge=1, le=1000, description="Default retrieval candidates reranked per query.")
    top_k: int = Field(5, ge=1, le=1000, description="Default matches returned per query.")
    max_top_n: int = Field(200, ge=1, le=10_000, description="Largest top_n a client may ask for.")
    # The ranking score of the best match (the shipped model: 0.5 * global cosine + 0.5 * CSCC score, as
    # its reranker sidecar says; model.ranking). It decides only requests without a pose
    # (return_pose=false). Calibrated like the pose criteria below (precision >= 0.95, the "score only"
    # point of the same `placerec eval --pose` run): the score separates right from wrong answers so
    # weakly that this keeps about 1 % of in-map queries LOCALIZED (model card, "Relocalization").
    localize_threshold: float = Field(
        0.99931, ge=-1.0, le=1.0, description="Ranking score of the best match needed for LOCALIZED."
    )
    # Global scores are cosine similarities of L2-normalised descriptors, in [-1, 1]; used only when
    # a client asks for rerank=false.
    global_threshold: float = Field(
        0.8, ge=-1.0, le=1.0, description="Global score needed for LOCALIZED when rerank=false."
    )
    pose_candidates: int = Field(
        1, ge=1, le=20, description="Best matches the geometry-only (centre) pose is estimated against."
    )
    # The localization operating point belongs to the model folder (localization.json, calibrated on
    # real held-out sequences; model card, "Relocalization"). These settings override single values of
    # it; None (the default) keeps the model's.
    keypoint_verification: bool = Field(
        True,
        description="Verify candidates with RGB-D keypoints where map and query have them (False: the "
        "geometry-only centre pose everywhere).",
    )
    verify_candidates: int | None = Field(
        None, ge=1, le=50, description="Reranked candidates verified with keypoints (None: the model's)."
    )
    keypoint_min_inliers: int | None = Field(
        None, ge=3, description="Keypoint RANSAC inliers needed for LOCALIZED (None: the model's)."
    )
    keypoint_min_fitness: float | None = Field(
        None, ge=0.0, le=1.0, description="ICP fitness needed for LOCALIZED (None: the model's)."
    )
    # The geometry-only pose (maps stored without keypoints, queries without colour).
    pose_min_inliers: float | None = Field(
        None, description="Centre RANSAC inliers needed (None: the model's)."
    )
    pose_min_fitness: float | None = Field(
        None, description="Share of query points ICP explains, centre pose (None: the model's)."
    )
    pose_max_rmse: float | None = Field(
        None, description="Largest ICP point-to-plane rmse of the centre pose, metres (None: the model's)."
    )
    # Admission control (service.admission, docs/operations.md "Under overload"). Each transport has its
    # own queue of `work_queue_limit` calls running or waiting for the `worker_threads`; beyond it a
    # request is answered at once (REST 503 + Retry-After, gRPC RESOURCE_EXHAUSTED).
    work_queue_limit: int = Field(
        16, ge=1, description="Recognizer calls per transport running or queued; more are refused."
    )
    retry_after_s: int = Field(1, ge=0, description="Retry-After of a 503 when the work queue is full, s.")
    work_deadline_s: float = Field(
        30.0,
        gt=0,
        description="Server-side deadline of localize and ingest (gRPC: when the client sets none).",
    )
    http_limit_concurrency: int = Field(
        256,
        ge=1,
        description="Most HTTP connections and requests at once (uvicorn limit_concurrency); more get 503.",
    )
    grpc_max_concurrent_rpcs: int = Field(
        256, ge=1, description="Most gRPC calls at once (streams included); more get RESOURCE_EXHAUSTED."
    )
    grpc_max_streams_per_connection: int = Field(
        64,
        ge=1,
        description="Most concurrent gRPC streams on one connection (HTTP/2 max_concurrent_streams).",
    )
    map_lock_timeout_s: float = Field(
        5.0,
        gt=0,
        description="Longest wait of a writer for a map's write lock; then 409 / ABORTED 'map busy'.",
    )
    refresh_interval_s: float = Field(
        2.0, ge=0, description="Seconds between checks for other processes' commits to open maps (0: off)."
    )
    verify: str = Field("lazy", description="Map verification at open: 'full' or 'lazy' (see index).")
    log_level: str = Field("info", description="Python logging level.")

    @field_validator("verify")
    @classmethod
    def _verify_mode(cls, value: str) -> str:
        if value not in ("full", "lazy"):
            raise ValueError("verify must be 'full' or 'lazy'")
        return value
