"""The recognizer: the transport-neutral core both REST and gRPC call (synchronous, thread-safe).

    ingest:   decode -> preprocess (model.geometry) -> embed (ONNX) -> validate record -> one store commit
    localize: decode -> preprocess -> embed -> search (FAISS, top_n) -> rerank top_n in one CSCC batch
              (ONNX), ordered as the model's reranker sidecar says (model.ranking: the CSCC score, or
              that fused with the global cosine) -> pose of the best candidates -> decision; a ranking
              with verified_first then lists the candidate that verified the pose first, or (pose_order
              "overlap") orders the retrieved candidates by their estimated overlap with the query

Built once at start-up with `Recognizer.open(settings)` (never at import). Maps are opened on first use
and kept open; each has one writer at a time (the store's lock) and any number of concurrent readers.
Nothing a bad request sends changes stored data: every frame of an ingest batch is decoded, embedded
and validated against the map's record schema before the one commit of the valid ones, and a rejected
frame is reported per frame.

Decision: with a pose (return_pose, the default) a query is LOCALIZED when its pose passes the
calibrated geometric criteria of `service.pose_step` (inliers, fitness, rmse); without one, when its
best match's score reaches `Settings.localize_threshold` (the ranking score: CSCC in (0, 1), or the
fused score in (-w, 1)) or, with rerank=false,
`Settings.global_threshold` (cosine in [-1, 1]). NOT_LOCALIZED answers list the criteria that failed
(`reasons`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from index import FrameRecord, Keypoints, Map, MapConfig, MapStore, MapView, OpenOptions, StoreError
from index import Intrinsics as RecordIntrinsics
from index.view import Centres, Geometry
from model.geometry.errors import GeometryError, TooLittleGeometryError
from model.geometry.fastgeom import kernels_in_use
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.overlap import OVERLAP_VOXEL, shared_view
from model.geometry.preprocess import NetworkInput, preprocess_frame, preprocess_points
from model.geometry.registration import RejectionConfig
from model.geometry.registration.keypoint_pose import KeypointCandidate
from model.geometry.registration.keypoints import ORB_BYTES, FrameKeypoints, frame_keypoints
from model.geometry.registration.rigid import transform_points
from model.ranking import final_scores
from service import map_overview
from service.decode import DecodeLimits, decode_frame
from service.errors import (
    FailedPrecondition,
    InvalidInput,
    ServiceError,
    TooLarge,
    Unavailable,
    service_error,
)
from service.frames import DecodedPoints, FrameInput
from service.map_refresher import MapRefresher
from service.metrics import ServiceMetrics
from service.pose_step import PoseCandidate, PoseOutcome, PoseStep
from service.results import (
    LOCALIZED,
    NOT_LOCALIZED,
    FrameMeta,
    IngestOutcome,
    IngestResult,
    LocalizeResult,
    MapSummary,
    Match,
    PoseEvidence,
)
from service.runtime import Embedding, ModelLoadError, ModelRuntime, RuntimeConfig, RuntimeInputError
from service.settings import Settings, shipped_model_named

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _FrameHeader:
    """What ingest keeps of a decoded frame for its record besides the network input."""

    frame_id: str
    pose: np.ndarray
    intrinsics: Intrinsics
    width: int
    height: int
    timestamp: float | None


@dataclass(frozen=True)
class RecognizerConfig:
    """The recognizer's knobs (taken from `Settings` by `Recognizer.open`)."""

    top_n: int = 20
    top_k: int = 5
    max_top_n: int = 200
    localize_threshold: float = 0.5
    global_threshold: float = 0.8
    max_frames_per_request: int = 64
    limits: DecodeLimits = DecodeLimits()
    # Threads lent to requests for the independent halves of their decode and preprocessing (0: none,
    # each request runs sequentially on its own worker thread).
    stage_threads: int = 0
    # Verify candidates with RGB-D keypoints where the map stores them and the query has colour.
    keypoints: bool = True

    @classmethod
    def from_settings(cls, settings: Settings) -> RecognizerConfig:
        """The recognizer part of the service settings."""
        return cls(
            top_n=settings.top_n,
            top_k=settings.top_k,
            max_top_n=settings.max_top_n,
            localize_threshold=settings.localize_threshold,
            global_threshold=settings.global_threshold,
            max_frames_per_request=settings.max_frames_per_request,
            limits=DecodeLimits(max_image_pixels=settings.max_image_pixels, max_points=settings.max_points),
            stage_threads=settings.worker_threads if settings.parallel_stages else 0,
            keypoints=settings.keypoint_verification,
        )


