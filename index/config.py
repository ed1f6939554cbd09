"""Configuration of maps (recorded in the map's manifest) and of opening them (runtime knobs).

`MapConfig` is a property of the map: the shapes of what it stores and the model that encoded it. It is
fixed at `create_map` and travels with exports. `IndexConfig` describes the FAISS index derived from
the records; a map records its own, and `OpenOptions.index` may override it at open (the index is only
a cache, so switching exact <-> HNSW never needs re-ingesting). `OpenOptions` holds the runtime knobs.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Literal

VerifyMode = Literal["full", "lazy", "background"]


@dataclass(frozen=True)
class IndexConfig:
    """The FAISS index over the global descriptors (inner product; scores are higher-is-better)."""

    # Exact search (IndexIDMap2 over IndexFlatIP) below this many live frames, HNSW from it on. Exact
    # search over 50k x 256 floats is ~3 ms on one core, about where HNSW starts to pay for its build.
    hnsw_threshold: int = 50_000
    # Going back to exact only below threshold * this, so a map near the threshold does not flip-flop.
    hnsw_hysteresis: float = 0.8
    hnsw_m: int = 32
    hnsw_ef_construction: int = 80
    # efSearch is max(hnsw_ef_search, top_n).
    hnsw_ef_search: int = 128
    # HNSW cannot remove vectors: deleted ids become tombstones filtered at search time, and the graph
    # is rebuilt (from the vectors it stores) once tombstones exceed this fraction of its size.
    tombstone_rebuild_fraction: float = 0.2

    def __post_init__(self) -> None:
        if self.hnsw_threshold < 0:
            raise ValueError("hnsw_threshold must be >= 0")
        if not 0.0 < self.hnsw_hysteresis <= 1.0:
            raise ValueError("hnsw_hysteresis must be in (0, 1]")
        if self.hnsw_m < 4 or self.hnsw_ef_construction < 1 or self.hnsw_ef_search < 1:
            raise ValueError("hnsw_m >= 4, hnsw_ef_construction >= 1 and hnsw_ef_search >= 1 are required")
        if not 0.0 < self.tombstone_rebuild_fraction <= 1.0:
            raise ValueError("tombstone_rebuild_fraction must be in (0, 1]")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for the manifest)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IndexConfig:
        """Inverse of `to_dict`; unknown keys are ignored so newer manifests stay readable."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass(frozen=True)
