"""An opened map: reads through the current view, writes as acknowledged versions.

Write protocol (one writer per map: an in-process mutex plus an fcntl lock on `writer.lock`):
  1. take the locks, re-read our manifest (another process may have committed) and catch up;
  2. if Lance has versions newer than our head (a writer died between Lance's commit and ours), restore
     the head as Lance's newest version, so the next commit builds on acknowledged data only;
  3. commit the batch to Lance (one Lance version: append, merge-insert for re-sent ids, or delete);
  4. hash and fsync every new file, fsync their folders;
  5. build the next view (index updated copy-on-write) and read the written rows back against the
     digests we computed (`verify_writes`);
  6. write our manifest atomically naming the new version: *this* is the acknowledgement;
  7. swap the view, maybe rewrite the index cache, return the version;
  8. once enough versions are droppable (`HistoryPolicy.compact_every`), compact the history under the
     same locks (`index.history`: merge small fragments, drop old versions, delete their files).
A crash before 6 leaves the map at its previous version (the Lance version is rolled back by 2 of the
next writer); after 6 the batch is durable and complete. Readers never take a lock: they read our
manifest (replaced atomically) and Lance files (immutable).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import lance
import numpy as np
import pyarrow as pa

from index.centres_cache import SLAB_NAME, CentresSlab
from index.checksums import FileSum, hash_file
from index.config import HistoryPolicy, MapConfig, OpenOptions
from index.durability import fsync_dir, parallel_io, remove_stale_tmp
from index.errors import (
    CorruptMapError,
    FrameNotFound,
    MapBusy,
    MapClosed,
    MapNotFound,
    StoreError,
    VersionNotFound,
    lance_errors,
)
from index.history import (
    DELETED_SHARE,
    HistoryReport,
    droppable,
    kept_versions,
    merge_plan,
    pruned,
    remove_unkept,
    tracked_paths,
)
from index.index_cache import CACHE_DIR, prune_caches, write_cache
from index.locks import WRITER_LOCK, LockGone, exclusive_lock
from index.manifest import MANIFEST_NAME, Manifest, VersionEntry, load_manifest, save_manifest
from index.names import validate_frame_id
from index.records import FrameRecord, Keypoints, normalize_record, require_unique_ids
from index.schema import CENTRES_COLUMNS, bad_rows, digest_groups, fixed_to_numpy, records_to_table
from index.verify import (
    RECORDS_DIR,
    BackgroundVerifier,
    VerifiedFiles,
    lance_manifest_paths,
    list_files,
    verify_all,
)
from index.view import (
    Centres,
    Geometry,
    MapView,
    OpenReport,
    RowMap,
    SearchHit,
    ViewContext,
    build_view,
    cache_header,
    column_bytes,
)

log = logging.getLogger(__name__)


class _NothingMerged(Exception):
    """Lance's compaction found nothing to rewrite (it committed no version)."""


@dataclass(frozen=True)
class VersionInfo:
    """One acknowledged version of a map."""

    version: int
    op: str  # create | import | add | delete | rollback
    committed_at: float  # unix seconds
    frame_count: int
    tag: str | None
    source_version: int | None  # for a rollback: the version it restored


@dataclass(frozen=True)
class VerifyReport:
    """What `Map.verify` checked (it raises `CorruptMapError` on the first problem instead)."""

    files: int
    bytes: int
    rows: int
    seconds: float


