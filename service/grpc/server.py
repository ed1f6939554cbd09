"""`serve(recognizer, settings)`: the grpc.aio server of `placerec serve` (beside the REST app).

    grpc_server = await serve(recognizer, settings, executor=pool, metrics=recognizer.metrics)
    print(grpc_server.port)            # the bound port (settings.grpc_port = 0 picks a free one)
    ...
    await grpc_server.stop(grace_s=5)

It registers, on one port:
- ``placerec.v1.PlaceRecognition`` (service.grpc.servicer),
- the standard ``grpc.health.v1.Health`` service: SERVING for "" and for the service name once the
  recognizer answers `check_ready()`, NOT_SERVING from the start of a graceful stop,
- server reflection (``grpcurl -plaintext HOST:PORT list`` works without the .proto).

Message size limits are set on purpose, not left at gRPC's 4 MiB default: a frame sent as a raw coloured
cloud (640 x 480 points, float32 xyz + uint8 rgb = 4.6 MB) or a batch of frames exceeds 4 MiB. The
server accepts messages up to ``settings.max_body_bytes`` (the same limit as a REST body, 64 MiB by
default); a larger message is refused by gRPC with RESOURCE_EXHAUSTED before it is parsed. Clients
must raise their own send limit to match (``grpc.max_send_message_length``; `channel_options` below).

Admission control (service.admission): at most ``settings.work_queue_limit`` recognizer calls run or wait
for the worker threads (more answer RESOURCE_EXHAUSTED at once), at most ``grpc_max_concurrent_rpcs``
calls are open at once (grpc refuses more with RESOURCE_EXHAUSTED) and at most
``grpc_max_streams_per_connection`` streams per connection; health checks never reach the queue.

SO_REUSEPORT is switched off so that a second server on a busy port fails to start instead of
silently sharing the port.
"""

from __future__ import annotations

from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from proto.placerec.v1 import placerec_pb2 as pb
from proto.placerec.v1 import placerec_pb2_grpc as pb_grpc
from service.admission import WorkQueue
from service.auth import ApiKeys
from service.grpc.credentials import AuthenticationInterceptor
from service.grpc.servicer import PlaceRecognitionServicer
from service.metrics import ServiceMetrics
from service.settings import Settings

if TYPE_CHECKING:  # the recognizer module pulls in the model runtime; only its type is needed here
    from service.recognizer import Recognizer

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["PlaceRecognition"].full_name


def server_options(settings: Settings) -> list[tuple[str, int]]:
    """grpc.aio server options: message limits from the settings, no port sharing."""
    return [
        ("grpc.max_receive_message_length", settings.max_body_bytes),
        ("grpc.max_send_message_length", settings.max_body_bytes),
        ("grpc.so_reuseport", 0),
        ("grpc.max_concurrent_streams", settings.grpc_max_streams_per_connection),
    ]


def channel_options(max_message_bytes: int = 64 * 1024 * 1024) -> list[tuple[str, int]]:
    """Options a client channel needs to send and receive frames as large as the server accepts."""
    return [
        ("grpc.max_send_message_length", max_message_bytes),
        ("grpc.max_receive_message_length", max_message_bytes),
    ]


def _address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host and not host.startswith("[") else f"{host}:{port}"


@dataclass(frozen=True)
class GrpcServer:
    """A started gRPC server: the grpc.aio server, its bound port, its health servicer."""

    server: grpc.aio.Server
    port: int
    health: health.aio.HealthServicer
    own_executor: Executor | None = None

    async def stop(self, grace_s: float | None = 5.0) -> None:
        """Report NOT_SERVING, let calls in flight finish for ``grace_s`` seconds, then stop."""
        await self.health.enter_graceful_shutdown()
        await self.server.stop(grace_s)
        if self.own_executor is not None:
            self.own_executor.shutdown(wait=False, cancel_futures=True)

    async def wait_for_termination(self) -> None:
        """Wait until the server stops."""
        await self.server.wait_for_termination()


async def serve(
    recognizer: Recognizer,
    settings: Settings,
    *,
    executor: Executor | None = None,
    metrics: ServiceMetrics | None = None,
    api_keys: ApiKeys | None = None,
) -> GrpcServer:
    """Bind ``settings.host:settings.grpc_port``, start serving ``recognizer`` and return the server.

    Must be awaited in the running event loop the server will live on. ``executor`` runs the recognizer's
    synchronous calls (pass the pool the REST app uses, so both transports share
    ``settings.worker_threads`` threads; None creates one); ``metrics`` defaults to the recognizer's,
    ``api_keys`` to those of the settings. Raises RuntimeError when the port cannot be bound.
    """
    own = None
    if executor is None:
        own = executor = ThreadPoolExecutor(settings.worker_threads, thread_name_prefix="placerec-grpc")
    if api_keys is None:
        api_keys = ApiKeys.of_settings(settings)
    metrics = metrics or recognizer.metrics
    # The key is checked from the metadata before any message of the call is parsed.
    interceptor = AuthenticationInterceptor(api_keys, metrics, f"/{SERVICE_NAME}/")
    server = grpc.aio.server(
        options=server_options(settings),
        interceptors=[interceptor],
        maximum_concurrent_rpcs=settings.grpc_max_concurrent_rpcs,
    )
    queue = WorkQueue(
        executor,
        settings.work_queue_limit,
        retry_after_s=settings.retry_after_s,
        transport="gRPC",
        work_deadline_s=settings.work_deadline_s,
    )
    pb_grpc.add_PlaceRecognitionServicer_to_server(
        PlaceRecognitionServicer(recognizer, queue, metrics, api_keys, stream_window=settings.worker_threads),
        server,
    )
    health_servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    reflection.enable_server_reflection((SERVICE_NAME, health.SERVICE_NAME, reflection.SERVICE_NAME), server)
    port = server.add_insecure_port(_address(settings.host, settings.grpc_port))
    if port == 0:  # older grpcio reports a failed bind as port 0 instead of raising
        raise RuntimeError(f"cannot bind gRPC to {_address(settings.host, settings.grpc_port)}")
    await server.start()
    recognizer.check_ready()
    for name in ("", SERVICE_NAME):
        await health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return GrpcServer(server=server, port=port, health=health_servicer, own_executor=own)
