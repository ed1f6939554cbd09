"""Request body size limit, enforced before the body is read.

A declared ``Content-Length`` above the limit is refused with 413 at once (nothing is read); a body
sent without one (chunked) is counted as it streams in and refused as soon as it passes the limit, so
no request can make the server buffer more than `max_bytes`.
"""

from __future__ import annotations

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.rest.problems import problem_response


class BodyTooLarge(HTTPException):
    """Raised from `receive` once a streamed body passes the limit (FastAPI passes HTTPExceptions on)."""

    slug = "too-large"
    field = "body"

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body exceeds the limit of {limit} bytes")


class BodyLimitMiddleware:
    """ASGI middleware enforcing `max_bytes` on every HTTP request body."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = None
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
        if declared is not None and (declared < 0 or declared > self.max_bytes):
            status, detail = (
                (400, "Content-Length is not a valid number")
                if declared < 0
                else (413, f"request body of {declared} bytes exceeds the limit of {self.max_bytes} bytes")
            )
            response = problem_response(
                status,
                detail,
                slug="too-large" if status == 413 else None,
                field="body",
                instance=scope["path"],
            )
            await response(scope, receive, send)
            return
        received = 0
        limit = self.max_bytes

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        await self.app(scope, limited, send)
