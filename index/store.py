"""`MapStore`: a folder of maps, and their lifecycle (create, list, describe, open, delete, import).

On-disk layout:
    <root>/
      .store.lock               fcntl lock serialising changes to the set of maps (create/delete/import)
      .staging/                 maps being built or deleted; a map appears or disappears by one rename
      <map>/                    one per map; the name is validated (no separators, no leading dot)
        placerec.manifest       our manifest: config, acknowledged versions, checksums (see manifest.py)
        records.lance/          the Lance dataset of frame records: the source of truth
        index/v<version>-<kind>.faiss   the FAISS index cache (derived, checksummed, rebuilt at need)
        index/centres.slab      the centres of every frame by key, for fetch_centres (derived, checked per
                                row against the records' digests; see centres_cache.py)
        writer.lock             fcntl lock: one writer per map
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import lance

from index.config import MapConfig, OpenOptions
from index.durability import fsync_dir
from index.errors import CorruptMapError, MapExists, MapNotFound
from index.export import build_from_export, seal_map_folder
from index.locks import WRITER_LOCK, LockGone, exclusive_lock
from index.manifest import MANIFEST_NAME, load_manifest
from index.map import Map
from index.names import MAP_NAME_PATTERN, validate_map_name
from index.schema import arrow_schema
from index.verify import RECORDS_DIR

STORE_LOCK = ".store.lock"
STAGING = ".staging"


@dataclass(frozen=True)
class MapInfo:
    """What `describe` says about a map (read from its manifest; the map is not opened)."""

    name: str
    version: int
    frame_count: int
    model_fingerprint: str
    size_bytes: int
    num_versions: int
    created_at: float
    config: MapConfig


def _tree_size(path: Path) -> int:
    """Bytes allocated on disk under `path` (the centres slab is sparse: its length overstates it)."""
    total = 0
    for root, _, names in os.walk(path):
        for name in names:
            with contextlib.suppress(FileNotFoundError):
                st = os.stat(os.path.join(root, name))
                total += min(st.st_size, st.st_blocks * 512) if st.st_blocks else st.st_size
    return total


class MapStore:
    """A folder of maps (see the module docstring for the layout).

    Any number of processes may open the same store; each map has one writer at a time (others wait on
    its lock) and any number of readers.
    """

    def __init__(self, root: Path | str, *, options: OpenOptions | None = None) -> None:
        """Use (creating if needed) the store at `root`; `options` are the defaults of `open_map`."""
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / STAGING).mkdir(exist_ok=True)
        self.options = options or OpenOptions()

    # lifecycle -----------------------------------------------------------------------------------
    def create_map(self, name: str, config: MapConfig) -> MapInfo:
        """Create an empty map (version 1). Raises `InvalidMapName`, `MapExists`."""
        validate_map_name(name)
        with self._store_lock():
            if (self.root / name).exists():
                raise MapExists(name)
            staging = self._staging_dir(f"create-{name}")
            try:
                lance.write_dataset(
                    arrow_schema(config).empty_table(),
                    str(staging / RECORDS_DIR),
                    mode="create",
                    enable_v2_manifest_paths=True,
                )
                seal_map_folder(staging, {"name": name, "next_key": 0}, config, "create", None)
                self._publish(staging, name)
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
        return self.describe(name)

    def list_maps(self) -> list[str]:
        """Names of the maps in the store, sorted."""
        names = []
        for entry in os.scandir(self.root):
            if entry.is_dir() and MAP_NAME_PATTERN.fullmatch(entry.name):
                if os.path.exists(os.path.join(entry.path, MANIFEST_NAME)):
                    names.append(entry.name)
        return sorted(names)

    def describe(self, name: str) -> MapInfo:
        """Frame count, version, model fingerprint, size on disk... of a map (reads its manifest only).

        Raises `MapNotFound`, or `CorruptMapError` when the manifest fails its checksum.
        """
        folder = self._map_dir(name)
        try:
            manifest = load_manifest(folder, name)
        except FileNotFoundError as exc:
            raise MapNotFound(name) from exc
        head = manifest.head_entry
        return MapInfo(
            name=name,
            version=head.version,
            frame_count=head.frame_count,
            model_fingerprint=manifest.config.model_fingerprint,
            size_bytes=_tree_size(folder),
            num_versions=len(manifest.versions),
            created_at=manifest.created_at,
            config=manifest.config,
        )

    def open_map(self, name: str, options: OpenOptions | None = None) -> Map:
        """Open a map for reading and writing (verifying it per `options.verify`).

        Raises `MapNotFound`, or `CorruptMapError` when a file it needs fails verification.
        """
        folder = self._map_dir(name)
        try:
            return Map(folder, name, options or self.options)
        except CorruptMapError:
            # A delete that lands mid-open leaves the open reading files that are gone: not corruption.
            if not (folder / MANIFEST_NAME).exists():
                raise MapNotFound(name, "deleted while it was being opened") from None
            raise

    def delete_map(self, name: str) -> None:
        """Delete a map and all its versions. Waits for a commit in progress; raises `MapNotFound`.

        Maps open elsewhere fail their next write with `MapNotFound`; their reads may fail too.
        """
        folder = self._map_dir(name)
        with self._store_lock():
            if not (folder / MANIFEST_NAME).exists():
                raise MapNotFound(name)
            trash = self._staging_dir(f"deleted-{name}", create=False)
            try:
                with exclusive_lock(
                    folder / WRITER_LOCK, timeout_s=self.options.lock_timeout_s, name=name, create=False
                ):
                    os.rename(folder, trash)
                    fsync_dir(self.root)
            except LockGone as exc:
                raise MapNotFound(name) from exc
        shutil.rmtree(trash, ignore_errors=True)

    def import_map(self, path: Path | str, name: str) -> MapInfo:
        """Create map `name` from an export file (checksum verified first; see `index.export`).

        Raises `CorruptExportError`, `MapExists`, `InvalidMapName`.
        """

        validate_map_name(name)
        if (self.root / name).exists():
            raise MapExists(name)
        staging = self._staging_dir(f"import-{name}")
        try:
            build_from_export(Path(path), staging, name)
            with self._store_lock():
                if (self.root / name).exists():
                    raise MapExists(name)
                self._publish(staging, name)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return self.describe(name)

    # internals -----------------------------------------------------------------------------------
    def _map_dir(self, name: str) -> Path:
        return self.root / validate_map_name(name)

    def _staging_dir(self, label: str, create: bool = True) -> Path:
        path = self.root / STAGING / f"{label}-{os.getpid()}-{secrets.token_hex(4)}"
        if create:
            path.mkdir()
        return path

    def _sweep_staging(self) -> None:
        """Remove what crashed creates, imports and deletes left in `.staging` (their process is gone)."""
        for entry in os.scandir(self.root / STAGING):
            try:
                pid = int(entry.name.rsplit("-", 2)[-2])
            except (ValueError, IndexError):
                continue
            if pid != os.getpid() and not _alive(pid):
                shutil.rmtree(entry.path, ignore_errors=True)

    def _publish(self, staging: Path, name: str) -> None:
        # rename(2) of a folder is atomic: the map exists completely or not at all.
        os.rename(staging, self.root / name)
        fsync_dir(self.root)
        fsync_dir(self.root / STAGING)

    @contextlib.contextmanager
    def _store_lock(self) -> Iterator[None]:
        with exclusive_lock(self.root / STORE_LOCK, timeout_s=self.options.lock_timeout_s, name="<store>"):
            self._sweep_staging()
            yield


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