class _Stopwatch:
    """Milliseconds per named stage, accumulated; `check(stage)` (e.g. a deadline) runs before each."""

    def __init__(self, check: Callable[[str], None] | None = None) -> None:
        self.ms: dict[str, float] = {}
        self._start = time.perf_counter()
        self._check = check

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if self._check is not None:
            self._check(name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - start) * 1000.0

    def total(self) -> dict[str, float]:
        out = {k: round(v, 3) for k, v in self.ms.items()}
        out["total"] = round((time.perf_counter() - self._start) * 1000.0, 3)
        return out


@contextmanager
def _store_errors() -> Iterator[None]:
    try:
        yield
    except StoreError as exc:
        raise service_error(exc) from exc


# What one frame of an ingest batch can be rejected for; anything else ends the whole request.
_FRAME_ERRORS = (InvalidInput, TooLarge)


_OVERLAP_REACH_M = 1000.0


def _overlaps(
    pose: PoseOutcome, net: NetworkInput, geometry: Geometry, row: dict[str, int], frame_ids: list[str]
) -> np.ndarray:
    """[N] per frame of frame_ids: the share of the query's points (under its estimated pose) that the
    frame's stored points hold (model.geometry.overlap.shared_view)."""
    assert pose.pose is not None
    query_pose = np.asarray(pose.pose, dtype=np.float64).reshape(4, 4)
    # Map coordinates may be far from the origin (a fleet's UTM frame): the voxels are keyed around the
    # query's camera, shifted by whole voxels so that the grid stays the map's (the overlaps do not
    # depend on where the map's origin is), and stored points beyond _OVERLAP_REACH_M of it (none of
    # which can be near the query's points) are left out, so no key leaves the voxel key range.
    origin = np.floor(query_pose[:3, 3] / OVERLAP_VOXEL) * OVERLAP_VOXEL

    def around_origin(camera_pose: np.ndarray, points: np.ndarray) -> np.ndarray:
        moved = camera_pose.copy()
        moved[:3, 3] -= origin
        return transform_points(moved, points.astype(np.float64))

    frames = []
    for fid in frame_ids:
        pts = around_origin(geometry.poses[row[fid]], geometry.points[row[fid]][:, 0:3])
        frames.append(pts[np.abs(pts).max(axis=1) < _OVERLAP_REACH_M])
    return shared_view(around_origin(query_pose, np.asarray(net.xyz)), frames)


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """(fn(*args), its milliseconds): a stage run on a helper thread, timed where it runs."""
    start = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - start) * 1000.0


def _pose16(pose: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(pose, dtype=np.float64).reshape(16))


def _override(value: object, default: object) -> object:
    return default if value is None else value


def pose_step_for(runtime: ModelRuntime, settings: Settings) -> PoseStep:
    """The pose stage of this model: the model folder's calibrated operating point (localization.json),
    each value overridden by the setting of the same meaning when that is set."""
    loc = runtime.localization
    if not loc.calibrated:
        log.warning(
            "model folder %s has no calibrated localization.json: LOCALIZED answers use conservative "
            "uncalibrated defaults (keypoint inliers >= %d, ICP fitness >= %s)",
            settings.model_dir,
            loc.keypoint_decision.min_inliers,
            loc.keypoint_decision.min_fitness,
        )
    kd, cd = loc.keypoint_decision, loc.centre_decision
    verification = loc.verification
    if settings.verify_candidates is not None:
        verification = replace(
            verification,
            candidates=settings.verify_candidates,
            hypotheses=min(verification.hypotheses, settings.verify_candidates),
        )
    return PoseStep(
        rejection=RejectionConfig(
            min_inliers=_override(settings.pose_min_inliers, cd.min_inliers),  # type: ignore[arg-type]
            min_fitness=_override(settings.pose_min_fitness, cd.min_fitness),  # type: ignore[arg-type]
            max_rmse=_override(settings.pose_max_rmse, cd.max_rmse),  # type: ignore[arg-type]
        ),
        candidates=settings.pose_candidates,
        verification=verification,
        keypoint_decision=replace(
            kd,
            min_inliers=int(_override(settings.keypoint_min_inliers, kd.min_inliers)),  # type: ignore[arg-type]
            min_fitness=_override(settings.keypoint_min_fitness, kd.min_fitness),  # type: ignore[arg-type]
        ),
        confidence=loc.confidence,
    )


