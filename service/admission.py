"""Admission control: a bounded queue of recognizer work in front of the shared worker pool, one per transport.

Every recognizer call of a transport goes through its `WorkQueue`: at most `limit` calls are running on a
worker thread or waiting for one; the next is refused at once with `Overloaded` (REST 503 with
``Retry-After``, gRPC RESOURCE_EXHAUSTED) instead of joining a queue without bound, where every client is
answered late and memory grows with the backlog. Routes that never reach the pool (``/healthz``, gRPC
health) never wait behind the work.

A call that stops waiting (its deadline passed, its client went away, its task was cancelled) cancels its
work when no worker has started it yet, so it never runs; work already running stops at its next stage
check. A slot is freed only when a worker is done with its work, so the limit bounds what the threads
really have to do, not just what callers still wait for.
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
import threading
from collections.abc import Awaitable, Callable
from concurrent.futures import Executor
from typing import Any, TypeVar

from service.deadline import Deadline, DeadlineExceeded
from service.errors import ServiceError

T = TypeVar("T")


class Overloaded(ServiceError):
    """The transport's work queue is full; `retry_after_s` is the hint the answer carries."""

    http_status = 503
    grpc_code = "RESOURCE_EXHAUSTED"
    title = "Overloaded"

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message, None)
        self.retry_after_s = retry_after_s


class ClientGone(ServiceError):
    """The client closed the connection before its work finished: nobody reads this answer."""

    http_status = 499
    grpc_code = "CANCELLED"
    title = "Client closed request"


class WorkQueue:
    """At most `limit` calls of one transport running or queued on `executor` (see the module docstring);
    `work_deadline_s` is the server's deadline of a staged call (`run_staged`) whose client set none."""

    def __init__(
        self,
        executor: Executor,
        limit: int,
        *,
        retry_after_s: int,
        transport: str,
        work_deadline_s: float | None = None,
    ) -> None:
        self._executor = executor
        self._work_deadline_s = work_deadline_s
        self._limit = limit
        self._retry_after_s = retry_after_s
        self._transport = transport
        self._lock = threading.Lock()  # slots are freed on worker threads
        self._pending = 0

    def full(self) -> bool:
        """True while a new call would be refused (a cheap early check before a body is read)."""
        return self._pending >= self._limit

    def overloaded(self) -> Overloaded:
        """The error a refused call answers."""
        return Overloaded(
            f"the server has {self._limit} {self._transport} requests in progress or queued, its limit; "
            f"retry in {self._retry_after_s} s",
            self._retry_after_s,
        )

    def _admit(self) -> None:
        with self._lock:
            if self._pending >= self._limit:
                raise self.overloaded()
            self._pending += 1

    def _release(self, _future: object = None) -> None:
        with self._lock:
            self._pending -= 1

    async def run(
        self,
        fn: Callable[..., T],
        *args: Any,
        deadline: Deadline | None = None,
        stage: str = "the request",
        gone: Callable[[], Awaitable[object]] | None = None,
        **kwargs: Any,
    ) -> T:
        """``fn(*args, **kwargs)`` on a worker thread (with the caller's context variables), or raise
        `Overloaded` at once, `DeadlineExceeded` when `deadline` passes first, `ClientGone` when the
        awaitable `gone()` returns first (the client left)."""
        self._admit()
        context = contextvars.copy_context()
        try:
            future = self._executor.submit(context.run, functools.partial(fn, *args, **kwargs))
        except BaseException:
            self._release()
            raise
        future.add_done_callback(self._release)
        result = asyncio.wrap_future(future)
        watcher = asyncio.ensure_future(gone()) if gone is not None else None
        left = None if deadline is None else deadline.remaining()
        try:
            waits = {result} if watcher is None else {result, watcher}
            timeout = None if left is None else max(0.0, left)
            await asyncio.wait(waits, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        finally:
            if watcher is not None:
                watcher.cancel()
            if not result.done():
                result.cancel()  # cancels the work too when no worker has started it
        if result.done() and not result.cancelled():
            return result.result()
        if watcher is not None and watcher.done() and not watcher.cancelled():
            raise ClientGone(f"the client went away before {stage} finished")
        raise DeadlineExceeded(f"{stage} did not finish before the deadline", None)

    async def run_staged(
        self,
        stage: str,
        fn: Callable[..., T],
        *args: Any,
        deadline: Deadline | None = None,
        gone: Callable[[], Awaitable[object]] | None = None,
        **kwargs: Any,
    ) -> T:
        """`run` for work that checks its deadline between its stages (localize, ingest): ``fn(*args,
        check=..., **kwargs)`` within `deadline` (the client's), or within `work_deadline_s` from now
        when there is none (REST always; a gRPC call without one, per recognizer call, since a stream
        may last longer than any one of its messages); `check` is that deadline's `check`."""
        if deadline is None or deadline.at is None:
            deadline = Deadline.after(self._work_deadline_s)
        return await self.run(
            fn, *args, deadline=deadline, stage=stage, gone=gone, check=deadline.check, **kwargs
        )
