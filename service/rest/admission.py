"""REST admission: refuse work early while the queue is full, and notice a client that went away.

`AdmissionMiddleware` answers a ``POST``/``PUT``/``DELETE`` under ``/v1/`` with 503 + ``Retry-After``
while the REST work queue (service.admission) is full, before its body is read or parsed: under overload
the server spends nothing on work it will refuse. `RestContext.call` makes the authoritative decision;
this check only moves the refusal earlier. The middleware also keeps the connection's ``receive`` in a
context variable, so that `client_gone` can wait for the ``http.disconnect`` that uvicorn delivers once
the body has been read and the client closes the connection.
"""

from __future__ import annotations

import asyncio
import contextvars
from collections.abc import Callable

from starlette.types import ASGIApp, Receive, Scope, Send

from service.admission import WorkQueue
from service.rest.problems import service_problem

_receive: contextvars.ContextVar[Receive | None] = contextvars.ContextVar("placerec_receive", default=None)
_WORK_METHODS = frozenset({"POST", "PUT", "DELETE"})


class AdmissionMiddleware:
    """See the module docstring; `queue_of()` is the app's REST work queue."""

    def __init__(self, app: ASGIApp, queue_of: Callable[[], WorkQueue]) -> None:
        self.app = app
        self.queue_of = queue_of

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        queue = self.queue_of()
        if scope["method"] in _WORK_METHODS and scope["path"].startswith("/v1/") and queue.full():
            await service_problem(queue.overloaded(), scope["path"])(scope, receive, send)
            return
        token = _receive.set(receive)
        try:
            await self.app(scope, receive, send)
        finally:
            _receive.reset(token)


async def client_gone() -> None:
    """Return once the current request's client has disconnected (never, outside a request)."""
    receive = _receive.get()
    if receive is None:
        await asyncio.Event().wait()
        return
    try:
        while (await receive())["type"] != "http.disconnect":
            pass
    except Exception:  # noqa: BLE001 - a receive that fails tells nothing: keep waiting for the work
        await asyncio.Event().wait()
