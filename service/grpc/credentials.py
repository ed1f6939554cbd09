"""API keys in gRPC metadata: ``authorization: Bearer KEY`` (the REST header, as a metadata entry)."""

from __future__ import annotations

from collections.abc import Iterable

from service.errors import Unauthenticated

AUTHORIZATION_KEY = "authorization"
_SCHEME = "bearer"


def api_key_from_metadata(metadata: Iterable[tuple[str, str | bytes]] | None) -> str | None:
    """The key of the ``authorization`` entry (``Bearer KEY``), or None when there is none.

    A malformed entry (another scheme, no key) raises Unauthenticated naming the field, rather than
    being treated as absent, so a client that sends a key wrongly is told so.
    """
    for name, value in metadata or ():
        if name.lower() != AUTHORIZATION_KEY:
            continue
        text = value.decode("utf-8", "replace") if isinstance(value, bytes) else value
        scheme, _, key = text.strip().partition(" ")
        if scheme.lower() != _SCHEME or not key.strip():
            raise Unauthenticated("authorization metadata must be 'Bearer KEY'", AUTHORIZATION_KEY)
        return key.strip()
    return None
