"""Per-request context: the request id (bound, echoed), an access log line, and request metrics."""

from __future__ import annotations

import logging
import time

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.metrics import ServiceMetrics
from service.rest.problems import problem_response
from service.rest.request_id import (
    HEADER,
    bind_request_id,
    choose_request_id,
    log_safe,
    reset_request_id,
)

log = logging.getLogger("placerec.access")


class AccessMiddleware:
    """ASGI middleware: X-Request-ID in and out, one log line per request, request counts/latency."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        sent = None
        for name, value in scope.get("headers", ()):
            if name == HEADER.encode():
                sent = value.decode("latin-1")
        request_id = choose_request_id(sent)
        token = bind_request_id(request_id)
        start = time.perf_counter()
        status = 500
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal status, started
            if message["type"] == "http.response.start":
                started = True
                status = int(message["status"])
                headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != HEADER.encode()]
                headers.append((HEADER.encode(), request_id.encode()))
                message = {**message, "headers": headers}
            await send(message)

        try:
            try:
                await self.app(scope, receive, send_with_id)
            except Exception:
                # A defect: answer it here, inside the request's context, so the 500 problem carries
                # the request id (header and body) that the log line below names.
                log.exception(
                    "unexpected error on %s %s", scope.get("method", "-"), log_safe(scope.get("path", "-"))
                )
                if started:
                    raise
                response = problem_response(
                    500,
                    "internal error; the request id is in the server log",
                    slug="internal",
                    instance=scope["path"],
                )
                await response(scope, receive, send_with_id)
        finally:
            seconds = time.perf_counter() - start
            route = scope.get("route")
            operation = getattr(route, "name", None) or "unmatched"
            self.metrics.observe_request("rest", operation, str(status), seconds)
            log.info(
                "%s %s %d %.1fms",
                scope.get("method", "-"),
                log_safe(scope.get("path", "-")),
                status,
                seconds * 1000.0,
            )
            reset_request_id(token)
