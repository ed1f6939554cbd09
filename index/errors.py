"""Typed errors of the map store.

Every error names what it is about (map, frame, field, file) so that the service can turn it into a
precise problem response without parsing messages. They all derive from `StoreError`; the ones that
mean "no such thing" also derive from `LookupError`, the ones that mean "bad input" from `ValueError`.

Failures inside Lance become `CorruptMapError` (`lance_errors`, at the end): Lance reports I/O and
decoding problems as OSError/ValueError/RuntimeError, and a Rust panic (which a malformed file can
trigger) as pyo3's `PanicException`, a `BaseException` that `except Exception` does not catch. Reads and
writes of records go through `lance_errors`, so every such failure is a typed error naming the map
instead of a panic escaping to the caller.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


class StoreError(Exception):
    """Base class of every error raised by `index`."""


class InvalidMapName(StoreError, ValueError):
    """A map name does not match the allowed pattern (see `index.names.MAP_NAME_PATTERN`)."""

    def __init__(self, name: object, reason: str) -> None:
        super().__init__(f"invalid map name {name!r}: {reason}")
        self.name = name
        self.reason = reason


class MapNotFound(StoreError, LookupError):
    """No map of that name exists in the store (or it was deleted while open)."""

    def __init__(self, name: str, detail: str = "") -> None:
        super().__init__(f"map {name!r} not found" + (f": {detail}" if detail else ""))
        self.name = name


class MapExists(StoreError):
    """`create_map` / `import_map` with a name that is already taken."""

    def __init__(self, name: str) -> None:
        super().__init__(f"map {name!r} already exists")
        self.name = name


class MapBusy(StoreError, TimeoutError):
    """The writer lock of a map (or the store lock) could not be taken within the timeout."""

    def __init__(self, name: str, timeout_s: float) -> None:
        super().__init__(f"map {name!r} is locked by another writer (waited {timeout_s:.1f} s)")
        self.name = name
        self.timeout_s = timeout_s


class MapClosed(StoreError):
    """An operation on a `Map` after `close()`."""

    def __init__(self, name: str) -> None:
        super().__init__(f"map {name!r} is closed")
        self.name = name


class FrameNotFound(StoreError, LookupError):
    """One or more frame ids are not in the map (at the version read)."""

    def __init__(self, map_name: str, frame_ids: list[str], version: int) -> None:
        shown = ", ".join(repr(f) for f in frame_ids[:5]) + (" ..." if len(frame_ids) > 5 else "")
        super().__init__(f"map {map_name!r} v{version}: no frame {shown}")
        self.map_name = map_name
        self.frame_ids = list(frame_ids)
        self.version = version


class VersionNotFound(StoreError, LookupError):
    """`at_version` / `rollback` to a version that was never acknowledged."""

    def __init__(self, map_name: str, version: int, known: list[int]) -> None:
        tail = f"; known versions {known[0]}..{known[-1]}" if known else ""
        super().__init__(f"map {map_name!r} has no acknowledged version {version}{tail}")
        self.map_name = map_name
        self.version = version


class VersionGone(StoreError):
    """A read of a version that history compaction (`Map.compact_history`, by another process) removed
    while the reader held it. Nothing was read wrong: read the map's current version again."""

    def __init__(self, map_name: str, version: int, head: int) -> None:
        super().__init__(
            f"map {map_name!r}: version {version} was removed from the history while it was read "
            f"(the map is at version {head}); read again"
        )
        self.map_name = map_name
        self.version = version
        self.head = head


class CorruptMapError(StoreError):
    """A file of the map fails its checksum, is missing, or cannot be decoded: the map refuses to serve.

    `path` is the offending file (relative to the map folder when known); `reason` says what failed.
    """

    def __init__(self, map_name: str, reason: str, path: str | None = None) -> None:
        where = f" ({path})" if path else ""
        super().__init__(f"map {map_name!r} is corrupt{where}: {reason}")
        self.map_name = map_name
        self.reason = reason
        self.path = path


class CorruptExportError(CorruptMapError):
    """An export file fails its checksum or cannot be decoded; nothing was imported."""


class ModelMismatch(StoreError, ValueError):
    """A record was encoded by another model than the one the map was built with."""

    def __init__(self, map_name: str, frame_id: str, expected: str, got: str) -> None:
        super().__init__(
            f"map {map_name!r}: frame {frame_id!r} has model fingerprint {got!r}, the map holds {expected!r}"
        )
        self.map_name = map_name
        self.frame_id = frame_id
        self.expected = expected
        self.got = got


class InvalidRecord(StoreError, ValueError):
    """A frame record has a bad shape, a non-finite value, a non-rigid pose, a bad id... (names the field)."""

    def __init__(self, frame_id: object, field: str, reason: str) -> None:
        super().__init__(f"frame {frame_id!r}: field {field!r}: {reason}")
        self.frame_id = frame_id
        self.field = field
        self.reason = reason


class KeypointsUnavailable(StoreError):
    """`fetch_keypoints` on a map created without keypoints (`MapConfig.keypoint_bytes` = 0).

    Not corruption and not bad input: the map simply holds none; re-ingesting it into a map created
    with keypoints makes keypoint verification possible.
    """

    def __init__(self, map_name: str) -> None:
        super().__init__(
            f"map {map_name!r} was created without keypoints; re-ingest it to verify poses with keypoints"
        )
        self.map_name = map_name


# Lance failures ---------------------------------------------------------------------------------------
def is_lance_panic(exc: BaseException) -> bool:
    """Whether `exc` is a Rust panic surfaced by pyo3."""
    return type(exc).__name__ == "PanicException"


@contextlib.contextmanager
def lance_errors(map_name: str, what: str, path: str | None = "records.lance") -> Iterator[None]:
    """Re-raise Lance failures in the body as `CorruptMapError(map_name, "Lance failed to <what>")`."""
    try:
        yield
    except StoreError:
        raise
    except (OSError, ValueError, RuntimeError) as exc:
        raise CorruptMapError(map_name, f"Lance failed to {what}: {exc}", path) from exc
    except BaseException as exc:
        if is_lance_panic(exc):
            raise CorruptMapError(map_name, f"Lance panicked trying to {what}: {exc}", path) from exc
        raise
