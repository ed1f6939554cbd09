"""Which files a Lance version consists of, and checking them against our manifest's checksums.

Chain of trust: our manifest verifies itself; it records the checksum of each acknowledged version's
Lance manifest, so that file is hashed *before* Lance parses it; the fragments it lists then name the
data and deletion files, which must be recorded too and are hashed according to the verify mode.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import lance

from index.checksums import FileSum, verify_files
from index.config import VerifyMode
from index.errors import CorruptMapError, lance_errors
from index.manifest import MANIFEST_NAME, Manifest, VersionEntry

log = logging.getLogger(__name__)

RECORDS_DIR = "records.lance"
# Lance rewrites this hint in place on every commit (it is only a shortcut to the newest version and
# is never needed when opening a given version), so it is the one file that cannot be checksummed.
_MUTABLE = {"_versions/latest_version_hint.json"}


@dataclass(frozen=True)
class VerifyStats:
    """What one verification hashed."""

    files: int
    bytes: int
    seconds: float


class VerifiedFiles:
    """Files already hashed by this process (they are immutable, so once is enough), thread-safe."""

    def __init__(self) -> None:
        self._done: set[str] = set()
        self._lock = threading.Lock()

    def pending(self, paths: list[str]) -> list[str]:
        """The subset of `paths` not verified yet."""
        with self._lock:
            return [p for p in paths if p not in self._done]

    def add(self, paths: list[str]) -> None:
        """Mark `paths` verified (or written and hashed by us)."""
        with self._lock:
            self._done.update(paths)


def lance_manifest_paths(version: int) -> set[str]:
    """Where Lance keeps the manifest of `version` (V2 naming, u64::MAX - version, or the old one)."""
    return {f"_versions/{2**64 - 1 - version}.manifest", f"_versions/{version}.manifest"}


def list_files(records_dir: Path) -> set[str]:
    """Every file under the Lance dataset folder, as paths relative to it (the mutable hint excluded)."""
    out = set()
    for root, _, names in os.walk(records_dir):
        rel_root = os.path.relpath(root, records_dir)
        for name in names:
            rel = name if rel_root == "." else f"{rel_root}/{name}"
            if rel not in _MUTABLE:
                out.add(rel)
    return out


def fragment_files(dataset: lance.LanceDataset, map_name: str) -> tuple[list[str], list[str]]:
    """(data files, deletion files) of the dataset's checked-out version, relative to its folder."""
    data, deletions = [], []
    for fragment in dataset.get_fragments():
        meta = fragment.metadata
        for data_file in meta.files:
            if getattr(data_file, "base_id", None) is not None:
                raise CorruptMapError(map_name, "a fragment lives outside the map folder", data_file.path)
            data.append(f"data/{data_file.path}")
        if meta.deletion_file is not None:
            deletions.append(meta.deletion_file.path(fragment.fragment_id))
    return data, deletions


def _check(map_name: str, records_dir: Path, manifest: Manifest, paths: list[str], threads: int) -> int:
    expected: dict[str, FileSum] = {}
    for rel in paths:
        want = manifest.files.get(rel)
        if want is None:
            raise CorruptMapError(
                map_name, "file is not recorded in the map's manifest", f"{RECORDS_DIR}/{rel}"
            )
        expected[rel] = want
    problems = verify_files(records_dir, expected, threads)
    if problems:
        rel, why = problems[0]
        more = f" (and {len(problems) - 1} more files)" if len(problems) > 1 else ""
        raise CorruptMapError(map_name, why + more, f"{RECORDS_DIR}/{rel}")
    return sum(expected[p].size for p in paths)


def open_version(
    map_name: str,
    map_dir: Path,
    manifest: Manifest,
    entry: VersionEntry,
    mode: VerifyMode,
    verified: VerifiedFiles,
    threads: int,
) -> tuple[lance.LanceDataset, VerifyStats]:
    """Verify the files of `entry` per `mode` and open the Lance dataset at that version.

    "full" hashes the Lance manifest, data files and deletion files; "lazy" and "background" the Lance
    manifest and the (small) deletion files only. Files this process already verified are skipped.
    """
    start = time.perf_counter()
    records_dir = map_dir / RECORDS_DIR
    n_bytes = 0
    todo = verified.pending([entry.lance_manifest])
    n_files = len(todo)
    n_bytes += _check(map_name, records_dir, manifest, todo, threads)
    verified.add(todo)
    with lance_errors(map_name, f"open version {entry.version}"):
        dataset = lance.dataset(str(records_dir), version=entry.version)
        data, deletions = fragment_files(dataset, map_name)
    todo = verified.pending(deletions + (data if mode == "full" else []))
    # Every referenced file must be recorded, even those this mode does not hash.
    for rel in data + deletions:
        if rel not in manifest.files:
            raise CorruptMapError(
                map_name, "file is not recorded in the map's manifest", f"{RECORDS_DIR}/{rel}"
            )
    n_bytes += _check(map_name, records_dir, manifest, todo, threads)
    verified.add(todo)
    n_files += len(todo)
    return dataset, VerifyStats(n_files, n_bytes, time.perf_counter() - start)


