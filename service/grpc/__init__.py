"""The gRPC transport: `serve(recognizer, settings)` starts the grpc.aio server of placerec.v1.

See `service.grpc.server` (health, reflection, message limits), `service.grpc.servicer` (the RPCs,
deadlines, API keys, error codes) and proto/README.md (the protocol and its stubs).
"""

from service.grpc.server import GrpcServer, channel_options, serve

__all__ = ["GrpcServer", "channel_options", "serve"]
