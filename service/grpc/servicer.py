"""The `placerec.v1.PlaceRecognition` servicer: gRPC requests -> `Recognizer` calls -> messages.

Every RPC follows the same steps: read the API key from metadata and authorize it for the map and access
it needs (service.auth), check the client's deadline, run the synchronous recognizer call in the shared
thread pool (the event loop never blocks on decoding or inference) with the deadline check passed in as
`check(stage)` (the recognizer runs it before each of its stages, so work stops between decode,
preprocess, embed, search, rerank, pose and store once the deadline passes), wait no longer than the
deadline, check it again (a result that would arrive late becomes DEADLINE_EXCEEDED), and map a
`ServiceError` to its status code by the class's `grpc_code`. Anything else is a server fault: logged
with the request id, answered INTERNAL without internals.

Streams:
- IngestFrames commits each message's frames as it arrives (one recognizer call per message; a map has
  one writer, so messages are processed in order) and replies with every frame's outcome at the end.
- LocalizeStream runs up to `window` queries at once and answers in request order; a reader task takes
  requests as they come, so a client that waits for each answer before sending the next works too. A bad
  query answers with `error` set and the stream goes on; authentication and deadline end the stream.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
import uuid
from collections.abc import AsyncIterator, Callable
from typing import TYPE_CHECKING, Any, TypeVar

import grpc

from proto.placerec.v1 import placerec_pb2 as pb
from proto.placerec.v1 import placerec_pb2_grpc as pb_grpc
from service.admission import WorkQueue
from service.auth import Access, ApiKeys
from service.deadline import Deadline, DeadlineExceeded
from service.errors import InvalidInput, ServiceError
from service.grpc import result_messages as out
from service.grpc.credentials import api_key_from_metadata
from service.grpc.frame_messages import frame_from_proto
from service.grpc.status import error_trailers, status_code_of
from service.metrics import ServiceMetrics

if TYPE_CHECKING:  # the recognizer module pulls in the model runtime; only its type is needed here
    from service.recognizer import Recognizer

log = logging.getLogger("placerec.grpc")

T = TypeVar("T")
REQUEST_ID_KEY = "x-request-id"
TRANSPORT = "grpc"
DEADLINE_SLACK_S = 0.1


@dataclasses.dataclass
class _Call:
    """Per-RPC bookkeeping: operation name, request id, API key, deadline, start time, outcome code."""

    operation: str
    request_id: str
    key: str | None
    deadline: Deadline
    started: float
    code: str = "OK"

    def cancelled_code(self) -> str:
        """What a cancellation means: grpc.aio cancels the handler itself when the deadline passes, and
        the client cancels the call at its own deadline, which is earlier than ours by the request's
        transit and queueing time (the grpc-timeout header counts from when the client sent it), so a
        cancellation within DEADLINE_SLACK_S of our deadline is the deadline too."""
        left = self.deadline.remaining()
        return "DEADLINE_EXCEEDED" if left is not None and left <= DEADLINE_SLACK_S else "CANCELLED"


class PlaceRecognitionServicer(pb_grpc.PlaceRecognitionServicer):
    """Serves one `Recognizer` (see the module docstring)."""

    def __init__(
        self,
        recognizer: Recognizer,
        queue: WorkQueue,
        metrics: ServiceMetrics,
        api_keys: ApiKeys,
        stream_window: int = 2,
    ) -> None:
        self._recognizer = recognizer
        self._queue = queue
        self._metrics = metrics
        self._keys = api_keys
        self._window = max(1, stream_window)

    # plumbing ------------------------------------------------------------------------------------
    def _begin(self, context: grpc.aio.ServicerContext, operation: str) -> _Call:
        metadata = tuple(context.invocation_metadata() or ())
        request_id = next((str(v) for k, v in metadata if k == REQUEST_ID_KEY), "") or uuid.uuid4().hex[:16]
        call = _Call(operation, request_id, None, Deadline.of(context), time.perf_counter())
        context.set_trailing_metadata(((REQUEST_ID_KEY, request_id),))
        return call

    @staticmethod
    def _authenticate(call: _Call, context: grpc.aio.ServicerContext) -> None:
        """Read the call's API key from metadata (a malformed entry raises Unauthenticated)."""
        call.key = api_key_from_metadata(context.invocation_metadata())

    def _authorize(self, call: _Call, map_id: str | None, access: Access) -> None:
        self._keys.authorize(call.key, map_id, access)

    async def _run(self, call: _Call, stage: str, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` through the gRPC work queue, within the call's deadline: refused with
        RESOURCE_EXHAUSTED when the queue is full; work not yet started when the client cancels or the
        deadline passes never runs (a running stage finishes on its own; the client is answered now)."""
        call.deadline.check(stage)
        return await self._queue.run(fn, *args, deadline=call.deadline, stage=stage)

    async def _run_staged(
        self, call: _Call, stage: str, fn: Callable[..., T], *args: Any, **kwargs: Any
    ) -> T:
        """`_run` for localize and ingest, which get ``check=`` (`WorkQueue.run_staged`: the client's
        deadline, or the server's when it set none)."""
        call.deadline.check(stage)
        return await self._queue.run_staged(stage, fn, *args, deadline=call.deadline, **kwargs)

    def _finish(self, call: _Call) -> None:
        seconds = time.perf_counter() - call.started
        self._metrics.observe_request(TRANSPORT, call.operation, call.code, seconds)
        log.info(
            "grpc %s request_id=%s code=%s %.1f ms",
            call.operation,
            call.request_id,
            call.code,
            seconds * 1000.0,
        )

    async def _fail(
        self, context: grpc.aio.ServicerContext, call: _Call | None, error: BaseException
    ) -> None:
        """Abort the RPC with the status ``error`` means (always raises)."""
        if isinstance(error, ServiceError):
            if call is not None:
                call.code = error.grpc_code
            trailers = ((REQUEST_ID_KEY, call.request_id),) if call is not None else ()
            await context.abort(status_code_of(error), error.message, trailers + error_trailers(error))
        request_id = call.request_id if call is not None else "-"
        if call is not None:
            call.code = "INTERNAL"
        log.error("grpc request_id=%s internal error", request_id, exc_info=error)
        await context.abort(grpc.StatusCode.INTERNAL, f"internal server error (request id {request_id})")

    async def _one_reply(
        self, context: grpc.aio.ServicerContext, operation: str, handler: Callable[[_Call], Any]
    ) -> Any:
        """An RPC with one reply (unary or client-streaming): ``await handler(call)`` with the common
        authentication, error handling, metrics and logging."""
        call: _Call | None = None
        try:
            call = self._begin(context, operation)
            self._authenticate(call, context)
            result = await handler(call)
            call.deadline.check("the reply")
            return result
        except asyncio.CancelledError:
            if call is not None:
                call.code = call.cancelled_code()
            raise
        except Exception as error:  # noqa: BLE001 - every failure must become a status, never a crash
            await self._fail(context, call, error)
        finally:
            if call is not None:
                self._finish(call)

    # maps ----------------------------------------------------------------------------------------
    async def CreateMap(self, request: pb.CreateMapRequest, context: grpc.aio.ServicerContext) -> pb.MapInfo:
        async def handle(call: _Call) -> pb.MapInfo:
            self._authorize(call, request.map_id, "write")
            return out.map_info(
                await self._run(call, "create_map", self._recognizer.create_map, request.map_id)
            )

        return await self._one_reply(context, "CreateMap", handle)

    async def ListMaps(
        self, request: pb.ListMapsRequest, context: grpc.aio.ServicerContext
    ) -> pb.ListMapsResponse:
        async def handle(call: _Call) -> pb.ListMapsResponse:
            may_read = self._keys.reader(call.key)
            maps = await self._run(call, "list_maps", self._recognizer.list_maps)
            return pb.ListMapsResponse(maps=[out.map_info(m) for m in maps if may_read(m.map_id)])

        return await self._one_reply(context, "ListMaps", handle)

    async def GetMap(self, request: pb.GetMapRequest, context: grpc.aio.ServicerContext) -> pb.MapInfo:
        async def handle(call: _Call) -> pb.MapInfo:
            self._authorize(call, request.map_id, "read")
            return out.map_info(
                await self._run(call, "describe_map", self._recognizer.describe_map, request.map_id)
            )

        return await self._one_reply(context, "GetMap", handle)

    async def DeleteMap(
        self, request: pb.DeleteMapRequest, context: grpc.aio.ServicerContext
    ) -> pb.DeleteMapResponse:
        async def handle(call: _Call) -> pb.DeleteMapResponse:
            self._authorize(call, request.map_id, "write")
            await self._run(call, "delete_map", self._recognizer.delete_map, request.map_id)
            return pb.DeleteMapResponse(map_id=request.map_id)

        return await self._one_reply(context, "DeleteMap", handle)

    # frames --------------------------------------------------------------------------------------
    async def IngestFrames(
        self, request_iterator: AsyncIterator[pb.IngestFramesRequest], context: grpc.aio.ServicerContext
    ) -> pb.IngestFramesResponse:
        async def handle(call: _Call) -> pb.IngestFramesResponse:
            map_id: str | None = None
            outcomes: list[pb.FrameOutcome] = []
            timing: dict[str, float] = {}
            version = None
            async for message in request_iterator:
                call.deadline.check("the next ingest message")
                if map_id is None:
                    if not message.map_id:
                        raise InvalidInput("the first IngestFrames message must name the map", "map_id")
                    map_id = message.map_id
                    self._authorize(call, map_id, "write")
                elif message.map_id and message.map_id != map_id:
                    raise InvalidInput(
                        f"all messages of one IngestFrames call name one map ({map_id!r}), got "
                        f"{message.map_id!r}",
                        "map_id",
                    )
                if not message.frames:
                    continue
                frames = [frame_from_proto(f) for f in message.frames]
                result = await self._run_staged(call, "ingest", self._recognizer.ingest, map_id, frames)
                base = len(outcomes)
                outcomes.extend(out.frame_outcome(o, base + k) for k, o in enumerate(result.outcomes))
                version = result.map_version
                for stage, ms in result.timing_ms.items():
                    timing[stage] = timing.get(stage, 0.0) + ms
            if map_id is None:
                raise InvalidInput("IngestFrames received no message naming a map", "map_id")
            if version is None:  # nothing was sent: report the map as it is (NOT_FOUND if unknown)
                version = (
                    await self._run(call, "describe_map", self._recognizer.describe_map, map_id)
                ).version
            stored = sum(o.stored for o in outcomes)
            return pb.IngestFramesResponse(
                map_id=map_id,
                outcomes=outcomes,
                stored_count=stored,
                rejected_count=len(outcomes) - stored,
                map_version=version,
                timing_ms=timing,
            )

        return await self._one_reply(context, "IngestFrames", handle)

    async def GetFrame(self, request: pb.GetFrameRequest, context: grpc.aio.ServicerContext) -> pb.FrameInfo:
        async def handle(call: _Call) -> pb.FrameInfo:
            self._authorize(call, request.map_id, "read")
            meta = await self._run(
                call, "get_frame", self._recognizer.get_frame, request.map_id, request.frame_id
            )
            return out.frame_info(request.map_id, meta)

        return await self._one_reply(context, "GetFrame", handle)

    async def DeleteFrame(
        self, request: pb.DeleteFrameRequest, context: grpc.aio.ServicerContext
    ) -> pb.DeleteFrameResponse:
        async def handle(call: _Call) -> pb.DeleteFrameResponse:
            self._authorize(call, request.map_id, "write")
            version = await self._run(
                call, "delete_frame", self._recognizer.delete_frame, request.map_id, request.frame_id
            )
            return pb.DeleteFrameResponse(
                map_id=request.map_id, frame_id=request.frame_id, map_version=version
            )

        return await self._one_reply(context, "DeleteFrame", handle)

    # queries -------------------------------------------------------------------------------------
    async def _localize(self, call: _Call, request: pb.LocalizeRequest) -> pb.LocalizeResponse:
        self._authorize(call, request.map_id, "read")
        # The query's pose is documented as ignored: drop it so a stray pose cannot fail validation.
        query = dataclasses.replace(frame_from_proto(request.frame), pose=None)
        result = await self._run_staged(
            call,
            "localize",
            self._recognizer.localize,
            request.map_id,
            query,
            top_n=request.top_n or None,
            top_k=request.top_k or None,
            rerank=request.rerank if request.HasField("rerank") else True,
            return_pose=request.return_pose if request.HasField("return_pose") else True,
        )
        return out.localize_response(result, request.request_id)

    async def Localize(
        self, request: pb.LocalizeRequest, context: grpc.aio.ServicerContext
    ) -> pb.LocalizeResponse:
        return await self._one_reply(context, "Localize", lambda call: self._localize(call, request))

    async def LocalizeStream(
        self, request_iterator: AsyncIterator[pb.LocalizeRequest], context: grpc.aio.ServicerContext
    ) -> AsyncIterator[pb.LocalizeStreamResponse]:
        call: _Call | None = None
        reader: asyncio.Task | None = None
        queue: asyncio.Queue = asyncio.Queue()
        try:
            call = self._begin(context, "LocalizeStream")
            self._authenticate(call, context)
            self._keys.scopes_of(call.key)  # a missing or unknown key ends the call at once
            slots = asyncio.Semaphore(self._window)
            reader = asyncio.create_task(self._read_queries(call, request_iterator, slots, queue))
            while True:
                item = await queue.get()
                if item is None:
                    break
                if isinstance(item, BaseException):
                    raise item
                request_id, task = item
                try:
                    response = await task
                finally:
                    slots.release()
                yield response
            call.deadline.check("the end of the stream")
        except (asyncio.CancelledError, GeneratorExit):
            # A call cancelled (or past its deadline) while this generator waits at its `yield` is closed
            # there: GeneratorExit, not CancelledError; the call was not answered OK either way.
            if call is not None:
                call.code = call.cancelled_code()
            raise
        except Exception as error:  # noqa: BLE001 - every failure must become a status
            await self._fail(context, call, error)
        finally:
            if reader is not None and not reader.done():
                reader.cancel()
            while not queue.empty():  # queries started but never answered: stop what has not begun
                item = queue.get_nowait()
                if isinstance(item, tuple):
                    item[1].cancel()
            if call is not None:
                self._finish(call)

    async def _read_queries(
        self,
        call: _Call,
        requests: AsyncIterator[pb.LocalizeRequest],
        slots: asyncio.Semaphore,
        queue: asyncio.Queue,
    ) -> None:
        """Start a localize task per request (at most `window` in flight), queueing them in order."""
        try:
            async for request in requests:
                await slots.acquire()
                call.deadline.check("the next query")
                task = asyncio.create_task(self._localize_item(call, request))
                await queue.put((request.request_id, task))
            await queue.put(None)
        except Exception as error:  # noqa: BLE001 - handed to the writer, which ends the call with it
            await queue.put(error)

    async def _localize_item(self, call: _Call, request: pb.LocalizeRequest) -> pb.LocalizeStreamResponse:
        """One query of a stream: a result, or an item error (deadline errors end the stream instead)."""
        try:
            result = await self._localize(call, request)
        except DeadlineExceeded:
            raise
        except ServiceError as error:
            return pb.LocalizeStreamResponse(
                request_id=request.request_id,
                error=pb.ItemError(code=error.grpc_code, message=error.message, field=error.field or ""),
            )
        return pb.LocalizeStreamResponse(request_id=request.request_id, result=result)