def verify_all(map_name: str, map_dir: Path, manifest: Manifest, threads: int) -> VerifyStats:
    """Hash every recorded file (all versions, transaction files included) and check that every
    acknowledged version references only recorded files. Raises `CorruptMapError` on the first problem."""
    start = time.perf_counter()
    records_dir = map_dir / RECORDS_DIR
    n_bytes = _check(map_name, records_dir, manifest, sorted(manifest.files), threads)
    for entry in manifest.versions:
        with lance_errors(map_name, f"open version {entry.version}"):
            dataset = lance.dataset(str(records_dir), version=entry.version)
            data, deletions = fragment_files(dataset, map_name)
        for rel in [entry.lance_manifest, *data, *deletions]:
            if rel not in manifest.files:
                raise CorruptMapError(map_name, f"version {entry.version} references an unrecorded file", rel)
    return VerifyStats(len(manifest.files), n_bytes, time.perf_counter() - start)


class BackgroundVerifier:
    """Hashes the data files of versions after they are served (verify mode "background").

    The map opens as in lazy mode (every row read is checked against its digests, so nothing wrong is
    served meanwhile) and this thread then hashes every data file of the version against the manifest,
    at one thread's pace; if one fails, the map refuses every read from then on (`check` raises the
    `CorruptMapError`), exactly as a full verification at open would have refused it.
    """

    def __init__(self, map_name: str, map_dir: Path, verified: VerifiedFiles) -> None:
        self._name = map_name
        self._records_dir = map_dir / RECORDS_DIR
        self._verified = verified
        self._queue: queue.Queue[tuple[Manifest, VersionEntry] | None] = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self._pending = 0
        self._lock = threading.Lock()
        self.error: CorruptMapError | None = None
        self.bytes_verified = 0
        self._thread = threading.Thread(target=self._run, name=f"verify-{map_name}", daemon=True)
        self._thread.start()

    def submit(self, manifest: Manifest, entry: VersionEntry) -> None:
        """Queue the data files of `entry` (those not verified yet) for hashing."""
        with self._lock:
            self._pending += 1
            self._idle.clear()
        self._queue.put((manifest, entry))

    def check(self) -> None:
        """Raise the `CorruptMapError` a background check found, if any."""
        if self.error is not None:
            raise self.error

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until everything submitted is verified: True, or False on timeout; raises
        `CorruptMapError` if a file failed."""
        done = self._idle.wait(timeout_s)
        self.check()
        return done

    def stop(self) -> None:
        """End the thread after the file it is hashing (pending versions are dropped)."""
        self._queue.put(None)

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            manifest, entry = item
            try:
                if self.error is None:
                    self._verify(manifest, entry)
            except Exception as exc:  # the dataset vanished or Lance failed: refuse, never guess...
                if self._dropped(manifest, entry):  # ...unless compaction removed that version meanwhile
                    continue
                if not isinstance(exc, CorruptMapError):
                    log.error("map %r: background verification failed: %r", self._name, exc)
                    exc = CorruptMapError(self._name, f"background verification failed: {exc!r}")
                log.error("map %r refuses to serve: %s", self._name, exc)
                self.error = exc
            finally:
                with self._lock:
                    self._pending -= 1
                    if self._pending == 0:
                        self._idle.set()

    def _dropped(self, manifest: Manifest, entry: VersionEntry) -> bool:
        """Whether history compaction dropped `entry` from this map since `manifest` was read."""
        try:
            now = Manifest.from_bytes(self._name, (self._records_dir.parent / MANIFEST_NAME).read_bytes())
        except (OSError, CorruptMapError):
            return False
        return now.uuid == manifest.uuid and now.entry(entry.version) is None and now.head > entry.version

    def _verify(self, manifest: Manifest, entry: VersionEntry) -> None:
        with lance_errors(self._name, f"open version {entry.version}"):
            dataset = lance.dataset(str(self._records_dir), version=entry.version)
            data, _ = fragment_files(dataset, self._name)
        todo = self._verified.pending(data)
        self.bytes_verified += _check(self._name, self._records_dir, manifest, todo, 1)
        self._verified.add(todo)
