"""Schemathesis against /openapi.json: the in-process app gives no generated request a 5xx, and
`schemathesis run --checks all` against a live `placerec serve` with a map in it finds no contract
failure (every constraint the server enforces is stated in the document, 405s carry `Allow`, ...).

Bounded for CI: a few examples per operation (positive and negative generation), no deadline.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import schemathesis
import server_process
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def api_schema(model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    from service.recognizer import Recognizer
    from service.rest import create_app
    from service.settings import Settings

    cfg = Settings(store=tmp_path_factory.mktemp("fuzz-store"), model_dir=model_dir, max_body_bytes=1 << 20)
    recognizer = Recognizer.open(cfg)
    recognizer.create_map("office")
    app = create_app(recognizer, cfg)
    try:
        yield schemathesis.openapi.from_asgi("/openapi.json", app)
    finally:
        recognizer.close()


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(
    max_examples=int(os.environ.get("PLACEREC_FUZZ_EXAMPLES", "8")),
    deadline=None,
    suppress_health_check=list(HealthCheck),
    database=None,
)
def test_no_generated_request_gets_a_server_error(case) -> None:
    response = case.call()
    case.validate_response(response, checks=[not_a_server_error])


# Operations whose bodies carry encoded images or raw point bytes: whether those decode to a usable
# frame (a real PNG, whole float32 points, a rigid pose) is content no schema can state, so a
# schema-valid body may still be refused with 422 there. Every other operation must accept what the
# document calls valid.
_CONFIG = """
[[operations]]
include-operation-id-regex = "^(ingest_frames|localize|ingest_points|localize_points)_"
checks.positive_data_acceptance.expected-statuses = ["2xx", "3xx", "401", "403", "404", "409", "422", "429", "5xx"]
"""


def test_schemathesis_all_checks_pass_against_a_live_server(model_dir: Path, tmp_path: Path) -> None:
    server = server_process.start(tmp_path / "store", model_dir, tmp_path / "server.log", args=["--no-grpc"])
    try:
        assert httpx.post(server.rest_url + "/v1/maps", json={"map_id": "office"}).status_code == 201
        config = tmp_path / "schemathesis.toml"
        config.write_text(_CONFIG)
        exe = shutil.which("schemathesis")
        command = [exe] if exe else [sys.executable, "-m", "schemathesis.cli"]
        result = subprocess.run(
            [
                *command,
                "--config-file",
                str(config),
                "run",
                server.rest_url + "/openapi.json",
                "--checks",
                "all",
                "--max-examples",
                os.environ.get("PLACEREC_SCHEMATHESIS_EXAMPLES", "2"),
                "--seed",
                "1",
                "--no-shrink",
                # One worker: with two threads, hypothesis's concurrent ast.parse tripped CPython 3.11's
                # "AST constructor recursion depth mismatch" (schemathesis 4.32.5; cf. python/cpython#106905).
                "--workers",
                "1",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
            env=server_process.quiet_env(),
        )
        assert result.returncode == 0, result.stdout[-6000:]
    finally:
        server_process.stop(server)
