"""Schemathesis against /openapi.json of the in-process app: no generated request gets a 5xx.

Bounded for CI: a few examples per operation (positive and negative generation), no deadline.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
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
