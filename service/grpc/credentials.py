"""API keys in gRPC metadata: ``authorization: Bearer KEY`` (the REST header, as a metadata entry), and
the server interceptor that checks them before any request message is read or parsed.

`AuthenticationInterceptor` looks at the call's metadata alone: a missing, malformed or unknown key on
a ``placerec.v1.PlaceRecognition`` method is answered UNAUTHENTICATED by a handler that has no request
deserializer, so neither a unary message nor the first message of a stream is ever parsed. Health and
reflection stay open (probes and tooling carry no key). Per-map authorization needs the map id from the
message and stays in the servicer.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Iterable

import grpc

from service.auth import ApiKeys
from service.errors import ServiceError, Unauthenticated
from service.grpc.status import error_trailers, status_code_of
from service.metrics import ServiceMetrics

log = logging.getLogger("placerec.grpc")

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


class AuthenticationInterceptor(grpc.aio.ServerInterceptor):
    """Refuses calls to `service_prefix` methods without a known API key, before their messages are read."""

    def __init__(self, keys: ApiKeys, metrics: ServiceMetrics, service_prefix: str) -> None:
        self._keys = keys
        self._metrics = metrics
        self._prefix = service_prefix

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        handler = await continuation(handler_call_details)
        method = handler_call_details.method or ""
        if handler is None or not self._keys.enabled or not method.startswith(self._prefix):
            return handler
        try:
            self._keys.scopes_of(api_key_from_metadata(handler_call_details.invocation_metadata))
        except ServiceError as error:
            operation = method.rsplit("/", 1)[-1]
            self._metrics.observe_request("grpc", operation, error.grpc_code, 0.0)
            log.info("grpc %s code=%s (refused before reading the request)", operation, error.grpc_code)
            return _refusal(handler, error)
        return handler


def _refusal(handler: grpc.RpcMethodHandler, error: ServiceError) -> grpc.RpcMethodHandler:
    """A handler of `handler`'s kind that aborts with `error` without deserializing any message."""

    async def abort(_request: object, context: grpc.aio.ServicerContext) -> None:
        await context.abort(status_code_of(error), error.message, error_trailers(error))

    async def abort_stream(_request: object, context: grpc.aio.ServicerContext):  # an async generator
        await context.abort(status_code_of(error), error.message, error_trailers(error))
        yield  # pragma: no cover - abort raises

    serialize = handler.response_serializer
    if handler.request_streaming and handler.response_streaming:
        return grpc.stream_stream_rpc_method_handler(abort_stream, response_serializer=serialize)
    if handler.request_streaming:
        return grpc.stream_unary_rpc_method_handler(abort, response_serializer=serialize)
    if handler.response_streaming:
        return grpc.unary_stream_rpc_method_handler(abort_stream, response_serializer=serialize)
    return grpc.unary_unary_rpc_method_handler(abort, response_serializer=serialize)
