"""A real `placerec serve` with API keys, probed the way an attacker or a careless client would.

- the key is checked before any body is read or parsed (a 300 000-item list without a key is a short
  401, a key that may only read gets 403 for a garbage ingest body);
- a validation problem lists at most 20 errors and counts the rest;
- /readyz and /metrics name maps only to keys that may read them (aggregates for everyone);
- 405 answers carry `Allow` with every method of the path; `{"top_n": 3}` works;
- a percent-encoded newline in a path cannot forge a line of the server log.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import server_process
from wire_frames import query_of, synthetic_frame

ADMIN, READER, OFFICE_READER = "admin-k3y", "reader-k3y", "office-k3y"


@pytest.fixture(scope="module")
def keyed(model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[server_process.Server]:
    """A server with keys (admin, read:*, read:office) and maps "office" (4 frames) and "secret"."""
    root = tmp_path_factory.mktemp("keyed")
    keys = root / "keys.txt"
    keys.write_text(f"# keys of the test\n{ADMIN} admin\n{READER} read:*\n{OFFICE_READER} read:office\n")
    env = {"PLACEREC_API_KEY_FILE": str(keys), "PLACEREC_LOG_LEVEL": "info"}
    server = server_process.start(root / "store", model_dir, root / "server.log", env=env, args=["--no-grpc"])
    try:
        with httpx.Client(base_url=server.rest_url, headers=_auth(ADMIN), timeout=120) as http:
            for name in ("office", "secret"):
                assert http.post("/v1/maps", json={"map_id": name}).status_code == 201
            frames = [synthetic_frame(i, f"f{i}") for i in range(4)]
            assert http.post("/v1/maps/office/frames", json={"frames": frames}).json()["stored"] == 4
        yield server
    finally:
        server_process.stop(server)


def _auth(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.mark.slow
def test_no_key_is_refused_before_the_body_is_parsed(keyed) -> None:
    flood = json.dumps({"frames": [0] * 300_000})
    for path in ("/v1/maps/office/frames", "/v1/maps/office/localize"):
        reply = httpx.post(
            keyed.rest_url + path, content=flood, headers={"Content-Type": "application/json"}, timeout=60
        )
        assert reply.status_code == 401, reply.text[:300]
        assert len(reply.content) < 1000 and "errors" not in reply.json()
        assert reply.headers["www-authenticate"] == "Bearer"
    garbage = httpx.post(keyed.rest_url + "/v1/maps/office/frames", content=b"\xff{not json", timeout=30)
    assert garbage.status_code == 401


def test_a_read_key_may_not_send_an_ingest_body(keyed) -> None:
    reply = httpx.post(
        keyed.rest_url + "/v1/maps/office/frames", content=b"\xff{not json", headers=_auth(READER), timeout=30
    )
    assert reply.status_code == 403 and reply.json()["field"] == "authorization"
    points = httpx.put(
        keyed.rest_url + "/v1/maps/office/frames/x/points", content=b"123", headers=_auth(READER), timeout=30
    )
    assert points.status_code == 403


def test_validation_problems_list_at_most_20_errors(keyed) -> None:
    reply = httpx.post(
        keyed.rest_url + "/v1/maps/office/frames",
        json={"frames": [{"pose": "x"}] * 40},
        headers=_auth(ADMIN),
        timeout=60,
    )
    assert reply.status_code == 422
    problem = reply.json()
    assert len(problem["errors"]) == 20 and problem["errors_omitted"] >= 60
    assert "more" in problem["detail"]
    too_many = httpx.post(
        keyed.rest_url + "/v1/maps/office/frames",
        json={"frames": [0] * 300_000},
        headers=_auth(ADMIN),
        timeout=60,
    )
    assert too_many.status_code == 422 and len(too_many.json()["errors"]) <= 20


def test_readyz_and_metrics_name_maps_only_to_their_readers(keyed) -> None:
    anonymous = httpx.get(keyed.rest_url + "/readyz", timeout=30).json()
    assert anonymous["maps"] == [] and anonymous["map_count"] == 2
    office = httpx.get(keyed.rest_url + "/readyz", headers=_auth(OFFICE_READER), timeout=30).json()
    assert office["maps"] == ["office"]
    everyone = httpx.get(keyed.rest_url + "/readyz", headers=_auth(READER), timeout=30).json()
    assert everyone["maps"] == ["office", "secret"]

    text = httpx.get(keyed.rest_url + "/metrics", timeout=30).text
    assert "placerec_map_frames{" not in text and "secret" not in text and '"office"' not in text
    assert "placerec_open_maps 2.0" in text and "placerec_open_map_frames 4.0" in text
    scoped = httpx.get(keyed.rest_url + "/metrics", headers=_auth(OFFICE_READER), timeout=30).text
    assert 'placerec_map_frames{map="office"} 4.0' in scoped and 'map="secret"' not in scoped
    full = httpx.get(keyed.rest_url + "/metrics", headers=_auth(ADMIN), timeout=30).text
    assert 'placerec_map_frames{map="secret"} 0.0' in full


def test_405_answers_carry_every_allowed_method(keyed) -> None:
    cases = {"/healthz": "GET, HEAD", "/v1/maps": "GET, POST", "/v1/maps/office": "DELETE, GET"}
    for path, allowed in cases.items():
        reply = httpx.request("OPTIONS", keyed.rest_url + path, headers=_auth(ADMIN), timeout=30)
        assert reply.status_code == 405 and reply.headers["allow"] == allowed, (path, reply.headers)


def test_top_n_alone_below_the_default_top_k(keyed) -> None:
    body = {**query_of(synthetic_frame(1)), "top_n": 3, "return_pose": False}
    reply = httpx.post(
        keyed.rest_url + "/v1/maps/office/localize", json=body, headers=_auth(ADMIN), timeout=60
    )
    assert reply.status_code == 200, reply.text
    assert len(reply.json()["matches"]) == 3


def test_a_percent_encoded_newline_cannot_forge_a_log_line(keyed) -> None:
    forged = "/v1/maps/x%0a2026-01-01%2000:00:00,000%20INFO%20placerec.access%20FORGED"
    httpx.get(keyed.rest_url + forged, timeout=30)
    httpx.get(keyed.rest_url + "/healthz", timeout=30)  # a later line, so the one above is flushed
    lines = keyed.log.read_text().splitlines()
    assert not any(line.startswith("2026-01-01") for line in lines)
    assert any("/v1/maps/x\\n2026-01-01" in line for line in lines)


def test_the_openapi_document_states_the_enforced_limits(keyed) -> None:
    doc = httpx.get(keyed.rest_url + "/openapi.json", timeout=30).json()
    schemas = doc["components"]["schemas"]
    top_n = schemas["LocalizeRequest"]["properties"]["top_n"]["anyOf"][0]
    assert top_n["maximum"] == 200  # Settings.max_top_n, not the schema's hard cap
    assert schemas["IngestRequest"]["properties"]["frames"]["maxItems"] == 64
    assert schemas["CreateMapRequest"]["properties"]["map_id"]["pattern"] == "^[a-z0-9][a-z0-9_.-]{0,63}$"
    for path, operations in doc["paths"].items():
        for operation in operations.values():
            for parameter in operation.get("parameters", []):
                if parameter["name"] == "map_id":
                    assert parameter["schema"]["pattern"] == "^[a-z0-9][a-z0-9_.-]{0,63}$", path
    too_many = {**query_of(synthetic_frame(1)), "top_n": 201}
    reply = httpx.post(
        keyed.rest_url + "/v1/maps/office/localize", json=too_many, headers=_auth(ADMIN), timeout=60
    )
    assert reply.status_code == 422 and reply.json()["field"] == "top_n"