class Map:
    """One map of a `MapStore`, opened for reading and writing (see the module docstring).

    Reads (`search`, `fetch_centres`, `get_frame`...) go to the current view and are safe from any
    number of threads, concurrently with one writing thread. Another process's commits become
    visible after `refresh()` (a writer of this object sees them before each commit anyway).
    """

    def __init__(self, map_dir: Path, name: str, options: OpenOptions) -> None:
        """Open the map in `map_dir` (use `MapStore.open_map`)."""
        self._dir = map_dir
        self._options = options
        try:
            manifest = load_manifest(map_dir, name)
        except FileNotFoundError as exc:
            raise MapNotFound(name) from exc
        self._manifest = manifest
        verified = VerifiedFiles()
        self._ctx = ViewContext(
            name=name,
            map_dir=map_dir,
            map_uuid=manifest.uuid,
            config=manifest.config,
            index_config=options.index or manifest.config.index,
            options=options,
            verified=verified,
            slab=CentresSlab(map_dir / CACHE_DIR / SLAB_NAME, manifest.config, options.write_index_cache)
            if options.centres_slab
            else None,
            verifier=BackgroundVerifier(name, map_dir, verified) if options.verify == "background" else None,
        )
        self._write_mutex = threading.Lock()
        self._cache_mutex = threading.Lock()
        self._closed = False
        self._manifest_stamp: tuple[int, int, int] | None = None
        # Views handed out (snapshot, at_version): history compaction keeps their versions while held.
        self._pins: weakref.WeakSet[MapView] = weakref.WeakSet()
        try:
            view, report = build_view(self._ctx, manifest, manifest.head_entry)
        except BaseException:
            self._release()
            raise
        self._view = view
        if self._ctx.verifier is not None:
            self._ctx.verifier.submit(manifest, manifest.head_entry)
        self.open_report: OpenReport = report
        self._unpersisted = 0 if report.index_source == "cache" else max(report.index_changes, 1)
        self._maybe_persist_index()

    # properties ----------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """The map's name."""
        return self._ctx.name

    @property
    def config(self) -> MapConfig:
        """The map's config (shapes, model fingerprint, recorded index config)."""
        return self._ctx.config

    @property
    def version(self) -> int:
        """The acknowledged version the current view reads."""
        return self._live().version

    @property
    def frame_count(self) -> int:
        """Frames in the current version."""
        return self._live().frame_count

    @property
    def index_kind(self) -> str:
        """The current index kind: "flat" (exact) or "hnsw"."""
        return self._live().index.kind

    def snapshot(self) -> MapView:
        """The current view: use it for several reads that must see one version (history compaction
        keeps its version while the view is referenced)."""
        view = self._live()
        self._pins.add(view)
        return view

    # reads ---------------------------------------------------------------------------------------
    def search(self, descriptor: np.ndarray, top_n: int = 20) -> list[SearchHit]:
        """`(frame_id, score)` of the `top_n` best frames by inner product (see `MapView.search`)."""
        return self._live().search(descriptor, top_n)

    def fetch_centres(self, frame_ids: list[str]) -> Centres:
        """Centres [N x C x Dc] float16 and coordinates [N x C x 3] of `frame_ids`, in one read."""
        return self._live().fetch_centres(frame_ids)

    def fetch_geometry(self, frame_ids: list[str]) -> Geometry:
        """Poses, intrinsics and points of `frame_ids` for pose refinement, in one read."""
        return self._live().fetch_geometry(frame_ids)

    @property
    def has_keypoints(self) -> bool:
        """Whether the map stores keypoints (created with `MapConfig.keypoint_bytes` > 0)."""
        return self.config.keypoint_bytes > 0

    def fetch_keypoints(self, frame_ids: list[str]) -> list[Keypoints]:
        """Keypoints (xyz [K x 3] float32, descriptors [K x B] uint8) of `frame_ids`, in one read
        (see `MapView.fetch_keypoints`; `KeypointsUnavailable` on a map created without keypoints)."""
        return self._live().fetch_keypoints(frame_ids)

    def get_frame(self, frame_id: str) -> FrameRecord:
        """The full stored record of one frame."""
        return self._live().get_frame(frame_id)

    def get_frames(self, frame_ids: list[str]) -> list[FrameRecord]:
        """Full stored records of several frames, in one read."""
        return self._live().get_frames(frame_ids)

    def frame_ids(self) -> list[str]:
        """All frame ids of the current version."""
        return self._live().frame_ids()

    def __contains__(self, frame_id: object) -> bool:
        return frame_id in self._live()

    def versions(self) -> list[VersionInfo]:
        """Every acknowledged version, oldest first."""
        self._check_open()
        return [
            VersionInfo(e.version, e.op, e.committed_at, e.frame_count, e.tag, e.source_version)
            for e in self._manifest.versions
        ]

    def at_version(self, version: int) -> MapView:
        """A read-only view of an acknowledged version (its files verified per the verify mode)."""
        view = self._live()
        if version == view.version:
            self._pins.add(view)
            return view
        manifest = self._manifest
        if manifest.entry(version) is None:
            manifest = self._load_manifest()
        entry = manifest.entry(version)
        if entry is None:
            raise VersionNotFound(self.name, version, [v.version for v in manifest.versions])
        older = build_view(self._ctx, manifest, entry, base=view)[0]
        if self._ctx.verifier is not None:
            self._ctx.verifier.submit(manifest, entry)
        self._pins.add(older)
        return older

    def refresh(self) -> int:
        """Pick up versions committed by other processes; returns the current version."""
        with self._write_mutex:
            self._check_open()
            self._catch_up(self._load_manifest())
        return self.version

    # writes --------------------------------------------------------------------------------------
    def validate(self, record: FrameRecord) -> FrameRecord:
        """`record` as this map stores it (canonical dtypes), or `InvalidRecord` / `ModelMismatch` naming
        the field: the check `add_frames` makes, for a caller that rejects bad records one at a time."""
        return normalize_record(record, self.config, self.name)

    def add_frames(
        self, records: Sequence[FrameRecord], *, tag: str | None = None, validated: bool = False
    ) -> int:
        """Store a batch of frames as one new version and return it (once durable).

        Idempotent by frame id: a frame id already in the map is replaced by the new record (with a
        new FAISS key). The batch is all-or-nothing. Raises `InvalidRecord` / `ModelMismatch` before
        anything is written. An empty batch commits nothing and returns the current version.
        `validated`: every record is what `validate` returned for it on this map, so it is not checked
        again (the service validates frame by frame, to reject a bad frame alone).
        """
        batch = list(records) if validated else [self.validate(r) for r in records]
        # Also for validated records: one version naming a frame id twice would be a corrupt map.
        require_unique_ids(batch)
        if not batch:
            return self.version
        with self._writing() as manifest:
            view = self._view
            replaces = any(r.frame_id in view for r in batch)
            keys = np.arange(manifest.next_key, manifest.next_key + len(batch), dtype=np.int64)
            table = records_to_table(batch, keys, self.config)
            vectors = {int(k): r.descriptor for k, r in zip(keys, batch, strict=True)}

            def write() -> lance.LanceDataset:
                if replaces:
                    target = lance.dataset(str(self._records_dir))
                    target.merge_insert(
                        "frame_id"
                    ).when_matched_update_all().when_not_matched_insert_all().execute(table)
                    return target
                return lance.write_dataset(table, str(self._records_dir), mode="append")

            def known(wanted: np.ndarray) -> np.ndarray | None:
                if all(int(k) in vectors for k in wanted):
                    return np.stack([vectors[int(k)] for k in wanted])
                return None

            rows = (
                None
                if replaces
                else view.rows.appended(
                    keys, [r.frame_id for r in batch], column_bytes(table, "centres_digest")
                )
            )
            version = self._commit(
                manifest, "add", tag, write, next_key=int(keys[-1]) + 1, written=table, known=known, rows=rows
            )
            if self._ctx.slab is not None:  # after the acknowledgement: the slab only holds acknowledged keys
                self._ctx.slab.write(
                    keys, np.stack([r.centres for r in batch]), np.stack([r.centre_xyz for r in batch])
                )
            return version

    def delete_frames(
        self, frame_ids: Sequence[str], *, missing_ok: bool = False, tag: str | None = None
    ) -> int:
        """Delete frames as one new version and return it.

        Raises `FrameNotFound` if an id is not in the map, unless `missing_ok` (then unknown ids are
        skipped, and nothing at all to delete commits nothing).
        """
        if isinstance(frame_ids, str):
            raise TypeError("frame_ids must be a list of strings, not one string")
        ids = list(dict.fromkeys(validate_frame_id(f) for f in frame_ids))
        with self._writing() as manifest:
            view = self._view
            missing = [f for f in ids if f not in view]
            if missing and not missing_ok:
                raise FrameNotFound(self.name, missing, view.version)
            keys = sorted(view.key_of(f) for f in ids if f in view)
            if not keys:
                return view.version

            def write() -> lance.LanceDataset:
                target = lance.dataset(str(self._records_dir))
                # Keys are integers: the predicate needs no quoting of user strings.
                result = target.delete(f"key IN ({', '.join(map(str, keys))})")
                deleted = result["num_deleted_rows"] if isinstance(result, dict) else len(keys)
                if deleted != len(keys):
                    raise CorruptMapError(self.name, f"delete removed {deleted} rows, expected {len(keys)}")
                return target

            rows = view.rows.without(np.asarray(keys, dtype=np.int64))
            return self._commit(manifest, "delete", tag, write, next_key=manifest.next_key, rows=rows)

    def rollback(self, version: int, *, tag: str | None = None) -> int:
        """Make the content of an earlier acknowledged `version` current, as a new version (returned).

        Nothing is lost: the versions after `version` stay readable with `at_version`.
        """
        with self._writing() as manifest:
            entry = manifest.entry(version)
            if entry is None:
                raise VersionNotFound(self.name, version, [v.version for v in manifest.versions])
            # Verify what is being restored before it becomes the head.
            build_view(self._ctx, manifest, entry, base=self._view)

            def write() -> lance.LanceDataset:
                target = lance.dataset(str(self._records_dir), version=version)
                target.restore()
                return target

            return self._commit(
                manifest, "rollback", tag, write, next_key=manifest.next_key, source_version=version
            )

    # maintenance ---------------------------------------------------------------------------------
    def compact(self, *, target_rows_per_fragment: int = 1 << 20, tag: str | None = None) -> int:
        """Merge the small fragments that batch ingest leaves (one per batch) and drop deleted rows, as a
        new version with the same frames; returns it (or the current version if nothing was merged).

        Fewer fragments make `fetch_centres` cheaper. Every row is checked against its digests before
        the new version is acknowledged, since Lance rewrote them. Older versions stay readable.
        """
        with self._writing() as manifest:
            fragments = self._view.dataset.get_fragments()
            if len(fragments) <= 1 and not any(f.metadata.deletion_file for f in fragments):
                return self._view.version

            def write() -> lance.LanceDataset:
                target = lance.dataset(str(self._records_dir))
                target.optimize.compact_files(
                    target_rows_per_fragment=target_rows_per_fragment, materialize_deletions=True
                )
                return target

            version = self._commit(
                manifest, "compact", tag, write, next_key=manifest.next_key, check=_check_all_rows
            )
            if self._ctx.slab is not None:  # drop the slab rows of deleted and replaced frames
                self._ctx.slab.rebuild(_centre_rows(self._view))
            return version

    def compact_history(self, policy: HistoryPolicy | None = None) -> HistoryReport:
        """Bound the map's history (see `index.history`): merge the fragments of recent small commits,
        drop the versions `policy` (default: the open options') does not keep, with their checksums,
        and delete their files once past the grace period. Frames and the head's content are unchanged.

        The writer runs this on its own every `policy.compact_every` droppable versions. A reader
        holding a dropped version keeps its answers: in this process its view keeps the version; in
        another, its files outlive the grace period, after which its reads raise `VersionGone`.
        """
        with self._writing(compact=False) as manifest:
            return self._compact_history(manifest, policy or self._options.history)

    def export(self, path: Path | str) -> Path:
        """Write the current version to one portable, checksummed file (see `index.export`)."""
        return self._live().export(path)

    def persist_index(self) -> Path | None:
        """Write the index cache of the current version now; returns its path (None if disabled)."""
        return self._persist_index(self._live())

    def verify(self) -> VerifyReport:
        """Deep check: hash every recorded file of every version (transaction files included), check that
        every version references recorded files only, and check every row digest of the head.

        Raises `CorruptMapError` on the first problem. Checks the history as the manifest on disk now
        records it (another writer may have compacted it since this map last read it), again if a
        compaction dropped files while the check ran.
        """
        view = self._live()
        manifest = self._load_manifest()
        for attempt in range(3):
            try:
                stats = verify_all(self.name, self._dir, manifest, self._options.hash_threads)
                break
            except CorruptMapError:
                latest = self._load_manifest()
                if attempt == 2 or latest.files.keys() == manifest.files.keys():
                    raise
                manifest = latest
        start = time.perf_counter()
        rows = _check_all_rows(view)
        return VerifyReport(stats.files, stats.bytes, rows, stats.seconds + time.perf_counter() - start)

    def is_stale(self) -> bool:
        """Whether the store no longer holds this map: deleted, or deleted and re-created under the same
        name by anyone (its manifest names another uuid). One `stat` while the manifest file is unchanged
        since the last check; a holder of a stale map should close it and open the name again."""
        path = self._dir / MANIFEST_NAME
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return True
        stamp = (st.st_ino, st.st_mtime_ns, st.st_size)
        if stamp == self._manifest_stamp:
            return False
        try:
            uuid = load_manifest(self._dir, self.name).uuid
        except FileNotFoundError:
            return True
        except CorruptMapError:  # not known to be another map; its reads report the corruption
            return False
        if uuid != self._ctx.map_uuid:
            return True
        self._manifest_stamp = stamp
        return False

    def close(self) -> None:
        """Write the index cache if it is behind, and release the map. Further calls raise `MapClosed`.

        Waits for a commit of this object in progress (it holds the write mutex): the centres slab and
        the verifier are released only once no write can touch them.
        """
        with self._write_mutex:
            if self._closed:
                return
            if not self.is_stale():  # never write a cache into the folder of another map of that name
                with contextlib.suppress(MapNotFound, OSError):
                    self._maybe_persist_index(force=True)
            self._closed = True
            self._release()

    def _release(self) -> None:
        if self._ctx.slab is not None:
            self._ctx.slab.close()
        if self._ctx.verifier is not None:
            self._ctx.verifier.stop()

    def wait_verified(self, timeout_s: float | None = None) -> bool:
        """Verify mode "background": wait until the data files of every version this map has served are
        hashed; True, or False on timeout. Raises `CorruptMapError` if one failed (the map then refuses
        every read). Other modes verified at open: True at once."""
        self._check_open()
        return True if self._ctx.verifier is None else self._ctx.verifier.wait(timeout_s)

    def __enter__(self) -> Map:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"v{self._view.version}, {self._view.frame_count} frames"
        return f"Map({self.name!r}, {state})"

    # internals -----------------------------------------------------------------------------------
    @property
    def _records_dir(self) -> Path:
        return self._dir / RECORDS_DIR

    def _check_open(self) -> None:
        if self._closed:
            raise MapClosed(self.name)

    def _live(self) -> MapView:
        self._check_open()
        if self._ctx.verifier is not None:
            self._ctx.verifier.check()
        return self._view

    def _load_manifest(self) -> Manifest:
        try:
            manifest = load_manifest(self._dir, self.name)
        except FileNotFoundError as exc:
            raise MapNotFound(self.name, "deleted while open") from exc
        if manifest.uuid != self._ctx.map_uuid:
            raise MapNotFound(self.name, "deleted (and re-created) while open")
        return manifest

    def _catch_up(self, manifest: Manifest) -> None:
        """Install the view of `manifest.head` if it is not the current one (caller holds the mutex)."""
        if manifest.head != self._view.version:
            view, report = build_view(self._ctx, manifest, manifest.head_entry, base=self._view)
            self._view = view
            self._unpersisted += report.index_changes
            if self._ctx.slab is not None:
                self._ctx.slab.reopen_if_replaced()
            if self._ctx.verifier is not None:
                self._ctx.verifier.submit(manifest, manifest.head_entry)
        self._manifest = manifest

    @contextlib.contextmanager
    def _writing(self, compact: bool = True) -> Iterator[Manifest]:
        """Hold the map's writer locks; yields the freshest manifest with its head as the current view.

        With `compact`, the history is compacted after the body when the policy says it is due."""
        self._check_open()
        if self._ctx.verifier is not None:  # never build on a map that failed verification
            self._ctx.verifier.check()
        # One timeout for this process's mutex and the file lock together: writers queued behind a slow
        # commit of one map must not hold every worker thread of the process (and so every map).
        timeout_s = self._options.lock_timeout_s
        deadline = time.monotonic() + timeout_s
        if not self._write_mutex.acquire(timeout=timeout_s):
            raise MapBusy(self.name, timeout_s)
        try:
            self._check_open()  # closed while this writer waited for the mutex
            try:
                with exclusive_lock(
                    self._dir / WRITER_LOCK,
                    timeout_s=max(0.0, deadline - time.monotonic()),
                    name=self.name,
                    create=False,
                ):
                    manifest = self._load_manifest()
                    self._catch_up(manifest)
                    self._roll_back_unacknowledged(manifest)
                    remove_stale_tmp(self._dir, MANIFEST_NAME)
                    yield manifest
                    if compact:
                        self._maybe_compact_history()
            except LockGone as exc:
                raise MapNotFound(self.name, "deleted while open") from exc
        finally:
            self._write_mutex.release()

    def _maybe_compact_history(self) -> None:
        """The scheduled compaction (caller holds the locks). The batch before it is already durable,
        so a failure here is logged, not raised: the next commit tries again."""
        policy = self._options.history
        if policy.compact_every <= 0 or droppable(self._manifest, policy) < policy.compact_every:
            return
        try:
            self._compact_history(self._manifest, policy)
        except (StoreError, OSError) as exc:
            log.error("map %r: history compaction failed: %s", self.name, exc)

    def _compact_history(self, manifest: Manifest, policy: HistoryPolicy) -> HistoryReport:
        start = time.perf_counter()
        before = self._view
        fragments = before.dataset.get_fragments()
        plan = merge_plan(fragments, policy)
        merged = 0
        if plan is not None:
            excluded, merged = plan
            old_ids = {f.fragment_id for f in fragments}

            def write() -> lance.LanceDataset:
                target = lance.dataset(str(self._records_dir))
                metrics = target.optimize.compact_files(
                    target_rows_per_fragment=policy.fragment_rows,
                    materialize_deletions=True,
                    materialize_deletions_threshold=DELETED_SHARE,
                    excluded_fragment_ids=excluded,
                )
                if metrics.fragments_removed == 0:
                    raise _NothingMerged
                return target

            def check(view: MapView) -> None:
                if not np.array_equal(np.sort(view.rows.keys), np.sort(before.rows.keys)):
                    raise CorruptMapError(self.name, "compaction changed the set of frames", RECORDS_DIR)
                _check_all_rows(
                    view, [f for f in view.dataset.get_fragments() if f.fragment_id not in old_ids]
                )

            try:
                self._commit(manifest, "compact", None, write, next_key=manifest.next_key, check=check)
            except _NothingMerged:
                merged = 0
            manifest = self._manifest
        self._maybe_rebuild_slab(policy)
        pinned = {v.version for v in list(self._pins)}
        keep = kept_versions(manifest, policy, pinned)
        dropped = len(manifest.versions) - len(keep)
        with lance_errors(self.name, "open the head"):
            dataset = lance.dataset(str(self._records_dir))
        if dropped:
            live = tracked_paths(dataset, keep, self.name)
            manifest = pruned(manifest, keep, live, self.name)
            save_manifest(self._dir, manifest)  # from here on the dropped versions are gone
            self._manifest = manifest
        # A view of this process may hold a version another process's compaction already dropped.
        removed, freed = remove_unkept(dataset, self._records_dir, keep | pinned, policy.grace_s, self.name)
        return HistoryReport(
            version=manifest.head,
            fragments_merged=merged,
            versions_dropped=dropped,
            versions_kept=len(manifest.versions),
            lance_versions_removed=removed,
            bytes_removed=freed,
            seconds=time.perf_counter() - start,
        )

    def _maybe_rebuild_slab(self, policy: HistoryPolicy) -> None:
        """Rewrite the centres slab without its dead rows (frames deleted or replaced) once they
        outnumber the live ones: each rewrite then costs no more than the rows it frees."""
        slab = self._ctx.slab
        if slab is None:
            return
        live = self._view.frame_count
        dead = slab.stored_rows() - live
        if dead > max(live, policy.slab_min_dead_rows):
            slab.rebuild(_centre_rows(self._view))

    def _roll_back_unacknowledged(self, manifest: Manifest) -> None:
        with lance_errors(self.name, "list versions"):
            latest = self._view.dataset.latest_version
        if latest == manifest.head:
            return
        if latest < manifest.head:
            raise CorruptMapError(
                self.name, f"Lance's newest version {latest} is older than head {manifest.head}"
            )
        log.warning(
            "map %r: Lance versions %d..%d were never acknowledged (a writer died mid-commit); restoring v%d",
            self.name,
            manifest.head + 1,
            latest,
            manifest.head,
        )
        with lance_errors(self.name, f"restore version {manifest.head}"):
            lance.dataset(str(self._records_dir), version=manifest.head).restore()

    def _commit(
        self,
        manifest: Manifest,
        op: str,
        tag: str | None,
        write: Callable[[], lance.LanceDataset],
        *,
        next_key: int,
        written: pa.Table | None = None,
        known: Callable[[np.ndarray], np.ndarray | None] | None = None,
        source_version: int | None = None,
        check: Callable[[MapView], object] | None = None,
        rows: RowMap | None = None,
    ) -> int:
        records_dir = self._records_dir
        before = list_files(records_dir)
        with lance_errors(self.name, "commit"):
            dataset = write()
        new = sorted(list_files(records_dir) - before)
        # One operation may commit several Lance versions (compaction does); the last one is ours.
        lance_manifests = [p for p in new if p in lance_manifest_paths(int(dataset.version))]
        if len(lance_manifests) != 1:
            raise CorruptMapError(
                self.name, f"Lance committed v{dataset.version} but wrote no manifest for it"
            )
        # Lance does not fsync; we do, with the same read that takes the checksum.
        sums: dict[str, FileSum] = dict(
            zip(new, parallel_io(lambda rel: hash_file(records_dir / rel, fsync=True), new), strict=True)
        )
        # Every folder that gained entries, and the dataset folder (covers a subfolder this commit created).
        folders = {records_dir / os.path.dirname(rel) for rel in new}
        parallel_io(fsync_dir, sorted(folders | {records_dir}))
        entry = VersionEntry(
            version=int(dataset.version),
            op=op,
            committed_at=time.time(),
            frame_count=int(dataset.count_rows()),
            lance_manifest=lance_manifests[0],
            tag=tag,
            source_version=source_version,
        )
        candidate = manifest.with_commit(entry, sums, next_key)
        self._ctx.verified.add(new)
        view, report = build_view(
            self._ctx, candidate, entry, base=self._view, known=known, dataset=dataset, rows=rows
        )
        if written is not None and self._options.verify_writes:
            self._verify_written(view, written)
        if check is not None:
            check(view)
        save_manifest(self._dir, candidate)  # the acknowledgement
        self._manifest = candidate
        self._view = view
        self._unpersisted += report.index_changes
        self._maybe_persist_index()
        return entry.version

    def _verify_written(self, view: MapView, written: pa.Table) -> None:
        """Read the rows just committed back and compare them, column by column, with what was sent.

        Byte equality with the input (digests included) implies every digest verifies, and costs a
        memory compare instead of re-hashing.
        """
        keys = written.column("key").to_numpy()
        stored = view.rows_at(view.rows.positions_of_keys(keys))
        for name in written.column_names:
            if not stored.column(name).equals(written.column(name)):
                raise CorruptMapError(
                    self.name, f"write verification: stored {name!r} differs from the input"
                )

    def _maybe_persist_index(self, force: bool = False) -> None:
        if self._unpersisted <= 0 or not self._options.write_index_cache:
            return
        view = self._view
        threshold = max(
            self._options.index_cache_min_changes, self._options.index_cache_fraction * view.frame_count
        )
        if force or self._unpersisted >= threshold:
            self._persist_index(view)

    def _persist_index(self, view: MapView) -> Path | None:
        if not self._options.write_index_cache:
            return None
        with self._cache_mutex:
            try:
                path = write_cache(
                    self._dir / CACHE_DIR, cache_header(self._ctx, self._manifest, view), view.index
                )
                prune_caches(self._dir / CACHE_DIR, view.version)
            except FileNotFoundError as exc:
                raise MapNotFound(self.name, "deleted while open") from exc
            except OSError as exc:  # a cache is an accelerator: failing to write one is not fatal
                log.warning("map %r: could not write the index cache: %s", self.name, exc)
                return None
            if view is self._view:
                self._unpersisted = 0
            return path


