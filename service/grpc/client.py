"""A synchronous gRPC client connection for the CLIs, benchmarks and tests: channel, stub and metadata.

with connect("127.0.0.1:50051", api_key="k1") as client:
    client.stub.ListMaps(pb.ListMapsRequest(), metadata=client.metadata, timeout=5)
"""

from __future__ import annotations

from dataclasses import dataclass

import grpc

from proto.placerec.v1 import placerec_pb2_grpc as pb_grpc
from service.grpc.credentials import AUTHORIZATION_KEY
from service.grpc.server import channel_options


@dataclass(frozen=True)
class Client:
    """An open channel to a placerec gRPC server, its stub, and the metadata every call should carry."""

    channel: grpc.Channel
    stub: pb_grpc.PlaceRecognitionStub
    metadata: tuple[tuple[str, str], ...]

    def close(self) -> None:
        """Close the channel (calls in flight are cancelled)."""
        self.channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def connect(url: str, api_key: str | None = None, max_message_bytes: int = 64 * 1024 * 1024) -> Client:
    """An insecure channel to ``url`` (``HOST:PORT``), with ``authorization: Bearer KEY`` when a key is given.

    The channel's message limits are raised to ``max_message_bytes`` (the server's default), as frames
    sent as clouds exceed gRPC's 4 MiB default.
    """
    channel = grpc.insecure_channel(url, options=channel_options(max_message_bytes))
    metadata = ((AUTHORIZATION_KEY, f"Bearer {api_key}"),) if api_key else ()
    return Client(channel, pb_grpc.PlaceRecognitionStub(channel), metadata)
