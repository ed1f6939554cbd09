"""A read-only, consistent view of one acknowledged map version: search, fetch centres, get frames.

A view binds one Lance dataset version, the id mapping of that version (key <-> frame id <-> row
position) and a `VectorIndex` whose live ids are exactly that version's keys. All three are immutable,
so any number of threads may read a view while a writer prepares the next one; the `Map` swaps views
by one attribute assignment. A search therefore only ever returns frames of the version it ran on.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import lance
import numpy as np
import pyarrow as pa

from index.centres_cache import CentresSlab
from index.config import IndexConfig, MapConfig, OpenOptions
from index.digests import DIGEST_SIZE
from index.errors import (
    CorruptMapError,
    FrameNotFound,
    InvalidRecord,
    KeypointsUnavailable,
    MapNotFound,
    VersionGone,
    lance_errors,
)
from index.faiss_index import VectorIndex, choose_kind
from index.index_cache import CacheHeader, CacheInvalid, list_caches, read_cache
from index.manifest import Manifest, VersionEntry, load_manifest
from index.records import FrameRecord, Intrinsics, Keypoints
from index.schema import (
    CENTRES_COLUMNS,
    DESCRIPTOR_COLUMNS,
    GEOMETRY_COLUMNS,
    IDENT_COLUMNS,
    KEYPOINT_COLUMNS,
    bad_keypoint_rows,
    bad_rows,
    digest_groups,
    fixed_to_numpy,
    geometry_of,
    keypoints_of,
    table_to_records,
)
from index.verify import BackgroundVerifier, VerifiedFiles, VerifyStats, open_version

log = logging.getLogger(__name__)

# Above this share of a version's rows, a full column scan beats `take` by positions.
_SCAN_FRACTION = 0.5


class SearchHit(NamedTuple):
    """One retrieval candidate: `score` is the inner product with the query (higher is better)."""

    frame_id: str
    score: float


@dataclass(frozen=True)
class Centres:
    """SCC centres of N frames, in the order asked for (named as in `FrameRecord`).

    centres [N x C x Dc] float16, centre_xyz [N x C x 3] float32 (camera frame of each database frame).
    """

    frame_ids: tuple[str, ...]
    centres: np.ndarray
    centre_xyz: np.ndarray


@dataclass(frozen=True)
class Geometry:
    """What pose refinement needs of N frames, in the order asked for.

    poses [N x 4 x 4] float64 camera->map; intrinsics one per frame; points one [P_i x 9] float16 array
    per frame (xyz, normal, rgb; camera frame); timestamps in seconds or None.
    """

    frame_ids: tuple[str, ...]
    poses: np.ndarray
    intrinsics: tuple[Intrinsics, ...]
    points: tuple[np.ndarray, ...]
    timestamps: tuple[float | None, ...]


@dataclass(frozen=True)
class Poses:
    """Every frame's pose and timestamp of one version, in storage order (for drawing a map).

    poses [N x 4 x 4] float64 camera->map; timestamps in seconds or None.
    """

    frame_ids: tuple[str, ...]
    poses: np.ndarray
    timestamps: tuple[float | None, ...]


@dataclass(frozen=True)
class ViewContext:
    """What every view of one opened map shares."""

    name: str
    map_dir: Path
    map_uuid: str
    config: MapConfig
    index_config: IndexConfig
    options: OpenOptions
    verified: VerifiedFiles
    # The centres hot path (None: always read centres from the records).
    slab: CentresSlab | None = None
    # Verify mode "background": its `check()` raises once a data file failed.
    verifier: BackgroundVerifier | None = None


@dataclass(frozen=True)
class OpenReport:
    """How a view was obtained: what was verified, where its index came from, how long it took."""

    version: int
    verify_mode: str
    files_verified: int
    bytes_verified: int
    verify_s: float
    # "cache" (exact cache), "cache+catch-up" (older cache brought up to date), "rebuilt" (from the
    # records), or "incremental" (from the previous view of the same process)
    index_source: str
    index_kind: str
    index_changes: int
    cache_problems: tuple[str, ...]
    index_s: float
    total_s: float


class RowMap:
    """Key <-> frame id <-> row position of one version (positions are Lance `take` offsets), and each
    row's centres digest [N x 16] uint8 (what the centres slab is checked against)."""

    def __init__(self, keys: np.ndarray, frame_ids: list[str], centres_digests: np.ndarray) -> None:
        self.keys = np.asarray(keys, dtype=np.int64)
        self.frame_ids = frame_ids
        self.centres_digests = np.asarray(centres_digests, dtype=np.uint8).reshape(
            len(self.keys), DIGEST_SIZE
        )
        self.position_of = {f: i for i, f in enumerate(frame_ids)}
        self._order = np.argsort(self.keys, kind="stable")
        self._sorted = self.keys[self._order]

    def appended(self, keys: np.ndarray, frame_ids: list[str], centres_digests: np.ndarray) -> RowMap:
        """The mapping after an append of new frames (Lance puts the new fragment last, rows in order)."""
        return RowMap(
            np.concatenate([self.keys, np.asarray(keys, dtype=np.int64)]),
            self.frame_ids + list(frame_ids),
            np.concatenate([self.centres_digests, np.asarray(centres_digests, dtype=np.uint8)]),
        )

    def without(self, keys: np.ndarray) -> RowMap:
        """The mapping after deleting `keys` (a deletion only hides rows, the others keep their order)."""
        keep = ~np.isin(self.keys, keys)
        return RowMap(
            self.keys[keep],
            [f for f, k in zip(self.frame_ids, keep, strict=True) if k],
            self.centres_digests[keep],
        )

    def positions_of_keys(self, keys: np.ndarray) -> np.ndarray:
        """Row positions of `keys` (all must be present)."""
        keys = np.asarray(keys, dtype=np.int64)
        if keys.size == 0:
            return np.zeros(0, dtype=np.int64)
        idx = np.searchsorted(self._sorted, keys)
        idx = np.minimum(idx, max(len(self._sorted) - 1, 0))
        if len(self._sorted) == 0 or not np.array_equal(self._sorted[idx], keys):
            raise KeyError("key not in this version")
        return self._order[idx]