def _centre_rows(view: MapView) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(keys, features, xyz) of every row of `view`, in batches, digest-checked (for a slab rebuild)."""
    cfg = view.config
    with lance_errors(view.name, "scan the centres"):
        for batch in view.dataset.to_batches(columns=CENTRES_COLUMNS, batch_size=256):
            table = pa.Table.from_batches([batch])
            bad = bad_rows(table, "centres", cfg)
            if bad:
                raise CorruptMapError(view.name, f"centres digest mismatch for keys {bad[:5]}", RECORDS_DIR)
            yield (
                table.column("key").to_numpy(),
                fixed_to_numpy(table, "centres", np.float16, (cfg.num_centres, cfg.centre_dim)),
                fixed_to_numpy(table, "centre_xyz", np.float32, (cfg.num_centres, 3)),
            )


def _check_all_rows(view: MapView, fragments: Iterable[lance.LanceFragment] | None = None) -> int:
    """Scan every row of `view` (or of its `fragments` only) and check all its digests (four, five with
    keypoints); returns the row count."""
    rows = 0
    keys = []
    groups = digest_groups(view.config)
    if fragments is None:
        batches: Iterable[pa.RecordBatch] = view.dataset.to_batches(batch_size=256)
    else:
        batches = (b for f in fragments for b in f.to_batches(batch_size=256))
    with lance_errors(view.name, "scan the records"):
        for batch in batches:
            table = pa.Table.from_batches([batch])
            for group in groups:
                bad = bad_rows(table, group, view.config)
                if bad:
                    raise CorruptMapError(
                        view.name, f"{group} digest mismatch for keys {bad[:5]}", RECORDS_DIR
                    )
            keys.append(table.column("key").to_numpy())
            rows += table.num_rows
    if fragments is not None:
        return rows
    if rows != view.frame_count or not np.array_equal(np.concatenate(keys) if keys else [], view.rows.keys):
        raise CorruptMapError(view.name, f"scan returned {rows} rows, the version has {view.frame_count}")
    return rows
