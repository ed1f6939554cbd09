"""What every route needs, held on `app.state.ctx`: the recognizer (once loaded), keys, the work queue."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request

from service.admission import WorkQueue
from service.auth import Access, ApiKeys
from service.errors import Unavailable
from service.metrics import ServiceMetrics
from service.recognizer import Recognizer
from service.rest.admission import client_gone
from service.settings import Settings

T = TypeVar("T")


@dataclass
class RestContext:
    """Shared state of one REST app."""

    settings: Settings
    keys: ApiKeys
    metrics: ServiceMetrics
    queue: WorkQueue
    recognizer: Recognizer | None = None
    owns_recognizer: bool = False
    startup_error: str | None = field(default=None)

    def require_recognizer(self) -> Recognizer:
        """The recognizer, or Unavailable while it is still loading (or failed to load)."""
        if self.recognizer is None:
            raise Unavailable(self.startup_error or "the service is starting: the model and maps are loading")
        return self.recognizer

    async def call(self, fn: Callable[..., T], *args: Any) -> T:
        """Run a synchronous recognizer call on the worker threads through the REST work queue: refused
        with Overloaded (503) when the queue is full, cancelled before it starts when the client has
        gone. The request id travels along."""
        return await self.queue.run(fn, *args, gone=client_gone)

    async def call_staged(self, stage: str, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """`call` for localize and ingest: ``fn(*args, check=..., **kwargs)`` within the server's
        `work_deadline_s`, answered DeadlineExceeded (504) once it passes (the recognizer runs `check`
        before each stage, so it stops at the next one); see `WorkQueue.run_staged`."""
        return await self.queue.run_staged(stage, fn, *args, gone=client_gone, **kwargs)


def get_ctx(request: Request) -> RestContext:
    """FastAPI dependency: the app's context."""
    return request.app.state.ctx


def bearer_key(request: Request) -> str | None:
    """The API key of ``Authorization: Bearer KEY`` (None when absent or not a bearer credential)."""
    header = request.headers.get("authorization")
    if not header:
        return None
    scheme, _, credential = header.partition(" ")
    if scheme.lower() != "bearer" or not credential.strip():
        return None
    return credential.strip()


def authorize(request: Request, map_id: str | None, access: Access) -> None:
    """Raise Unauthenticated / PermissionDenied unless the request's key may `access` `map_id`."""
    get_ctx(request).keys.authorize(bearer_key(request), map_id, access)


Ctx = Annotated[RestContext, Depends(get_ctx)]
