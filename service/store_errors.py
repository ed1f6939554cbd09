"""Map-store (`index`) errors -> service errors, in one table so both transports agree."""

from __future__ import annotations

import index
from index import (
    CorruptExportError,
    CorruptMapError,
    FrameNotFound,
    InvalidMapName,
    InvalidRecord,
    KeypointsUnavailable,
    MapClosed,
    MapExists,
    MapNotFound,
    ModelMismatch,
    StoreError,
    VersionNotFound,
)
from service.errors import (
    AlreadyExists,
    FailedPrecondition,
    InvalidInput,
    MapBusy,
    NotFound,
    ServiceError,
    Unavailable,
)


def service_error(exc: StoreError) -> ServiceError:
    """The service error a store error means for the client (the message keeps the store's detail)."""
    message = str(exc)
    if isinstance(exc, InvalidMapName):
        return InvalidInput(message, "map_id")
    if isinstance(exc, InvalidRecord):
        return InvalidInput(message, exc.field)
    if isinstance(exc, (MapNotFound, MapClosed)):  # closed: deleted while the request ran
        return NotFound(message, "map_id")
    if isinstance(exc, FrameNotFound):
        return NotFound(message, "frame_id")
    if isinstance(exc, VersionNotFound):
        return NotFound(message, "version")
    if isinstance(exc, MapExists):
        return AlreadyExists(message, "map_id")
    if isinstance(exc, KeypointsUnavailable):
        return FailedPrecondition(message, "map_id")
    if isinstance(exc, ModelMismatch):
        return FailedPrecondition(message, "model_fingerprint")
    if isinstance(exc, CorruptExportError):
        return InvalidInput(message, "path")
    if isinstance(exc, CorruptMapError):
        # Never served: the operator must restore or re-import the map.
        return Unavailable(message, "map_id")
    if isinstance(exc, index.MapBusy):
        return MapBusy(message, "map_id")
    return Unavailable(message)
