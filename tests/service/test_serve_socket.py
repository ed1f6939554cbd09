"""The REST socket `placerec serve` binds: accepted connections get TCP_NODELAY, so keep-alive
responses are not held ~40 ms by Nagle's algorithm waiting for the client's delayed ACK."""

from __future__ import annotations

import asyncio
import socket

from service.cli.serve_cmd import bind_socket


def test_accepted_connections_have_nodelay() -> None:
    async def accepted_nodelay() -> int:
        sock = bind_socket("127.0.0.1", 0)
        seen: asyncio.Future = asyncio.get_running_loop().create_future()

        class Probe(asyncio.Protocol):
            def connection_made(self, transport: asyncio.BaseTransport) -> None:
                conn = transport.get_extra_info("socket")
                seen.set_result(conn.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
                transport.close()

        server = await asyncio.get_running_loop().create_server(Probe, sock=sock)
        client = socket.create_connection(sock.getsockname()[:2])
        try:
            return await asyncio.wait_for(seen, timeout=10)
        finally:
            client.close()
            server.close()
            await server.wait_closed()

    assert asyncio.run(accepted_nodelay()) != 0
