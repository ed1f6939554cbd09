"""placerec.index: the map store (frame records) and the FAISS index derived from it.

    store = MapStore(Path("maps"))
    store.create_map("office", MapConfig(model_fingerprint=fp))   # -> MapInfo
    with store.open_map("office") as m:                           # Map; close() on exit
        v = m.add_frames(records)                 # list[FrameRecord] -> version, durable once it returns
        hits = m.search(descriptor, top_n=20)     # [SearchHit(frame_id, score)], inner products, best first
        ids = [h.frame_id for h in hits]
        c = m.fetch_centres(ids)                  # Centres: .centres [N x C x Dc] f16, .centre_xyz [N x C x 3]
        g = m.fetch_geometry(ids[:1])             # Geometry: .poses [N x 4 x 4], .intrinsics, .points
        kps = m.fetch_keypoints(ids[:5])          # [Keypoints(xyz [K x 3] f32, descriptors [K x B] u8)]
                                                  # (maps created with MapConfig.keypoint_bytes > 0)

Public API (names stable; see each docstring):
  MapStore(root, options=OpenOptions())  create_map(name, MapConfig) -> MapInfo; list_maps() -> [name];
      describe(name) -> MapInfo (frame_count, version, model_fingerprint, size_bytes, ...);
      open_map(name, options=None) -> Map; delete_map(name); import_map(path, name) -> MapInfo
  Map     reads: search, fetch_centres, fetch_geometry, fetch_keypoints, has_keypoints, get_frame(s),
          frame_ids, `in`, version, frame_count, snapshot() -> MapView (several reads of one version),
          at_version(v) -> MapView, versions() -> [VersionInfo], refresh() (see other processes' commits)
          writes (one writer per map, across processes): add_frames (idempotent by frame id: a re-sent
          id replaces the frame), delete_frames, rollback(v), compact(); export(path) -> one file
          history: compact_history(policy) -> HistoryReport (also run by the writer on a schedule,
          `OpenOptions.history`: a HistoryPolicy) keeps the history, its files and checksums bounded
          checks: verify() -> VerifyReport (deep); open_report: OpenReport (what the open verified, index
          source); wait_verified() (verify mode "background")
  MapView the same reads, pinned to one acknowledged version (search + fetch see the same frames);
          all_poses() -> Poses (every frame's pose and timestamp, one scan; for drawing the map)
  FrameRecord, Intrinsics, Keypoints   what is stored per frame (shapes in FrameRecord's docstring)
  MapConfig (shapes, model fingerprint, keypoint_bytes / max_keypoints, IndexConfig), OpenOptions
      (verify mode, threads, caches). Maps created before keypoints existed read as keypoint_bytes = 0:
      they store no keypoints, refuse records carrying some (InvalidRecord), and fetch_keypoints on
      them raises KeypointsUnavailable.
  Verify modes: "full" hashes every file of the version at open (~0.7 s/GiB here); "lazy" hashes the
  manifests only and checks each row's digests when it is read; "background" opens as lazy, hashes the
  data files in a thread after, and refuses every read once one fails (fast open, full guarantee).
  Errors: StoreError and its subclasses below; CorruptMapError means the map refuses to serve.

Names are validated (`MAP_NAME_PATTERN`: lower-case ASCII letters, digits, `_.-`, starting with a
letter or digit, <= 64 characters).
Scores are inner products of L2-normalised descriptors (cosine similarity), higher is better.
See `index.store` for the on-disk layout and `index.map` for the write protocol.
"""

from index.config import HistoryPolicy, IndexConfig, MapConfig, OpenOptions
from index.errors import (
    CorruptExportError,
    CorruptMapError,
    FrameNotFound,
    InvalidMapName,
    InvalidRecord,
    KeypointsUnavailable,
    MapBusy,
    MapClosed,
    MapExists,
    MapNotFound,
    ModelMismatch,
    StoreError,
    VersionGone,
    VersionNotFound,
)
from index.history import HistoryReport
from index.map import Map, VerifyReport, VersionInfo
from index.names import MAP_NAME_PATTERN
from index.records import FrameRecord, Intrinsics, Keypoints
from index.store import MapInfo, MapStore
from index.view import Centres, Geometry, MapView, OpenReport, Poses, SearchHit

__all__ = [
    "MAP_NAME_PATTERN",
    "Centres",
    "CorruptExportError",
    "CorruptMapError",
    "FrameNotFound",
    "FrameRecord",
    "Geometry",
    "HistoryPolicy",
    "HistoryReport",
    "IndexConfig",
    "Intrinsics",
    "InvalidMapName",
    "InvalidRecord",
    "Keypoints",
    "KeypointsUnavailable",
    "Map",
    "MapBusy",
    "MapClosed",
    "MapConfig",
    "MapExists",
    "MapInfo",
    "MapNotFound",
    "MapStore",
    "MapView",
    "ModelMismatch",
    "OpenOptions",
    "OpenReport",
    "Poses",
    "SearchHit",
    "StoreError",
    "VerifyReport",
    "VersionGone",
    "VersionInfo",
    "VersionNotFound",
]
