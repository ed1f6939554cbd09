"""Export a map version to one portable file, and build a map from such a file.

Format (`.plmap`), little-endian:
    magic "PLRC-MAP-EXPORT1" (16 bytes) | u64 header length | header JSON
    | Arrow IPC stream of the records (the full schema, digests included)
    | SHA-256 of everything before (32 bytes)
The header holds the map config, the source map's name and version and the frame count; the records
are the map's own schema, so a map with keypoints exports its keypoint columns (and their digests) and
a map without them exports exactly what it did before keypoints existed. The trailing
digest covers every byte, so any flipped byte anywhere is detected; the import checks it in a first
pass before parsing anything, then checks every row's digests while writing the new map. Arrow IPC is a
standard format: the records stay readable without placerec.

An import creates a new map (new uuid, version 1, op "import") holding the exported version's frames
with their keys; version history is not exported (export a version with `Map.at_version(v)`).
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import lance
import pyarrow as pa
import pyarrow.compute as pc

from index.checksums import FileSum, hash_file
from index.config import MapConfig
from index.durability import atomic_file, fsync_dir, parallel_io
from index.errors import CorruptExportError, CorruptMapError
from index.index_cache import CACHE_DIR
from index.locks import WRITER_LOCK
from index.manifest import Manifest, VersionEntry, save_manifest
from index.schema import arrow_schema, bad_rows, digest_groups
from index.verify import RECORDS_DIR, lance_manifest_paths, list_files

if TYPE_CHECKING:
    from index.view import MapView

MAGIC = b"PLRC-MAP-EXPORT1"
FORMAT = 1
_DIGEST_LEN = 32
_BATCH_ROWS = 256


class _HashingWriter:
    """A write-only file that hashes what passes through it (for pyarrow's IPC writer)."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.hash = hashlib.sha256()
        self.closed = False

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        self.hash.update(view)
        return self._f.write(view)

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:  # pyarrow closes its sink; the real file is closed by `atomic_file`
        self.closed = True


def export_view(view: MapView, path: Path) -> Path:
    """Write `view`'s version to `path` atomically; every row's digests are checked on the way out."""
    header = json.dumps(
        {
            "format": FORMAT,
            "source_map": view.name,
            "source_version": view.version,
            "frame_count": view.frame_count,
            "exported_at": time.time(),
            "config": view.config.to_dict(),
        },
        sort_keys=True,
    ).encode()
    # Pad so the Arrow stream starts 64-byte aligned: an import memory-maps the file, and Arrow
    # (and Lance behind it) require aligned buffers.
    header += b" " * (-(len(MAGIC) + 8 + len(header)) % 64)
    schema = arrow_schema(view.config)
    with atomic_file(path) as f:
        out = _HashingWriter(f)
        out.write(MAGIC + struct.pack("<Q", len(header)) + header)
        rows = 0
        with pa.ipc.new_stream(pa.PythonFile(out, mode="w"), schema) as writer:
            for batch in view.dataset.to_batches(batch_size=_BATCH_ROWS):
                table = pa.Table.from_batches([batch]).cast(schema)
                for group in digest_groups(view.config):
                    if bad_rows(table, group, view.config):
                        raise CorruptMapError(
                            view.name, f"{group} digest mismatch while exporting", RECORDS_DIR
                        )
                writer.write_table(table)
                rows += table.num_rows
        if rows != view.frame_count:
            raise RuntimeError(f"exported {rows} rows, the version has {view.frame_count}")
        f.write(out.hash.digest())
    return path


def _verify_digest(path: Path, name: str) -> int:
    """Check the trailing digest; returns the body length."""
    size = path.stat().st_size
    if size < len(MAGIC) + 8 + _DIGEST_LEN:
        raise CorruptExportError(name, "file is too short to be an export", str(path))
    h = hashlib.sha256()
    body_len = size - _DIGEST_LEN
    with open(path, "rb") as f:
        left = body_len
        while left:
            chunk = f.read(min(left, 1 << 20))
            if not chunk:
                raise CorruptExportError(name, "file shrank while reading", str(path))
            h.update(chunk)
            left -= len(chunk)
        stored = f.read(_DIGEST_LEN)
    if h.digest() != stored:
        raise CorruptExportError(name, "checksum mismatch (the file is damaged or incomplete)", str(path))
    return body_len


def read_export_header(path: Path, name: str = "<import>") -> dict:
    """The header of a verified export file."""
    _verify_digest(path, name)
    with open(path, "rb") as f:
        return _read_header(f, name, path)[0]


def _read_header(f: BinaryIO, name: str, path: Path) -> tuple[dict, int]:
    if f.read(len(MAGIC)) != MAGIC:
        raise CorruptExportError(name, "not a placerec map export (bad magic)", str(path))
    (head_len,) = struct.unpack("<Q", f.read(8))
    try:
        header = json.loads(f.read(head_len))
    except ValueError as exc:
        raise CorruptExportError(name, f"bad header: {exc}", str(path)) from exc
    if header.get("format") != FORMAT:
        raise CorruptExportError(name, f"unsupported export format {header.get('format')!r}", str(path))
    return header, len(MAGIC) + 8 + head_len


def seal_map_folder(
    folder: Path, manifest_fields: dict, config: MapConfig, op: str, tag: str | None
) -> Manifest:
    """Checksum and fsync a freshly written records dataset in `folder` and write its first manifest.

    `manifest_fields` gives `name` and `next_key`; used by `create_map` and by imports.
    """
    records_dir = folder / RECORDS_DIR
    dataset = lance.dataset(str(records_dir))
    files = sorted(list_files(records_dir))
    sums: dict[str, FileSum] = dict(
        zip(files, parallel_io(lambda rel: hash_file(records_dir / rel, fsync=True), files), strict=True)
    )
    parallel_io(fsync_dir, sorted({records_dir / os.path.dirname(rel) for rel in files} | {records_dir}))
    lance_manifests = [p for p in files if p in lance_manifest_paths(int(dataset.version))]
    if len(lance_manifests) != 1:
        raise RuntimeError(f"no Lance manifest for version {dataset.version} of the new dataset")
    now = time.time()
    entry = VersionEntry(
        version=int(dataset.version),
        op=op,
        committed_at=now,
        frame_count=int(dataset.count_rows()),
        lance_manifest=lance_manifests[0],
        tag=tag,
    )
    manifest = Manifest(
        name=manifest_fields["name"],
        uuid=uuid.uuid4().hex,
        created_at=now,
        config=config,
        head=entry.version,
        next_key=int(manifest_fields["next_key"]),
        versions=(entry,),
        files=sums,
    )
    (folder / CACHE_DIR).mkdir(exist_ok=True)
    (folder / WRITER_LOCK).touch()
    save_manifest(folder, manifest)
    fsync_dir(folder)
    return manifest


def build_from_export(path: Path, folder: Path, name: str) -> Manifest:
    """Write map `name` into the empty staging `folder` from the export at `path`; returns its manifest."""

    body_len = _verify_digest(path, name)
    with open(path, "rb") as f:
        header, start = _read_header(f, name, path)
    try:
        config = MapConfig.from_dict(header["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CorruptExportError(name, f"bad config in header: {exc}", str(path)) from exc
    schema = arrow_schema(config)
    max_key = [-1]
    rows = [0]

    with pa.memory_map(str(path)) as source:
        stream = source.read_buffer(body_len).slice(start)
        if start % 64:  # not written by us; copy to an aligned buffer rather than hand Lance a bad one
            aligned = pa.allocate_buffer(stream.size)
            memoryview(aligned).cast("B")[:] = memoryview(stream).cast("B")
            stream = aligned
        try:
            reader = pa.ipc.open_stream(stream)
        except pa.ArrowInvalid as exc:
            raise CorruptExportError(name, f"bad record stream: {exc}", str(path)) from exc
        if not reader.schema.equals(schema):
            raise CorruptExportError(name, "record schema does not match the map config", str(path))

        def batches() -> Iterator[pa.RecordBatch]:
            for batch in reader:
                table = pa.Table.from_batches([batch])
                for group in digest_groups(config):
                    if bad_rows(table, group, config):
                        raise CorruptExportError(name, f"{group} digest mismatch in the records", str(path))
                fingerprints = set(table.column("model_fingerprint").to_pylist())
                if fingerprints - {config.model_fingerprint}:
                    raise CorruptExportError(name, "records of another model than the header says", str(path))
                if table.num_rows:
                    max_key[0] = max(max_key[0], int(pc.max(table.column("key")).as_py()))
                rows[0] += table.num_rows
                yield batch

        lance.write_dataset(
            pa.RecordBatchReader.from_batches(schema, batches()),
            str(folder / RECORDS_DIR),
            mode="create",
            enable_v2_manifest_paths=True,
        )
    if rows[0] != header.get("frame_count"):
        raise CorruptExportError(
            name, f"{rows[0]} records, the header says {header.get('frame_count')}", str(path)
        )
    tag = f"import of {header.get('source_map')} v{header.get('source_version')}"
    manifest = seal_map_folder(folder, {"name": name, "next_key": max_key[0] + 1}, config, "import", tag)
    # Duplicate ids would make the new map unservable; fail the import instead of publishing it.
    dataset = lance.dataset(str(folder / RECORDS_DIR))
    ids = dataset.to_table(columns=["key", "frame_id"])
    if len(set(ids.column("frame_id").to_pylist())) != ids.num_rows or (
        len(set(ids.column("key").to_pylist())) != ids.num_rows
    ):
        raise CorruptExportError(name, "duplicate frame ids or keys in the records", str(path))
    return manifest
