"""Our manifest: the map's acknowledged state, the root of its chain of checksums.

Lance commits a version by writing `_versions/N.manifest`; that alone does not make it ours. A version
is *acknowledged* once this manifest names it, and only acknowledged versions are ever served: a
Lance version newer than `head` is what a writer left when it died between Lance's commit and ours,
and it is ignored by readers and rolled back by the next writer.

The manifest holds the map config, the acknowledged versions (with the path of each one's Lance
manifest), the next FAISS key, and the size + SHA-256 of every file those versions consist of.
Since Lance files are immutable, verifying a version is: this file's own checksum -> the version's
Lance manifest -> the data and deletion files it references.

Format: one header line `placerec-manifest 1 sha256 <hex>\n`, then canonical JSON; the digest
covers the JSON bytes exactly, so any flipped byte (header, digest or body) fails the check. It is
replaced atomically (temp file, fsync, rename, fsync folder) by the single writer of the map.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from index.checksums import ALGORITHM, FileSum, hash_bytes
from index.config import MapConfig
from index.durability import atomic_write
from index.errors import CorruptMapError

MANIFEST_NAME = "placerec.manifest"
FORMAT = 1
_MAGIC = b"placerec-manifest"


@dataclass(frozen=True)
class VersionEntry:
    """One acknowledged version: a committed batch (add, delete), or create / import / rollback."""

    version: int
    op: str
    committed_at: float
    frame_count: int
    lance_manifest: str
    tag: str | None = None
    # For a rollback: the version whose content it restored.
    source_version: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "version": self.version,
            "op": self.op,
            "committed_at": self.committed_at,
            "frame_count": self.frame_count,
            "lance_manifest": self.lance_manifest,
            "tag": self.tag,
            "source_version": self.source_version,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VersionEntry:
        """Inverse of `to_dict`."""
        return cls(
            version=int(data["version"]),
            op=str(data["op"]),
            committed_at=float(data["committed_at"]),
            frame_count=int(data["frame_count"]),
            lance_manifest=str(data["lance_manifest"]),
            tag=data.get("tag"),
            source_version=data.get("source_version"),
        )


@dataclass(frozen=True)
class Manifest:
    """The acknowledged state of one map (immutable; `with_commit` returns the next one)."""

    name: str
    uuid: str
    created_at: float
    config: MapConfig
    head: int
    next_key: int
    versions: tuple[VersionEntry, ...]
    # relative path inside the Lance dataset folder -> checksum; every file of every acknowledged version.
    files: dict[str, FileSum] = field(default_factory=dict)

    @functools.cached_property
    def _by_version(self) -> dict[int, VersionEntry]:
        return {v.version: v for v in self.versions}

    def entry(self, version: int) -> VersionEntry | None:
        """The acknowledged version `version`, or None."""
        return self._by_version.get(version)

    @property
    def head_entry(self) -> VersionEntry:
        """The current acknowledged version."""
        return self._by_version[self.head]

    def with_commit(self, entry: VersionEntry, new_files: dict[str, FileSum], next_key: int) -> Manifest:
        """The manifest after acknowledging `entry` (which becomes head)."""
        files = dict(self.files)
        files.update(new_files)
        return replace(
            self,
            head=entry.version,
            next_key=max(next_key, self.next_key),
            versions=(*self.versions, entry),
            files=files,
        )

    def to_bytes(self) -> bytes:
        """Serialized form (header line with the digest, then canonical JSON)."""
        body = {
            "format": FORMAT,
            "name": self.name,
            "uuid": self.uuid,
            "created_at": self.created_at,
            "config": self.config.to_dict(),
            "head": self.head,
            "next_key": self.next_key,
            "versions": [v.to_dict() for v in self.versions],
            "files": {k: v.to_list() for k, v in sorted(self.files.items())},
        }
        data = json.dumps(body, sort_keys=True, separators=(",", ":")).encode("utf-8")
        return b"%s %d %s %s\n" % (_MAGIC, FORMAT, ALGORITHM.encode(), hash_bytes(data).encode()) + data

    @classmethod
    def from_bytes(cls, map_name: str, raw: bytes) -> Manifest:
        """Parse and verify; raises `CorruptMapError` naming the manifest on any mismatch."""

        def corrupt(reason: str) -> CorruptMapError:
            return CorruptMapError(map_name, reason, MANIFEST_NAME)

        header, sep, data = raw.partition(b"\n")
        if not sep:
            raise corrupt("no header line")
        parts = header.split(b" ")
        if len(parts) != 4 or parts[0] != _MAGIC or parts[2] != ALGORITHM.encode():
            raise corrupt("bad header line")
        if parts[1] != str(FORMAT).encode():
            raise corrupt(f"unsupported manifest format {parts[1]!r}")
        if hash_bytes(data).encode() != parts[3]:
            raise corrupt(f"{ALGORITHM} mismatch")
        try:
            body = json.loads(data)
            manifest = cls(
                name=str(body["name"]),
                uuid=str(body["uuid"]),
                created_at=float(body["created_at"]),
                config=MapConfig.from_dict(body["config"]),
                head=int(body["head"]),
                next_key=int(body["next_key"]),
                versions=tuple(VersionEntry.from_dict(v) for v in body["versions"]),
                files={k: FileSum.from_list(v) for k, v in body["files"].items()},
            )
        except (ValueError, KeyError, TypeError) as exc:
            # The digest matched, so this is a writer bug or a foreign file, not bit rot; still refuse.
            raise corrupt(f"undecodable body: {exc}") from exc
        if manifest.entry(manifest.head) is None:
            raise corrupt(f"head version {manifest.head} is not among the versions")
        return manifest


def load_manifest(map_dir: Path, map_name: str) -> Manifest:
    """Read and verify `map_dir/placerec.manifest` (FileNotFoundError when absent)."""
    raw = (map_dir / MANIFEST_NAME).read_bytes()
    manifest = Manifest.from_bytes(map_name, raw)
    if manifest.name != map_name:
        # An imported or renamed folder keeps its manifest; the folder name is the map's name.
        manifest = replace(manifest, name=map_name)
    return manifest


def save_manifest(map_dir: Path, manifest: Manifest) -> None:
    """Durably replace the manifest: after this returns, the head version is acknowledged."""
    atomic_write(map_dir / MANIFEST_NAME, manifest.to_bytes())
