"""Service errors -> gRPC status codes, by the `grpc_code` each error class declares (a lookup, no if-chain).

The status details are the error's message (which names the field); the field itself also travels in the
trailing metadata entry ``placerec-field`` so clients can point at it without parsing text.
"""

from __future__ import annotations

import grpc

from service.errors import ServiceError

FIELD_METADATA_KEY = "placerec-field"


def status_code_of(error: ServiceError) -> grpc.StatusCode:
    """The grpc.StatusCode member named by ``error.grpc_code`` (INTERNAL for a name grpc does not know)."""
    return getattr(grpc.StatusCode, error.grpc_code, grpc.StatusCode.INTERNAL)


def error_trailers(error: ServiceError) -> tuple[tuple[str, str], ...]:
    """Trailing metadata describing the error: the offending field, when it has one."""
    return ((FIELD_METADATA_KEY, error.field),) if error.field else ()