class MapConfig:
    """What a map stores: record shapes and the fingerprint of the model that encoded them.

    The defaults are CSCPR's (256-d global descriptor, 100 SCC centres of 256 channels); tests use tiny
    shapes. `model_fingerprint` is compared with every ingested record (`ModelMismatch`) and with the
    service's model before it serves the map.

    Keypoints (colour keypoints lifted to 3D, for pose verification) are stored only when
    `keypoint_bytes` > 0: each frame then holds at most `max_keypoints` keypoints with binary descriptors
    of `keypoint_bytes` bytes (ORB: 32). With `keypoint_bytes` = 0 (the default, and what every map
    created before keypoints existed reads as) the map has no keypoint columns at all.
    """

    model_fingerprint: str
    descriptor_dim: int = 256
    num_centres: int = 100
    centre_dim: int = 256
    max_points: int = 4096
    # Descriptor size of the stored keypoints in bytes; 0 = this map stores no keypoints.
    keypoint_bytes: int = 0
    # Most keypoints per frame (> 0 when keypoint_bytes > 0).
    max_keypoints: int = 0
    index: IndexConfig = field(default_factory=IndexConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.model_fingerprint, str) or not self.model_fingerprint:
            raise ValueError("model_fingerprint must be a non-empty string")
        for name in ("descriptor_dim", "num_centres", "centre_dim"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not isinstance(self.max_points, int) or self.max_points < 0:
            raise ValueError(f"max_points must be an int >= 0, got {self.max_points!r}")
        for name in ("keypoint_bytes", "max_keypoints"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        if self.keypoint_bytes > 0 and self.max_keypoints < 1:
            raise ValueError("a map with keypoint_bytes > 0 needs max_keypoints > 0")

    @property
    def has_keypoints(self) -> bool:
        """Whether the map stores keypoints (`keypoint_bytes` > 0)."""
        return self.keypoint_bytes > 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for the manifest and exports).

        A map without keypoints leaves the keypoint fields out, so its manifest and exports are
        exactly what they were before keypoints existed.
        """
        data = dataclasses.asdict(self)
        data["index"] = self.index.to_dict()
        if self.keypoint_bytes == 0 and self.max_keypoints == 0:
            del data["keypoint_bytes"], data["max_keypoints"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MapConfig:
        """Inverse of `to_dict`; missing fields take their defaults (a manifest written before
        keypoints existed reads as keypoint_bytes = max_keypoints = 0), unknown keys are ignored."""
        data = dict(data)
        index = IndexConfig.from_dict(data.pop("index", {}))
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(index=index, **{k: v for k, v in data.items() if k in names})


@dataclass(frozen=True)
class HistoryPolicy:
    """How much history a map keeps, and when the writer compacts it (see `Map.compact_history`).

    Every commit adds a version (and a Lance manifest, a transaction file, usually a small fragment);
    left alone, commit time and disk grow with the number of commits. Compaction merges small
    fragments, drops the versions this policy does not keep from our manifest (with the checksums of
    the files only they used) and then has Lance delete their files.
    """

    # The newest acknowledged versions always kept (for `at_version` and `rollback`); tagged versions
    # and versions of views this process still holds are kept too.
    keep_versions: int = 16
    # The writer compacts after a commit once this many versions could be dropped (0: on demand only).
    compact_every: int = 64
    # Files of a dropped version stay on disk this long (seconds, by its Lance commit time), so that a
    # reader in another process that still holds it (until its next refresh) keeps getting answers;
    # past it such a read raises `VersionGone`, never anything wrong.
    grace_s: float = 60.0
    # Fragments are merged into ones of up to this many rows; one already as large as the newer
    # fragments after it together is left alone, so a row is rewritten O(log n) times, not at every
    # compaction.
    fragment_rows: int = 4096
    # The centres slab is rewritten once it holds more dead rows (deleted or replaced frames) than
    # live ones and at least this many.
    slab_min_dead_rows: int = 1024

    def __post_init__(self) -> None:
        if self.keep_versions < 1:
            raise ValueError("keep_versions must be >= 1 (the head is always kept)")
        if self.compact_every < 0 or self.grace_s < 0 or self.slab_min_dead_rows < 0:
            raise ValueError("compact_every, grace_s and slab_min_dead_rows must be >= 0")
        if self.fragment_rows < 1:
            raise ValueError("fragment_rows must be >= 1")


def _default_build_threads() -> int:
    return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class OpenOptions:
    """Runtime knobs of an opened map (never part of the map itself)."""

    # "full": at open (and at `at_version`), hash every file the version consists of (Lance manifest,
    # data files, deletion files) against the manifest's checksums -- ~2.2 s/GiB on the dev VM.
    # "lazy": hash only the manifests and deletion files at open; data are then protected by the
    # per-row digests checked on every read (see `verify_rows_on_read`).
    # "background": open as "lazy", then hash the data files in a background thread; if one fails the
    # map refuses every read from then on (`Map.wait_verified` waits for the result). Fast open, and the
    # whole-file guarantee of "full" a few seconds later. All three refuse to serve corrupt data.
    verify: VerifyMode = "full"
    # Check the per-row digests of everything read (centres, records, descriptors): ~1 ms per 1 MB.
    verify_rows_on_read: bool = True
    # After each commit, read the new rows back and compare their digests with what was sent, before
    # acknowledging (catches a storage layer that wrote something else than it was given).
    verify_writes: bool = True
    # Override of the map's recorded `IndexConfig` (e.g. force HNSW for a benchmark).
    index: IndexConfig | None = None
    # FAISS OpenMP threads per query. OpenMP's thread count is per calling thread, so each search sets
    # it for its own thread only; 1 keeps one query from fanning out over every core under load.
    search_threads: int = 1
    # OpenMP threads for index (re)builds.
    build_threads: int = field(default_factory=_default_build_threads)
    # Threads hashing files at open.
    hash_threads: int = 2
    # The index cache is rewritten after a commit once this many frames changed since it was last
    # written, or `index_cache_fraction` of the map, whichever is larger; and at `close()`. An opener
    # catches a stale cache up from the records, so a rare rewrite only costs open time. 0 = every commit.
    index_cache_min_changes: int = 1024
    index_cache_fraction: float = 0.1
    # Readers may write the caches too (index: atomically; centres slab: per row); off for read-only
    # deployments.
    write_index_cache: bool = True
    # Serve `fetch_centres` from the centres slab (`index.centres_cache`): ~0.1 ms + digest checks for
    # 20 frames instead of a ~3 ms Lance take, for ~52 KB per frame more on disk at CSCPR's shapes.
    centres_slab: bool = True
    # Seconds a writer waits for the map's write lock (this process's mutex and the file lock of
    # writers elsewhere, together) before raising `MapBusy`.
    lock_timeout_s: float = 30.0
    # What history compaction keeps, and how often the writer runs it.
    history: HistoryPolicy = field(default_factory=HistoryPolicy)

    def __post_init__(self) -> None:
        if self.verify not in ("full", "lazy", "background"):
            raise ValueError(f"verify must be 'full', 'lazy' or 'background', got {self.verify!r}")
        if self.search_threads < 1 or self.build_threads < 1 or self.hash_threads < 1:
            raise ValueError("thread counts must be >= 1")
        if self.index_cache_min_changes < 0 or self.index_cache_fraction < 0:
            raise ValueError("index cache thresholds must be >= 0")
