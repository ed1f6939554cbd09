"""Turning failures inside Lance into `CorruptMapError`.

Lance reports I/O and decoding problems as OSError/ValueError/RuntimeError, and a Rust panic (which a
malformed file can trigger) as pyo3's `PanicException`, a `BaseException` that `except Exception`
does not catch. Reads and writes of records go through `lance_errors` so every such failure becomes a
typed error naming the map, instead of a panic escaping to the caller.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from index.errors import CorruptMapError, StoreError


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