class MapView:
    """Reads of one acknowledged version (see the module docstring)."""

    def __init__(
        self,
        ctx: ViewContext,
        entry: VersionEntry,
        dataset: lance.LanceDataset,
        rows: RowMap,
        index: VectorIndex,
    ) -> None:
        self._ctx = ctx
        self.entry = entry
        self.dataset = dataset
        self.rows = rows
        self.index = index

    @property
    def name(self) -> str:
        """The map's name."""
        return self._ctx.name

    @property
    def config(self) -> MapConfig:
        """The map's config."""
        return self._ctx.config

    @property
    def version(self) -> int:
        """The acknowledged version this view reads."""
        return self.entry.version

    @property
    def has_keypoints(self) -> bool:
        """Whether the map stores keypoints (created with `MapConfig.keypoint_bytes` > 0)."""
        return self.config.keypoint_bytes > 0

    @property
    def frame_count(self) -> int:
        """Frames in this version."""
        return len(self.rows.frame_ids)

    def frame_ids(self) -> list[str]:
        """All frame ids of this version, in storage order."""
        return list(self.rows.frame_ids)

    def __contains__(self, frame_id: object) -> bool:
        return frame_id in self.rows.position_of

    def key_of(self, frame_id: str) -> int:
        """The FAISS id of a frame (stable for as long as that record is stored)."""
        return int(self.rows.keys[self._positions([frame_id])[0]])

    # queries ---------------------------------------------------------------------------------------
    def search(self, descriptor: np.ndarray, top_n: int = 20) -> list[SearchHit]:
        """The `top_n` frames whose global descriptors have the largest inner product with `descriptor`.

        descriptor [D] float32 (L2-normalised, like the stored ones; it is not re-normalised here).
        Returns at most `top_n` hits, best first; fewer when the map is smaller.
        """
        self._guard()
        query = np.asarray(descriptor, dtype=np.float32)
        if query.shape != (self.config.descriptor_dim,):
            raise InvalidRecord(
                "<query>", "descriptor", f"shape {list(query.shape)}, expected [{self.config.descriptor_dim}]"
            )
        if not np.isfinite(query).all():
            raise InvalidRecord("<query>", "descriptor", "contains NaN or infinity")
        if top_n < 1:
            raise ValueError("top_n must be >= 1")
        keys, scores = self.index.search(
            query, top_n, self._ctx.index_config, self._ctx.options.search_threads
        )
        try:
            positions = self.rows.positions_of_keys(keys)
        except KeyError as exc:  # cannot happen by construction; never answer with a foreign frame
            raise CorruptMapError(self.name, "the index returned a key this version does not hold") from exc
        return [SearchHit(self.rows.frame_ids[p], float(s)) for p, s in zip(positions, scores, strict=True)]

    def fetch_centres(self, frame_ids: list[str]) -> Centres:
        """Centres and centre coordinates of `frame_ids`, in one read (raises `FrameNotFound`).

        From the centres slab where its rows verify against the records' digests (always checked:
        the slab is a cache), else from the records (checked per `verify_rows_on_read`), filling the
        slab on the way.
        """
        self._guard()
        positions = self._positions(frame_ids)
        slab = self._ctx.slab
        if slab is None:
            features, xyz = self._centres_from_records(positions)
            return Centres(tuple(frame_ids), features, xyz)
        keys = self.rows.keys[positions]
        features, xyz, ok = slab.read(keys, self.rows.centres_digests[positions])
        if not ok.all():
            missing = np.flatnonzero(~ok)
            f_missing, x_missing = self._centres_from_records(positions[missing])
            features[missing] = f_missing
            xyz[missing] = x_missing
            slab.write(keys[missing], f_missing, x_missing)
        return Centres(tuple(frame_ids), features, xyz)

    def _centres_from_records(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """features [N x C x Dc] float16 and xyz [N x C x 3] float32 of rows at `positions`, from Lance."""
        cfg = self.config
        check = self._ctx.options.verify_rows_on_read
        table = self.rows_at(positions, CENTRES_COLUMNS if check else CENTRES_COLUMNS[:-1])
        if check:
            self._check_rows(table, "centres")
        features = fixed_to_numpy(table, "centres", np.float16, (cfg.num_centres, cfg.centre_dim))
        xyz = fixed_to_numpy(table, "centre_xyz", np.float32, (cfg.num_centres, 3))
        return features, xyz

    def fetch_geometry(self, frame_ids: list[str]) -> Geometry:
        """Poses, intrinsics and stored points of `frame_ids` (for pose refinement), in one read.

        Reads neither descriptors nor centres; checks the rows' record digests per
        `verify_rows_on_read`. Raises `FrameNotFound`.
        """
        self._guard()
        check = self._ctx.options.verify_rows_on_read
        table = self.rows_at(self._positions(frame_ids), GEOMETRY_COLUMNS if check else GEOMETRY_COLUMNS[:-1])
        if check:
            self._check_rows(table, "record")
        geo = geometry_of(table)
        return Geometry(
            tuple(frame_ids), geo.poses, tuple(geo.intrinsics), tuple(geo.points), tuple(geo.timestamps)
        )

    def fetch_keypoints(self, frame_ids: list[str]) -> list[Keypoints]:
        """The stored keypoints of `frame_ids` (one `Keypoints` each, in that order), in one read.

        Each: xyz [K x 3] float32 (camera frame of that database frame, metres, OpenCV axes),
        descriptors [K x B] uint8; K may be 0. Reads the keypoint columns only and checks their digest
        per `verify_rows_on_read` (`CorruptMapError` on a mismatch). Raises `KeypointsUnavailable` for
        a map created without keypoints, `FrameNotFound` for an unknown id.
        """
        self._guard()
        if not self.has_keypoints:
            raise KeypointsUnavailable(self.name)
        check = self._ctx.options.verify_rows_on_read
        positions = self._positions(frame_ids)
        # Rows in storage order, decoded once, then put in the order asked (cheaper than reordering
        # the table's list columns).
        unique, inverse = np.unique(positions, return_inverse=True)
        columns = KEYPOINT_COLUMNS if check else KEYPOINT_COLUMNS[:-1]
        table = _take_sorted(self._ctx, self.dataset, self.rows, unique, columns)
        keypoints = keypoints_of(table, self.config)
        if check:
            bad = bad_keypoint_rows(table, keypoints)
            if bad:
                raise _digest_mismatch(self._ctx, "keypoints", bad)
        return [keypoints[i] for i in inverse]

    def all_poses(self) -> Poses:
        """Pose and timestamp of every frame of this version, in one scan of those two columns.

        The rows' record digests are not checked here: they also cover the stored points, so checking
        them would read the whole map; the keys are checked against the id mapping, and with verify
        "full" (the default) or "background" the data files themselves are hashed.
        """
        self._guard()
        with view_reads(self._ctx, self.dataset, "scan poses"):
            table = self.dataset.to_table(columns=["key", "timestamp", "pose"])
        if not np.array_equal(table.column("key").to_numpy(), self.rows.keys):
            raise CorruptMapError(self.name, "pose scan disagrees with the id mapping", "records.lance")
        poses = fixed_to_numpy(table, "pose", np.float64, (4, 4))
        poses.setflags(write=False)
        timestamps = tuple(table.column("timestamp").to_pylist())
        return Poses(tuple(self.rows.frame_ids), poses, timestamps)

    def get_frame(self, frame_id: str) -> FrameRecord:
        """The full stored record of one frame (raises `FrameNotFound`)."""
        return self.get_frames([frame_id])[0]

    def get_frames(self, frame_ids: list[str]) -> list[FrameRecord]:
        """Full stored records of `frame_ids`, in that order, in one read."""
        self._guard()
        table = self.rows_at(self._positions(frame_ids), None)
        if self._ctx.options.verify_rows_on_read:
            for group in digest_groups(self.config):
                self._check_rows(table, group)
        return table_to_records(table, self.config)

    def rows_at(self, positions: np.ndarray, columns: list[str] | None = None) -> pa.Table:
        """The stored rows at storage `positions` (`rows.positions_of_keys`), in that order, as an Arrow
        table of `columns` (None: every column) plus `key`; raises CorruptMapError when a row's key is
        not the one the id mapping expects. Digests are not checked (see `get_frames` for that)."""
        return _take(self._ctx, self.dataset, self.rows, positions, columns)

    def export(self, path: Path | str) -> Path:
        """Write this version to one portable, checksummed file (see `index.export`)."""
        self._guard()
        from index.export import export_view  # export imports this module

        return export_view(self, Path(path))

    # internals --------------------------------------------------------------------------------------
    def _guard(self) -> None:
        if self._ctx.verifier is not None:
            self._ctx.verifier.check()

    def _positions(self, frame_ids: list[str]) -> np.ndarray:
        if isinstance(frame_ids, str):
            raise TypeError("frame_ids must be a list of strings, not one string")
        lookup = self.rows.position_of
        missing = [f for f in frame_ids if f not in lookup]
        if missing:
            raise FrameNotFound(self.name, missing, self.version)
        return np.fromiter((lookup[f] for f in frame_ids), dtype=np.int64, count=len(frame_ids))

    def _check_rows(self, table: pa.Table, group: str) -> None:
        _check_rows(self._ctx, table, group)


@contextlib.contextmanager
def view_reads(ctx: ViewContext, dataset: lance.LanceDataset, what: str) -> Iterator[None]:
    """`lance_errors` for reads of one version, saying why files are missing when it is not corruption.

    Lance files are never rewritten, so a read that fails while the files were in place can only
    have lost them to the store changing under the reader: the map deleted (`MapNotFound`), deleted
    and re-created under the same name (`MapNotFound`: the old files are gone and the new map's files
    have other names, so nothing foreign is ever read), or the version compacted out of the history
    by another process (`VersionGone`). Anything else stays a `CorruptMapError`.
    """
    try:
        with lance_errors(ctx.name, what):
            yield
    except CorruptMapError as exc:
        try:
            manifest = load_manifest(ctx.map_dir, ctx.name)
        except FileNotFoundError:
            raise MapNotFound(ctx.name, "deleted while it was being read") from exc
        except CorruptMapError:
            raise exc from None
        if manifest.uuid != ctx.map_uuid:
            raise MapNotFound(ctx.name, "deleted (and re-created) while it was being read") from exc
        version = int(dataset.version)
        if manifest.entry(version) is None and version < manifest.head:
            raise VersionGone(ctx.name, version, manifest.head) from exc
        raise


def _take(
    ctx: ViewContext,
    dataset: lance.LanceDataset,
    rows: RowMap,
    positions: np.ndarray,
    columns: list[str] | None,
) -> pa.Table:
    """Rows at `positions`, in that order; checks each row's key is the one the mapping expects.

    Lance's `take` returns rows sorted by position (and drops out-of-range ones), so we ask for the
    sorted unique positions and reorder.
    """
    unique, inverse = np.unique(positions, return_inverse=True)
    table = _take_sorted(ctx, dataset, rows, unique, columns)
    if not np.array_equal(inverse, np.arange(len(unique))):
        table = table.take(pa.array(inverse))
    return table


def _take_sorted(
    ctx: ViewContext,
    dataset: lance.LanceDataset,
    rows: RowMap,
    unique: np.ndarray,
    columns: list[str] | None,
) -> pa.Table:
    """Rows at the sorted unique positions `unique`, in that order; checks their keys against the mapping."""
    if columns is not None and "key" not in columns:
        columns = ["key", *columns]
    with view_reads(ctx, dataset, "read rows"):
        table = dataset.take(pa.array(unique, type=pa.int64()), columns=columns)
    got = table.column("key").to_numpy()
    if got.shape != unique.shape or not np.array_equal(got, rows.keys[unique]):
        raise CorruptMapError(ctx.name, "rows read do not match the id mapping", "records.lance")
    return table


def _digest_mismatch(ctx: ViewContext, group: str, bad: list[int]) -> CorruptMapError:
    return CorruptMapError(
        ctx.name, f"{group} digest mismatch for {len(bad)} row(s) (keys {bad[:5]})", "records.lance"
    )


def _check_rows(ctx: ViewContext, table: pa.Table, group: str) -> None:
    bad = bad_rows(table, group, ctx.config)
    if bad:
        raise _digest_mismatch(ctx, group, bad)


def _read_descriptors(
    ctx: ViewContext, dataset: lance.LanceDataset, rows: RowMap, keys: np.ndarray
) -> np.ndarray:
    """Global descriptors [N x D] of `keys`, digest-checked (they feed the index, a long-lived copy)."""
    if keys.size > _SCAN_FRACTION * len(rows.keys):
        with view_reads(ctx, dataset, "scan descriptors"):
            table = dataset.to_table(columns=DESCRIPTOR_COLUMNS)
        if not np.array_equal(table.column("key").to_numpy(), rows.keys):
            raise CorruptMapError(ctx.name, "descriptor scan disagrees with the id scan", "records.lance")
        table = table.take(pa.array(rows.positions_of_keys(keys)))
    else:
        table = _take(ctx, dataset, rows, rows.positions_of_keys(keys), DESCRIPTOR_COLUMNS)
    _check_rows(ctx, table, "descriptor")
    return fixed_to_numpy(table, "descriptor", np.float32, (ctx.config.descriptor_dim,))


def _scan_ids(ctx: ViewContext, entry: VersionEntry, dataset: lance.LanceDataset) -> RowMap:
    lazy = ctx.options.verify != "full"
    with view_reads(ctx, dataset, "scan frame ids"):
        columns = [*(IDENT_COLUMNS if lazy else ["key", "frame_id"]), "centres_digest"]
        table = dataset.to_table(columns=columns)
    if lazy:
        # In lazy mode the data files were not hashed, so the mapping is checked row by row.
        bad = bad_rows(table, "ident", ctx.config)
        if bad:
            raise CorruptMapError(ctx.name, f"ident digest mismatch for keys {bad[:5]}", "records.lance")
    keys = table.column("key").to_numpy()
    ids = table.column("frame_id").to_pylist()
    if len(ids) != entry.frame_count:
        raise CorruptMapError(
            ctx.name,
            f"version {entry.version} has {len(ids)} frames, the manifest recorded {entry.frame_count}",
        )
    if len(set(ids)) != len(ids) or np.unique(keys).size != keys.size:
        raise CorruptMapError(ctx.name, f"version {entry.version} has duplicate frame ids or keys")
    digests = column_bytes(table, "centres_digest")
    return RowMap(keys, ids, digests)


def column_bytes(table: pa.Table, name: str) -> np.ndarray:
    """A fixed_size_binary[16] column as [N x 16] uint8 (zero-copy where Arrow allows)."""
    col = table.column(name).combine_chunks()
    if len(col) == 0:
        return np.zeros((0, DIGEST_SIZE), dtype=np.uint8)
    buf = col.buffers()[1]
    flat = np.frombuffer(buf, dtype=np.uint8, count=(col.offset + len(col)) * DIGEST_SIZE)
    return flat[col.offset * DIGEST_SIZE :].reshape(len(col), DIGEST_SIZE)


def build_view(
    ctx: ViewContext,
    manifest: Manifest,
    entry: VersionEntry,
    *,
    base: MapView | None = None,
    known: Callable[[np.ndarray], np.ndarray | None] | None = None,
    dataset: lance.LanceDataset | None = None,
    rows: RowMap | None = None,
) -> tuple[MapView, OpenReport]:
    """The view of `entry`, verifying its files per `ctx.options.verify`.

    The index comes from `base`'s index when given (incremental: the previous view of this process),
    else from the best cache file, else is rebuilt from the records. `known(keys)` may supply vectors
    the caller holds in memory (a writer's own batch), saving their read back. `dataset`, when given,
    is already open at that version and was written and hashed by this process; `rows`, when given,
    is its id mapping derived from the previous one (saves a scan per commit; every row the writer
    reads back, and every later read, checks the mapping's keys against the rows it gets).
    """
    start = time.perf_counter()
    if dataset is None:
        dataset, stats = open_version(
            ctx.name, ctx.map_dir, manifest, entry, ctx.options.verify, ctx.verified, ctx.options.hash_threads
        )
    else:
        stats = VerifyStats(0, 0, 0.0)
    if rows is None:
        rows = _scan_ids(ctx, entry, dataset)
    elif len(rows.keys) != entry.frame_count:
        raise CorruptMapError(
            ctx.name, f"version {entry.version} has {entry.frame_count} frames, expected {len(rows.keys)}"
        )

    def fetch(keys: np.ndarray) -> np.ndarray:
        if known is not None:
            vectors = known(keys)
            if vectors is not None:
                return vectors
        return _read_descriptors(ctx, dataset, rows, keys)

    t_index = time.perf_counter()
    problems: list[str] = []
    threads = ctx.options.build_threads
    index: VectorIndex | None = None
    if base is not None:
        index, changes = base.index.synced(rows.keys, fetch, ctx.index_config, threads)
        source = "incremental"
    else:
        digest = manifest.files[entry.lance_manifest].digest
        caches = list_caches(ctx.map_dir / "index")
        # The exact version first, of the kind this size wants, then the newest; any cache of this map
        # can be caught up (a cache of the other kind is converted from the vectors it holds).
        wanted = choose_kind(len(rows.keys), ctx.index_config)
        caches.sort(key=lambda c: (c[0] != entry.version, c[1] != wanted, -c[0]))
        for version, _, path in caches:
            try:
                cached, header = read_cache(path, ctx.map_uuid, ctx.config.descriptor_dim)
                index, changes = cached.synced(rows.keys, fetch, ctx.index_config, threads)
            except (CacheInvalid, ValueError) as exc:  # ValueError: FAISS content inconsistent with itself
                problems.append(f"{path.name}: {exc}")
                log.warning("map %r: ignoring index cache %s: %s", ctx.name, path.name, exc)
                index = None
                continue
            exact = version == entry.version and header.lance_manifest_digest == digest
            same = exact and changes == 0 and index.kind == header.kind
            source = "cache" if same else "cache+catch-up"
            break
        if index is None:
            kind = choose_kind(len(rows.keys), ctx.index_config)
            vectors = (
                fetch(rows.keys) if len(rows.keys) else np.zeros((0, ctx.config.descriptor_dim), np.float32)
            )
            index = VectorIndex.build(
                kind, ctx.config.descriptor_dim, rows.keys, vectors, ctx.index_config, threads
            )
            changes = len(rows.keys)
            source = "rebuilt"
    view = MapView(ctx, entry, dataset, rows, index)
    now = time.perf_counter()
    report = OpenReport(
        version=entry.version,
        verify_mode=ctx.options.verify,
        files_verified=stats.files,
        bytes_verified=stats.bytes,
        verify_s=stats.seconds,
        index_source=source,
        index_kind=index.kind,
        index_changes=changes,
        cache_problems=tuple(problems),
        index_s=now - t_index,
        total_s=now - start,
    )
    return view, report


def cache_header(ctx: ViewContext, manifest: Manifest, view: MapView) -> CacheHeader:
    """The header a cache of `view`'s index carries."""
    return CacheHeader(
        map_uuid=ctx.map_uuid,
        version=view.version,
        lance_manifest_digest=manifest.files[view.entry.lance_manifest].digest,
        kind=view.index.kind,
        dim=view.index.dim,
        ntotal=view.index.ntotal,
    )
