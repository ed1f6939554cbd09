"""Bounded history: which versions a map keeps, which fragments are worth merging, and removing the rest.

A commit adds a version; each has a Lance manifest and a transaction file, and usually a small data
fragment. Kept forever, they make our manifest (re-serialised, hashed and fsynced on every commit),
Lance's manifest (it lists every fragment) and the folders every commit lists grow with the number
of commits, and the disk with them. `Map.compact_history` (run by the writer every
`HistoryPolicy.compact_every` droppable versions, or on demand) bounds all of it:

  1. merge the small fragments of the newest commits (and rewrite those with many deleted rows) as
     one "compact" version, acknowledged like any other commit;
  2. drop from our manifest the versions the policy does not keep, and the checksums of every file
     no kept version uses (the manifest is replaced atomically: this is the point of no return);
  3. have Lance delete the manifests and files of the versions we no longer keep, once they are older
     than the grace period (a reader of another process may still hold one until it refreshes).
A crash between 2 and 3 leaves files no kept version references; the next compaction removes them.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import lance

from index.config import HistoryPolicy
from index.errors import CorruptMapError, lance_errors
from index.manifest import Manifest
from index.verify import RECORDS_DIR, lance_manifest_paths

# Lance's default: a fragment with more than this share of its rows deleted is rewritten without them.
DELETED_SHARE = 0.1


@dataclass(frozen=True)
class HistoryReport:
    """What one history compaction did."""

    version: int  # the head afterwards (a new "compact" version when fragments were merged)
    fragments_merged: int  # fragments rewritten into fewer (0: none)
    versions_dropped: int  # acknowledged versions dropped from our manifest
    versions_kept: int
    lance_versions_removed: int  # Lance versions whose files were deleted (dropped now or earlier)
    bytes_removed: int
    seconds: float


def kept_versions(manifest: Manifest, policy: HistoryPolicy, pinned: Iterable[int] = ()) -> set[int]:
    """The acknowledged versions `policy` keeps: the newest `keep_versions`, the tagged ones, and those
    in `pinned` (views this process still reads)."""
    versions = sorted(e.version for e in manifest.versions)
    keep = set(versions[-policy.keep_versions :]) | {manifest.head}
    keep |= {e.version for e in manifest.versions if e.tag is not None}
    return keep | (set(pinned) & set(versions))


def droppable(manifest: Manifest, policy: HistoryPolicy) -> int:
    """How many acknowledged versions a compaction would drop now (pinned ones aside)."""
    return len(manifest.versions) - len(kept_versions(manifest, policy))


def merge_plan(fragments: list[lance.LanceFragment], policy: HistoryPolicy) -> tuple[list[int], int] | None:
    """(ids of the fragments Lance's compaction must leave alone, how many it rewrites), or None when
    nothing is worth rewriting.

    From the newest fragment back, a fragment smaller than `fragment_rows` joins the merge while it is
    no larger than the newer ones merged with it, so merged fragments grow geometrically and a row is
    rewritten O(log n) times; a fragment with more than `DELETED_SHARE` of its rows deleted is
    rewritten wherever it is (that is what frees the space of deleted and replaced frames).
    """
    merge: set[int] = set()
    newer_rows = 0
    growing = True
    dirty = False
    for fragment in reversed(fragments):
        meta = fragment.metadata
        rows = int(meta.physical_rows)
        deleted = int(meta.deletion_file.num_deleted_rows) if meta.deletion_file is not None else 0
        many_deleted = rows > 0 and deleted > DELETED_SHARE * rows
        dirty |= many_deleted
        if growing and rows < policy.fragment_rows and (not merge or rows <= newer_rows):
            merge.add(fragment.fragment_id)
            newer_rows += rows - deleted
        else:
            growing = False
            if many_deleted:
                merge.add(fragment.fragment_id)
    if len(merge) < 2 and not dirty:
        return None
    return [f.fragment_id for f in fragments if f.fragment_id not in merge], len(merge)


def tracked_paths(dataset: lance.LanceDataset, versions: set[int], map_name: str) -> set[str]:
    """Every file (relative to the dataset folder) that the Lance versions `versions` consist of:
    manifests, transaction, data and deletion files."""
    with lance_errors(map_name, "list the files of the kept versions"):
        table = dataset.tracked_files(min_version=min(versions)).read_all()
    paths = set()
    for version, path in zip(
        table.column("version").to_pylist(), table.column("path").to_pylist(), strict=True
    ):
        if version in versions:
            paths.add(path)
    return paths


def pruned(manifest: Manifest, keep: set[int], live: set[str], map_name: str) -> Manifest:
    """`manifest` with only the versions in `keep` and the checksums of the files in `live` (what the
    kept versions consist of; every one must be recorded)."""
    unrecorded = sorted(live - set(manifest.files))
    if unrecorded:
        raise CorruptMapError(
            map_name,
            "a kept version uses a file the manifest does not record",
            f"{RECORDS_DIR}/{unrecorded[0]}",
        )
    return replace(
        manifest,
        versions=tuple(e for e in manifest.versions if e.version in keep),
        files={p: s for p, s in manifest.files.items() if p in live},
    )


def remove_unkept(
    dataset: lance.LanceDataset, records_dir: Path, keep: set[int], grace_s: float, map_name: str
) -> tuple[int, int]:
    """Have Lance delete the versions older than the head that are not in `keep` and were superseded
    (the next version's manifest written) more than `grace_s` seconds ago, with every file only they
    used; returns (versions, bytes) removed. A reader elsewhere reads a version until it refreshes
    after it was superseded, so that is when its grace starts, not when it was written.

    The caller holds the map's writer lock, so no commit is in flight and no file of a failed one can
    still be on its way: Lance may delete unreferenced files at once (`delete_unverified`).
    """
    now = time.time()
    head = int(dataset.version)
    old = []
    with lance_errors(map_name, "list versions"):
        versions = sorted(int(v["version"]) for v in dataset.versions())
    for version, successor in zip(versions, versions[1:], strict=False):
        if version >= head or version in keep:
            continue
        if _manifest_age(records_dir, successor, now) >= grace_s:
            old.append(version)
    if not old:
        return 0, 0
    with lance_errors(map_name, "remove old versions"):
        stats = dataset.cleanup_old_versions(
            versions=old, delete_unverified=True, error_if_tagged_old_versions=False
        )
    return len(old), int(stats.bytes_removed)


def _manifest_age(records_dir: Path, version: int, now: float) -> float:
    for rel in lance_manifest_paths(version):
        with contextlib.suppress(FileNotFoundError):
            return now - os.stat(records_dir / rel).st_mtime
    return 0.0  # not found: count it as just written (keep)