class Recognizer:
    """See the module docstring. Construct with `Recognizer.open(settings)`."""

    def __init__(
        self,
        runtime: ModelRuntime,
        store: MapStore,
        config: RecognizerConfig,
        metrics: ServiceMetrics | None = None,
        pose_step: PoseStep | None = None,
    ) -> None:
        self.runtime = runtime
        self.store = store
        self.config = config
        self.metrics = metrics or ServiceMetrics()
        self.pose_step = pose_step or PoseStep()
        self.fingerprint: str = runtime.fingerprint
        self._maps: dict[str, Map] = {}
        # Names being opened (outside `_lock`): the event is set when that open ends.
        self._opening: dict[str, threading.Event] = {}
        self._lock = threading.Lock()
        self._dims = self._model_dims()
        self._refresher: MapRefresher | None = None
        self._closed = False
        # One helper per request worker, so a request never waits for another request's helper.
        self._helpers = (
            ThreadPoolExecutor(config.stage_threads, thread_name_prefix="placerec-stage")
            if config.stage_threads > 0
            else None
        )

    def watch_store(self, interval_s: float) -> None:
        """Pick up commits of other processes to the open maps every `interval_s` (see MapRefresher)."""
        if self._refresher is None and interval_s > 0:
            self._refresher = MapRefresher(self.store.root, self._open_maps, interval_s)
            self._refresher.start()

    def _open_maps(self) -> dict[str, Map]:
        """The open maps, for the refresher; ghosts of maps deleted elsewhere are dropped on the way
        (closing them releases the deleted files, whose space the file system frees only then)."""
        with self._lock:
            maps = dict(self._maps)
        for name, m in list(maps.items()):
            if m.is_stale():
                self._forget(name, m)
                del maps[name]
        return maps

    @classmethod
    def open(cls, settings: Settings, metrics: ServiceMetrics | None = None) -> Recognizer:
        """Load the model and open the store and every map in it (so /readyz means "ready to serve")."""
        model_dir = Path(settings.model_dir)
        if not model_dir.is_dir():
            raise ModelLoadError(
                f"model folder {model_dir} not found; pass --model-dir (or PLACEREC_MODEL_DIR) pointing at "
                "a folder written by `placerec export`"
            )
        runtime = ModelRuntime.from_dir(model_dir, RuntimeConfig(intra_op_threads=settings.intra_op_threads))
        store = MapStore(
            settings.store,
            options=OpenOptions(verify=settings.verify, lock_timeout_s=settings.map_lock_timeout_s),  # type: ignore[arg-type]
        )
        pose_step = pose_step_for(runtime, settings)
        recognizer = cls(runtime, store, RecognizerConfig.from_settings(settings), metrics, pose_step)
        log.info("values in force: %s", recognizer.in_force())
        log.info("compiled kernels in use: %s", kernels_in_use())
        for name in store.list_maps():
            try:
                recognizer._map(name)
            except ServiceError as exc:  # a corrupt map must not keep the others from being served
                log.error("map %r not served: %s", name, exc)
        recognizer.watch_store(settings.refresh_interval_s)
        return recognizer

    def _model_dims(self) -> tuple[int, int, int]:
        """(descriptor_dim, num_centres, centre_dim) of the model; warms the ONNX sessions up on the way,
        so the first client request does not pay for session initialisation."""
        rng = np.random.default_rng(0)
        # The inside of a 2 m box seen from its centre: enough distinct geometry for any preprocessing.
        face = rng.uniform(-1.0, 1.0, size=(6, 2000, 3))
        for axis in range(3):
            face[2 * axis, :, axis] = -1.0
            face[2 * axis + 1, :, axis] = 1.0
        xyz = (face.reshape(-1, 3) + np.array([0.0, 0.0, 2.5])).astype(np.float32)
        net = preprocess_points(xyz, None, self.runtime.preprocess_config, widths=self.runtime.table_widths)
        embedding = self.runtime.embed(net)
        self.runtime.rerank(embedding.centres, embedding.centres[None])
        return self.runtime.descriptor_dim, self.runtime.num_centres, self.runtime.centre_dim

    # maps ----------------------------------------------------------------------------------------
    def _map(self, map_id: str) -> Map:
        """The open map `map_id`, opened on first use.

        A cached map that another process deleted or re-created (`Map.is_stale`: one stat per call) is
        dropped and the name opened again, so nothing is answered from the ghost of a deleted map.
        Opening (which verifies files, seconds for a large map) happens outside `_lock`, which every
        request and /readyz take; concurrent requests for a map being opened wait for that one open.
        """
        while True:
            with self._lock:
                m = self._maps.get(map_id)
                opening = self._opening.get(map_id) if m is None else None
                if m is None and opening is None:
                    opening = self._opening[map_id] = threading.Event()
                    break
            if m is not None:
                if not m.is_stale():
                    return m
                self._forget(map_id, m)
            else:
                opening.wait()
        try:
            with _store_errors():
                m = self.store.open_map(map_id)
            with self._lock:
                self._maps[map_id] = m
        finally:
            with self._lock:
                del self._opening[map_id]
            opening.set()
        self.metrics.set_map_size(map_id, m.frame_count)
        map_overview.warm(m.snapshot())  # the viewer's reads, in the background
        return m

    def _forget(self, map_id: str, m: Map) -> None:
        """Drop (and close) cached map `m` of a name that the store now holds another map under, or none."""
        with self._lock:
            if self._maps.get(map_id) is m:
                del self._maps[map_id]
        log.info("map %r was deleted or re-created by another process: dropped from the cache", map_id)
        self.metrics.set_map_size(map_id, None)
        m.close()

    def _serving_map(self, map_id: str) -> Map:
        """The map, refusing one encoded by another model (its descriptors mean nothing to ours)."""
        m = self._map(map_id)
        if m.config.model_fingerprint != self.fingerprint:
            other = shipped_model_named(m.config.model_fingerprint)
            serve_it = f" (or serve it with --model-dir {other})" if other is not None else ""
            raise FailedPrecondition(
                f"map {map_id!r} was encoded by model {m.config.model_fingerprint!r}, the service runs "
                f"model {self.runtime.model_name!r} ({self.fingerprint!r}); re-ingest it with model "
                f"{self.runtime.model_name!r}{serve_it}",
                "map_id",
            )
        return m

    def _summary(self, map_id: str) -> MapSummary:
        with _store_errors():
            info = self.store.describe(map_id)
        return MapSummary(
            map_id=map_id,
            frame_count=info.frame_count,
            version=info.version,
            model_fingerprint=info.model_fingerprint,
            size_bytes=info.size_bytes,
            created_at=info.created_at,
            compatible=info.model_fingerprint == self.fingerprint,
        )

    def create_map(self, map_id: str) -> MapSummary:
        """Create an empty map for this model. Raises InvalidInput (name), AlreadyExists."""
        descriptor_dim, num_centres, centre_dim = self._dims
        config = MapConfig(
            model_fingerprint=self.fingerprint,
            descriptor_dim=descriptor_dim,
            num_centres=num_centres,
            centre_dim=centre_dim,
            max_points=max(self.runtime.preprocess_config.num_points, 1),
            keypoint_bytes=ORB_BYTES,
            max_keypoints=self.runtime.localization.keypoints.max_keypoints,
        )
        with _store_errors():
            self.store.create_map(map_id, config)
        self._map(map_id)
        return self._summary(map_id)

    def list_maps(self) -> list[MapSummary]:
        """Every map of the store, sorted by name."""
        out = []
        for name in self.store.list_maps():
            try:
                out.append(self._summary(name))
            except ServiceError:  # deleted between listing and reading, or corrupt: not listed
                continue
        return out

    def describe_map(self, map_id: str) -> MapSummary:
        """Frame count, version, model fingerprint of a map. Raises NotFound."""
        return self._summary(map_id)

    def snapshot(self, map_id: str) -> MapView:
        """The map's current version, read-only, for readers beside the query path (the viewer's
        trajectory and cloud); served whatever model encoded it. Raises NotFound."""
        m = self._map(map_id)
        with _store_errors():
            return m.snapshot()

    def delete_map(self, map_id: str) -> None:
        """Delete a map and every version of it. Raises NotFound."""
        with self._lock:
            m = self._maps.pop(map_id, None)
        if m is not None:
            m.close()
        with _store_errors():
            self.store.delete_map(map_id)
        self.metrics.set_map_size(map_id, None)

    def export_map(self, map_id: str, path: Path | str) -> Path:
        """Write the map's current version to one portable file."""
        m = self._map(map_id)
        with _store_errors():
            return m.export(path)

    def import_map(self, path: Path | str, map_id: str) -> MapSummary:
        """Create `map_id` from an export file; refuses (and removes) one encoded by another model."""
        if not Path(path).is_file():
            raise InvalidInput(f"export file {path} not found", "path")
        with _store_errors():
            info = self.store.import_map(path, map_id)
        if info.model_fingerprint != self.fingerprint:
            with _store_errors():
                self.store.delete_map(map_id)
            raise FailedPrecondition(
                f"the export was encoded by model {info.model_fingerprint!r}, the service runs "
                f"{self.fingerprint!r}",
                "model_fingerprint",
            )
        self._map(map_id)
        return self._summary(map_id)

    def close(self) -> None:
        """Close every open map (writes index caches that are behind); /readyz says 503 from here on."""
        self._closed = True
        if self._refresher is not None:
            self._refresher.stop()
        with self._lock:
            maps, self._maps = list(self._maps.values()), {}
        for m in maps:
            m.close()
        if self._helpers is not None:
            self._helpers.shutdown(wait=False, cancel_futures=True)

    # frames --------------------------------------------------------------------------------------
    def _network_input(self, decoded: RGBDFrame | DecodedPoints) -> NetworkInput:
        cfg, widths = self.runtime.preprocess_config, self.runtime.table_widths
        field = "points.xyz" if isinstance(decoded, DecodedPoints) else "depth"
        try:
            if isinstance(decoded, DecodedPoints):
                return preprocess_points(decoded.xyz, decoded.rgb, cfg, executor=self._helpers, widths=widths)
            return preprocess_frame(decoded, cfg, executor=self._helpers, widths=widths)
        except TooLittleGeometryError as exc:
            raise InvalidInput(f"{field}: {exc}", field) from exc
        except GeometryError as exc:
            raise InvalidInput(f"{field}: {exc}", field) from exc
        except (ValueError, ArithmeticError) as exc:
            # Preprocessing is a pure function of the client's frame, so a numeric failure inside it is
            # the frame's extreme values (still logged: the geometry code should reject them by name).
            log.warning("preprocessing failed on a client frame", exc_info=True)
            raise InvalidInput(f"{field}: the frame cannot be preprocessed ({exc})", field) from exc

    def _embed(self, net: NetworkInput) -> Embedding:
        try:
            return self.runtime.embed(net)
        except RuntimeInputError as exc:
            raise InvalidInput(str(exc), "frame") from exc

    def _keypoints(
        self, decoded: RGBDFrame | DecodedPoints, budget: int | None = None
    ) -> FrameKeypoints | None:
        """The frame's RGB-D keypoints; None for a point cloud or a frame without colour. `budget`: the
        map's keypoints per frame, fixed when it was created (a later localization.json may differ)."""
        if not isinstance(decoded, RGBDFrame) or decoded.color is None:
            return None
        cfg = self.runtime.localization.keypoints
        if budget is not None and budget < cfg.max_keypoints:
            cfg = replace(cfg, max_keypoints=budget)
        try:
            return frame_keypoints(decoded, cfg)
        except GeometryError as exc:
            raise InvalidInput(f"color: {exc}", "color") from exc

    @staticmethod
    def _header(decoded: RGBDFrame | DecodedPoints) -> _FrameHeader:
        if isinstance(decoded, DecodedPoints):
            width, height = decoded.image_size
        else:
            height, width = decoded.shape
        assert decoded.pose is not None  # decode_frame(need_pose=True) guarantees it
        return _FrameHeader(
            decoded.frame_id, decoded.pose, decoded.intrinsics, int(width), int(height), decoded.timestamp
        )

    def _record(
        self,
        header: _FrameHeader,
        net: NetworkInput,
        emb: Embedding,
        keypoints: FrameKeypoints | None = None,
    ) -> FrameRecord:
        k = header.intrinsics
        return FrameRecord(
            frame_id=header.frame_id,
            pose=header.pose,
            intrinsics=RecordIntrinsics(k.fx, k.fy, k.cx, k.cy, header.width, header.height),
            model_fingerprint=self.fingerprint,
            descriptor=emb.descriptor,
            centres=emb.centres,
            centre_xyz=emb.centre_xyz,
            points=net.points,
            timestamp=header.timestamp,
            keypoints=None if keypoints is None else Keypoints(keypoints.xyz, keypoints.descriptors),
        )

    def _embed_many(self, nets: list[NetworkInput]) -> list[Embedding | ServiceError]:
        """Embed frames in batches; a batch the runtime refuses is redone frame by frame to find the culprit."""
        if not nets:
            return []
        try:
            return list(self.runtime.embed_batch(nets))
        except RuntimeInputError:
            out: list[Embedding | ServiceError] = []
            for net in nets:
                try:
                    out.append(self._embed(net))
                except ServiceError as exc:
                    out.append(exc)
            return out

    def check_frame_count(self, count: int) -> None:
        """Raise TooLarge when one ingest request holds more than `max_frames_per_request` frames."""
        if count > self.config.max_frames_per_request:
            raise TooLarge(
                f"{count} frames in one request, the limit is {self.config.max_frames_per_request}", "frames"
            )

    def ingest(
        self, map_id: str, frames: list[FrameInput], check: Callable[[str], None] | None = None
    ) -> IngestResult:
        """Add frames to a map in one commit; each frame is stored or rejected with the reason.

        A frame id already in the map is replaced. Raises NotFound (map), FailedPrecondition (another
        model's map), TooLarge (more frames than allowed) for the request as a whole. `check(stage)`
        runs before every stage (a transport's deadline: what it raises ends the request, nothing is
        written unless the store stage had begun).
        """
        self.check_frame_count(len(frames))
        m = self._serving_map(map_id)
        watch = _Stopwatch(check)
        outcomes: list[IngestOutcome | None] = [None] * len(frames)
        pending: list[tuple[int, _FrameHeader, NetworkInput, FrameKeypoints | None]] = []
        seen: set[str] = set()
        # Maps created before keypoints existed store none (their schema has no place for them).
        with_keypoints = m.config.keypoint_bytes > 0
        for i, frame in enumerate(frames):
            try:
                with watch.stage("decode"):
                    decoded = decode_frame(frame, self.config.limits, need_pose=True, executor=self._helpers)
                # Here, not only in the store (which refuses the whole batch): the repeat alone is rejected.
                if decoded.frame_id in seen:
                    raise InvalidInput(
                        f"frame_id {decoded.frame_id!r} appears twice in this request", "frame_id"
                    )
                seen.add(decoded.frame_id)
                with watch.stage("preprocess"):
                    net = self._network_input(decoded)
                keypoints = None
                if with_keypoints:
                    with watch.stage("keypoints"):
                        keypoints = self._keypoints(decoded, m.config.max_keypoints)
            except _FRAME_ERRORS as exc:
                outcomes[i] = IngestOutcome(frame.frame_id, False, exc.message, exc.field)
                continue
            # Only the header is kept: the full-resolution images (or cloud) are freed before the next
            # frame is decoded, so a request's peak memory is one decoded frame, not all of them.
            pending.append((i, self._header(decoded), net, keypoints))
            del decoded
        with watch.stage("embed"):
            embeddings = self._embed_many([net for _, _, net, _ in pending])
        records: list[FrameRecord] = []
        slots: list[int] = []
        for (i, header, net, keypoints), emb in zip(pending, embeddings, strict=True):
            try:
                if isinstance(emb, ServiceError):
                    raise emb
                try:
                    record = m.validate(self._record(header, net, emb, keypoints))
                except StoreError as exc:
                    raise service_error(exc) from exc
            except _FRAME_ERRORS as exc:
                outcomes[i] = IngestOutcome(header.frame_id, False, exc.message, exc.field)
                continue
            records.append(record)
            slots.append(i)
        with watch.stage("store"), _store_errors():
            version = m.add_frames(records, validated=True)  # each one by m.validate above
        for slot, record in zip(slots, records, strict=True):
            # decode_frame projected the pose onto SO(3); the outcome says by how much.
            given = np.asarray(frames[slot].pose, dtype=np.float64).reshape(4, 4)
            correction = float(np.abs(record.pose - given).max())
            outcomes[slot] = IngestOutcome(record.frame_id, True, pose_correction=correction)
        done = [o for o in outcomes if o is not None]
        timing = watch.total()
        self.metrics.observe_stages("ingest", timing)
        self.metrics.frames_ingested.labels("stored").inc(len(records))
        self.metrics.frames_ingested.labels("rejected").inc(len(done) - len(records))
        self.metrics.set_map_size(map_id, m.frame_count)
        return IngestResult(outcomes=done, map_version=version, timing_ms=timing)

    def get_frame(self, map_id: str, frame_id: str) -> FrameMeta:
        """The stored record of a frame (pose, intrinsics, timestamp, fingerprint). Raises NotFound."""
        m = self._map(map_id)
        with _store_errors():
            view = m.snapshot()
            record = view.get_frame(frame_id)
        k = record.intrinsics
        return FrameMeta(
            frame_id=record.frame_id,
            pose=_pose16(record.pose),
            intrinsics={"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
            timestamp=record.timestamp,
            model_fingerprint=record.model_fingerprint,
            map_version=view.version,
            num_points=int(record.points.shape[0]),
        )

    def delete_frame(self, map_id: str, frame_id: str) -> int:
        """Delete one frame; returns the new map version. Raises NotFound."""
        m = self._map(map_id)
        with _store_errors():
            version = m.delete_frames([frame_id])
        self.metrics.set_map_size(map_id, m.frame_count)
        return version

    # queries -------------------------------------------------------------------------------------
    def localize(
        self,
        map_id: str,
        query: FrameInput,
        top_n: int | None = None,
        top_k: int | None = None,
        rerank: bool = True,
        return_pose: bool = True,
        check: Callable[[str], None] | None = None,
    ) -> LocalizeResult:
        """Rank the map's frames by how well they match the query frame (see the module docstring).

        `check(stage)` runs before every stage (a transport's deadline); what it raises ends the query.
        """
        top_n = self.config.top_n if top_n is None else int(top_n)
        # The default never exceeds the top_n asked for: {"top_n": 3} returns 3 matches.
        top_k = min(self.config.top_k, top_n) if top_k is None else int(top_k)
        if not 1 <= top_n <= self.config.max_top_n:
            raise InvalidInput(f"top_n must be in 1..{self.config.max_top_n}, got {top_n}", "top_n")
        if not 1 <= top_k <= top_n:
            raise InvalidInput(f"top_k must be in 1..top_n ({top_n}), got {top_k}", "top_k")
        m = self._serving_map(map_id)
        watch = _Stopwatch(check)
        with watch.stage("decode"):
            decoded = decode_frame(query, self.config.limits, executor=self._helpers)
        view = m.snapshot()
        # The keypoints are only needed for the pose; a helper thread extracts them while the main one
        # preprocesses and embeds (OpenCV releases the GIL).
        want_keypoints = (
            return_pose and self.config.keypoints and view.has_keypoints and isinstance(decoded, RGBDFrame)
        )
        pending_keypoints = None
        if want_keypoints and self._helpers is not None:
            pending_keypoints = self._helpers.submit(_timed, self._keypoints, decoded)
        with watch.stage("preprocess"):
            net = self._network_input(decoded)
        with watch.stage("embed"):
            emb = self._embed(net)
        with watch.stage("search"), _store_errors():
            hits = (
                view.search(np.asarray(emb.descriptor, dtype=np.float32), top_n) if view.frame_count else []
            )
        ids = [h.frame_id for h in hits]
        global_scores = np.array([h.score for h in hits], dtype=np.float64)
        scores = global_scores
        # A model folder whose reranker measured worse than retrieval ships ranking "global": no rerank.
        rerank = rerank and self.runtime.ranking.mode != "global"
        with watch.stage("rerank"):
            if rerank and ids:
                with _store_errors():
                    centres = view.fetch_centres(ids)
                local = self.runtime.rerank(np.asarray(emb.centres), centres.centres.astype(np.float32))
                scores = final_scores(global_scores, local, self.runtime.ranking)
        ranked = np.argsort(-scores, kind="stable")
        order = ranked[:top_k]
        top_ids = [ids[i] for i in order]
        verify_ids = [ids[i] for i in ranked[: self.pose_step.verification.candidates]] if return_pose else []
        # Poses (and stored points, for the pose stage) of the matches and the verified candidates only;
        # of every retrieved candidate where the pose may reorder them all by overlap.
        by_overlap = return_pose and self.runtime.ranking.pose_order == "overlap"
        wanted = list(dict.fromkeys(top_ids + verify_ids + (ids if by_overlap else [])))
        # The candidates' keypoints are read on a helper while this thread reads their geometry (Lance
        # releases the GIL in its reads).
        pending_stored = None
        if want_keypoints and decoded.color is not None and verify_ids and self._helpers is not None:
            pending_stored = self._helpers.submit(_timed, view.fetch_keypoints, verify_ids)
        with watch.stage("fetch"), _store_errors():
            geometry = view.fetch_geometry(wanted) if wanted else None
        row = {fid: j for j, fid in enumerate(wanted)}

        def match(i: int, overlap: float | None = None) -> Match:
            fid = ids[i]
            pose16 = _pose16(geometry.poses[row[fid]])
            return Match(fid, float(scores[i]), float(global_scores[i]), pose16, overlap)

        matches = [match(i) for i in order]
        threshold = self.config.localize_threshold if rerank else self.config.global_threshold
        pose: PoseOutcome | None = None
        if return_pose and geometry is not None:
            query_keypoints, note = None, None
            if want_keypoints:
                if pending_keypoints is not None:
                    query_keypoints, ms = pending_keypoints.result()
                else:
                    query_keypoints, ms = _timed(self._keypoints, decoded)
                watch.ms["keypoints"] = ms
                if query_keypoints is None:
                    note = "the query has no colour image: verified with geometry only"
            elif not self.config.keypoints:
                note = "keypoint verification is off (keypoint_verification setting)"
            elif not view.has_keypoints:
                note = "the map was stored without keypoints (re-ingest it to verify with keypoints)"
            else:
                note = "the query is a point cloud: verified with geometry only"
            if query_keypoints is not None:
                if pending_stored is not None:
                    with _store_errors():
                        stored, watch.ms["fetch_keypoints"] = pending_stored.result()
                else:
                    with watch.stage("fetch_keypoints"), _store_errors():
                        stored = view.fetch_keypoints(verify_ids)
                with watch.stage("pose"):
                    candidates = [
                        KeypointCandidate(
                            fid,
                            kp.xyz,
                            kp.descriptors,
                            geometry.points[row[fid]][:, 0:3].astype(np.float32),
                            geometry.points[row[fid]][:, 3:6].astype(np.float32),
                            geometry.poses[row[fid]],
                        )
                        for fid, kp in zip(verify_ids, stored, strict=True)
                    ]
                    pose = self.pose_step.verify(query_keypoints, net, candidates)
            else:
                with watch.stage("pose"):
                    pose = self._centre_pose(
                        view, net, emb, top_ids, order, geometry, row, centres if rerank and ids else None
                    )
                    pose = replace(pose, note=note)
        localized, reasons = self.pose_step.decide(
            score=matches[0].score if matches else None,
            global_score=matches[0].global_score if matches else None,
            reranked=rerank,
            score_threshold=threshold,
            pose=pose,
        )
        status = LOCALIZED if localized else NOT_LOCALIZED
        promote = self.runtime.ranking.verified_first
        if (
            pose is not None
            and pose.method == "keypoints"
            and pose.candidate is not None
            and (promote == "pose" or (promote == "localized" and localized))
        ):
            if by_overlap:
                with watch.stage("overlap"):
                    shares = _overlaps(pose, net, geometry, row, [ids[i] for i in ranked])
                # By overlap, ties in score order (`ranked`).
                best = np.argsort(-shares, kind="stable")[: len(matches)]
                matches = [match(int(ranked[j]), float(shares[j])) for j in best]
            else:
                # The verified frame leads; one beyond top_k (verification reads past it) pushes the last out.
                rest = [mt for mt in matches if mt.frame_id != pose.candidate]
                matches = [match(ids.index(pose.candidate)), *rest[: len(matches) - 1]]
        timing = watch.total()
        self.metrics.observe_stages("localize", timing)
        self.metrics.localize_status.labels(status).inc()
        evidence = None
        if pose is not None:
            evidence = PoseEvidence(
                method=pose.method,
                candidate=pose.candidate,
                candidates_verified=pose.candidates_verified,
                matches=pose.matches,
                inliers=pose.inliers,
                inlier_ratio=pose.inlier_ratio,
                icp_fitness=None if np.isnan(pose.fitness) else pose.fitness,
                icp_rmse=None if np.isnan(pose.rmse) or np.isinf(pose.rmse) else pose.rmse,
                agreeing=pose.agreeing,
                note=pose.note,
            )
        return LocalizeResult(
            status=status,
            matches=matches,
            map_version=view.version,
            timing_ms=timing,
            pose=None if pose is None else pose.pose,
            # Only the keypoint method's confidence is calibrated (a probability); the centre pose has none.
            pose_confidence=(
                pose.confidence
                if pose is not None and pose.pose is not None and pose.method == "keypoints"
                else None
            ),
            inliers=None if pose is None else pose.inliers,
            pose_candidate=None if pose is None else pose.candidate,
            reasons=list(reasons),
            evidence=evidence,
        )

    def _centre_pose(
        self,
        view: MapView,
        net: NetworkInput,
        emb: Embedding,
        top_ids: list[str],
        order: np.ndarray,
        geometry: Geometry,
        row: dict[str, int],
        reranked: Centres | None,
    ) -> PoseOutcome:
        """The geometry-only pose (SCC centres) against the best `pose_step.candidates` matches."""
        count = min(self.pose_step.candidates, len(top_ids))
        if reranked is not None:  # the centres the reranker read, in search order
            feats, xyz = reranked.centres[order[:count]], reranked.centre_xyz[order[:count]]
        else:
            with _store_errors():
                fetched = view.fetch_centres(top_ids[:count])
            feats, xyz = fetched.centres, fetched.centre_xyz
        candidates = [
            PoseCandidate(
                top_ids[j],
                feats[j],
                xyz[j],
                geometry.points[row[top_ids[j]]],
                geometry.poses[row[top_ids[j]]],
            )
            for j in range(count)
        ]
        outcome = self.pose_step.estimate(net, emb, candidates)
        return replace(outcome, candidates_verified=count)

    # health --------------------------------------------------------------------------------------
    def check_ready(self) -> dict[str, object]:
        """What /readyz reports: the model fingerprint, the values in force, which compiled kernels of
        model.geometry run (False: its numpy path) and the open maps. Raises Unavailable if closed."""
        with self._lock:
            names = sorted(self._maps)
        if self._closed:
            raise Unavailable("the service is shutting down")
        return {
            "model_fingerprint": self.fingerprint,
            "in_force": self.in_force(),
            "compiled_kernels": kernels_in_use(),
            "maps": names,
        }

    def in_force(self) -> dict[str, object]:
        """The ranking and pose values this recognizer answers with and where each came from: the model
        folder ("model", with what it was chosen or calibrated on), a setting ("settings"), or the
        uncalibrated defaults of a folder without localization.json ("defaults")."""
        loc, step, ranking = self.runtime.localization, self.pose_step, self.runtime.ranking
        own = "model" if loc.calibrated else "defaults"

        def value(v: object, model_value: object) -> dict[str, object]:
            return {"value": v, "source": own if v == model_value else "settings"}

        chosen = self.runtime.ranking_provenance or {}
        return {
            "model_dir": str(self.runtime.root),
            "ranking": {
                "mode": ranking.mode,
                "global_weight": ranking.global_weight if ranking.mode == "fused" else None,
                "verified_first": ranking.verified_first,
                "pose_order": ranking.pose_order,
                "source": "model",
                "chosen_on": sorted(chosen.get("scenes", {})),
                "date": chosen.get("date"),
            },
            "pose": {
                "keypoint_verification": self.config.keypoints,
                "keypoint_min_inliers": value(
                    step.keypoint_decision.min_inliers, loc.keypoint_decision.min_inliers
                ),
                "keypoint_min_fitness": value(
                    step.keypoint_decision.min_fitness, loc.keypoint_decision.min_fitness
                ),
                "verify_candidates": value(step.verification.candidates, loc.verification.candidates),
                "calibrated_on": sorted(loc.calibration.get("scenes", {})),
                "date": loc.calibration.get("date"),
            },
        }
