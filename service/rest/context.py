"""What every route needs, held on `app.state.ctx`: the recognizer (once loaded), keys, a thread limiter."""

from __future__ import annotations

import asyncio
import contextvars
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Annotated, Any, TypeVar

import anyio
from fastapi import Depends, Request

from service.auth import Access, ApiKeys
from service.errors import Unavailable
from service.metrics import ServiceMetrics
from service.recognizer import Recognizer
from service.settings import Settings

T = TypeVar("T")


@dataclass
class RestContext:
    """Shared state of one REST app."""

    settings: Settings
    keys: ApiKeys
    metrics: ServiceMetrics
    limiter: anyio.CapacityLimiter
    recognizer: Recognizer | None = None
    owns_recognizer: bool = False
    startup_error: str | None = field(default=None)
    executor: Executor | None = None

    def require_recognizer(self) -> Recognizer:
        """The recognizer, or Unavailable while it is still loading (or failed to load)."""
        if self.recognizer is None:
            raise Unavailable(self.startup_error or "the service is starting: the model and maps are loading")
        return self.recognizer

    async def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run a synchronous recognizer call on the worker threads: the `executor` shared with gRPC when
        there is one, else anyio's threads bounded by `worker_threads`. The request id travels along."""
        if self.executor is None:
            return await anyio.to_thread.run_sync(lambda: fn(*args, **kwargs), limiter=self.limiter)
        context = contextvars.copy_context()
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.executor, lambda: context.run(fn, *args, **kwargs))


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
