"""Fixtures of the gRPC tests: a real `placerec serve` process on 127.0.0.1 over the session's test-variant
model folder (the `model_dir` fixture of tests/service/conftest.py).

One server serves the whole session (starting one costs seconds on a loaded machine); it has API keys
(grpc_harness.ADMIN, READER, WRITER), small limits so the limit errors are cheap to provoke, and a map
encoded by another model (FOREIGN_MAP) written into its store before it starts. Puts this folder on
sys.path for the helper module.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from grpc_harness import (  # noqa: E402
    ADMIN,
    MAX_BODY_BYTES,
    MAX_FRAMES_PER_REQUEST,
    READER,
    WRITER,
    ServerProcess,
    start_server,
    stop_server,
    write_foreign_map,
)


@pytest.fixture(scope="session")
def grpc_server(tmp_path_factory: pytest.TempPathFactory, model_dir: Path) -> Iterator[ServerProcess]:
    """The shared server (see the module docstring)."""
    root = tmp_path_factory.mktemp("grpc-server")
    store = root / "store"
    write_foreign_map(store)
    env = {
        "PLACEREC_API_KEYS": f'["{ADMIN} admin", "{READER} read:*", "{WRITER} write:w-*"]',
        "PLACEREC_MAX_BODY_BYTES": str(MAX_BODY_BYTES),
        "PLACEREC_MAX_FRAMES_PER_REQUEST": str(MAX_FRAMES_PER_REQUEST),
        "PLACEREC_LOG_LEVEL": "info",
    }
    server = start_server(store, model_dir, root / "server.log", env)
    try:
        yield server
    finally:
        stop_server(server)


@pytest.fixture()
def admin(grpc_server: ServerProcess):
    """A client with the admin key."""
    from service.grpc.client import connect

    with connect(grpc_server.grpc_url, ADMIN) as client:
        yield client
