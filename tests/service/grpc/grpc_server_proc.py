"""Test launcher: the gRPC server alone over a real Recognizer, as its own process.

    python tests/service/grpc/grpc_server_proc.py        (settings from PLACEREC_* variables)

Prints ``GRPC_PORT <port>`` once serving and runs until SIGTERM/SIGINT (then stops gracefully). The
tests use it to exercise `service.grpc.serve` directly; `placerec serve` (REST + gRPC) is started by
the end-to-end tests.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import sys


async def main() -> None:
    from service.grpc import serve
    from service.recognizer import Recognizer
    from service.settings import Settings

    settings = Settings()
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(name)s %(levelname)s %(message)s")
    recognizer = Recognizer.open(settings)
    server = await serve(recognizer, settings)
    print(f"GRPC_PORT {server.port}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    await server.stop(2.0)
    recognizer.close()


if __name__ == "__main__":
    asyncio.run(main())
