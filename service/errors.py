"""Typed errors of the service core, shared by both transports.

Every error carries the request field it is about (`field`, None when it is about no field) and a
message naming it. Each class states its HTTP status and the name of its `grpc.StatusCode` member as
data, so REST and gRPC map errors with a table lookup rather than an if-chain, and agree.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from index import StoreError


class ServiceError(Exception):
    """Base class of every error the recognizer raises on purpose (never a server fault)."""

    http_status: int = 500
    grpc_code: str = "INTERNAL"
    # A short, stable, human-readable summary of the problem type (RFC 9457 `title`).
    title: str = "Internal error"

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    @property
    def type_slug(self) -> str:
        """The problem type's last path segment, e.g. ``invalid-input``."""
        name = type(self).__name__
        return "".join("-" + c.lower() if c.isupper() else c for c in name).lstrip("-")


class InvalidInput(ServiceError):
    """A field of the request is malformed: undecodable image, bad shape, NaN, non-rigid pose..."""

    http_status = 422
    grpc_code = "INVALID_ARGUMENT"
    title = "Invalid input"


class NotFound(ServiceError):
    """The map or frame the request names does not exist."""

    http_status = 404
    grpc_code = "NOT_FOUND"
    title = "Not found"


class AlreadyExists(ServiceError):
    """A map of that name exists already."""

    http_status = 409
    grpc_code = "ALREADY_EXISTS"
    title = "Already exists"


class TooLarge(ServiceError):
    """The request (body, image, point count, batch) exceeds a configured limit."""

    http_status = 413
    grpc_code = "RESOURCE_EXHAUSTED"
    title = "Request too large"


class Unauthenticated(ServiceError):
    """No API key, or an unknown one, where keys are required."""

    http_status = 401
    grpc_code = "UNAUTHENTICATED"
    title = "Unauthenticated"


class PermissionDenied(ServiceError):
    """The API key is valid but lacks the scope the operation needs on that map."""

    http_status = 403
    grpc_code = "PERMISSION_DENIED"
    title = "Permission denied"


class FailedPrecondition(ServiceError):
    """The request is well formed but the state forbids it (e.g. a map encoded by another model)."""

    http_status = 409
    grpc_code = "FAILED_PRECONDITION"
    title = "Failed precondition"


class Unavailable(ServiceError):
    """The service cannot answer now (still starting, map busy); the client may retry later."""

    http_status = 503
    grpc_code = "UNAVAILABLE"
    title = "Service unavailable"


class MapBusy(ServiceError):
    """Another writer held the map's write lock longer than the server waits; retry later."""

    http_status = 409
    grpc_code = "ABORTED"
    title = "Map busy"


def service_error(exc: StoreError) -> ServiceError:
    """The service error a map-store (`index`) error means for the client, in one table so both transports
    agree (the message keeps the store's detail)."""
    # Imported here: every module imports this one, and only the recognizer needs the store.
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
        VersionNotFound,
    )
    from index import MapBusy as StoreMapBusy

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
    if isinstance(exc, StoreMapBusy):
        return MapBusy(message, "map_id")
    return Unavailable(message)
