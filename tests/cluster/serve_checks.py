"""`placerec serve --engine ray --replicas 2` on a real store (run by test_ray_engine.py in a loopback-only
namespace): ingest TUM fr1/rpy frames through it from two clients at once, localize held-out frames,
see both replicas answer, and compare every answer with a plain `placerec serve` on the same map.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import server_process
from namespace import require_namespace
from ray_server import start_ray_server, stop_ray_server
from wire_frames import frame_body, query_of

SEQUENCE = "tum/rgbd_dataset_freiburg1_rpy"
MAP_FRAMES = [0, 20, 40, 60, 80, 100]  # ingested two per request, from two clients at once
QUERY_FRAMES = [10, 50, 90]
REFRESH_S = 1.0  # the replicas' refresh interval: the visibility bound checked below is 2 of them + 1 s


@pytest.fixture(scope="module")
def model() -> Path:
    require_namespace()
    from service.settings import shipped_model_dir

    path = shipped_model_dir()
    if not (path / "encoder.onnx").is_file():
        pytest.skip("the shipped model (model/weights/cpu_fast) is not present")
    return path


@pytest.fixture(scope="module")
def sequence(shared_data: Path):
    from model.data.sources import open_source

    return open_source("tum", shared_data / SEQUENCE)


@pytest.fixture(scope="module")
def ray_server(tmp_path_factory, model) -> Iterator[tuple[server_process.Server, Path]]:
    """(the Ray server, its store folder)."""
    root = tmp_path_factory.mktemp("ray-serve")
    server = start_ray_server(
        root / "store",
        model,
        root / "ray.log",
        ["--replicas", "2", "--num-cpus", "2", "--replica-cpus", "1", "--workers", "2"],
        # The settings (flags and PLACEREC_*) are read once by the command and travel to the replicas.
        env={"PLACEREC_REFRESH_INTERVAL_S": str(REFRESH_S)},
    )
    try:
        yield server, root / "store"
    finally:
        code = stop_ray_server(server)  # 0: it removed its app and stopped Ray
        assert code == 0, (root / "ray.log").read_text()[-3000:]


def _localize(http: httpx.Client, body: dict) -> tuple[dict, str]:
    r = http.post("/v1/maps/desk/localize", json={**body, "top_n": 5, "top_k": 5})
    assert r.status_code == 200, r.text
    return r.json(), r.headers.get("x-placerec-replica", "")


def test_ingest_localize_two_replicas_equal_plain(ray_server, sequence, model, tmp_path) -> None:
    ray_server, store = ray_server
    with httpx.Client(base_url=ray_server.rest_url, timeout=120) as http:
        assert http.post("/v1/maps", json={"map_id": "desk"}).status_code == 201
        bodies = [frame_body(sequence[i]) for i in MAP_FRAMES]
        results: list[httpx.Response] = []

        def ingest(chunk: list[dict]) -> None:
            with httpx.Client(base_url=ray_server.rest_url, timeout=120) as client:
                results.append(client.post("/v1/maps/desk/frames", json={"frames": chunk}))

        # Three writes at once: whichever replicas take them, the store's writer lock orders them.
        workers = [threading.Thread(target=ingest, args=(bodies[i : i + 2],)) for i in range(0, 6, 2)]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        assert [r.status_code for r in results] == [200] * 3, [r.text for r in results]
        writers = {r.headers["x-placerec-replica"] for r in results}
        committed = time.monotonic()

        latest = max(r.json()["map_version"] for r in results)
        queries = [query_of(frame_body(sequence[i])) for i in QUERY_FRAMES]

        # Every replica answers queries from the last commit within the documented bound (the version a
        # localize answer was computed on; /v1/maps/desk reads the store's newest manifest, which a
        # replica can report before its refresher has swapped the serving view).
        seen: dict[str, int] = {}
        while time.monotonic() - committed < 2 * REFRESH_S + 3.0 + 30:
            answer, replica = _localize(http, queries[0])
            seen[replica] = answer["map_version"]
            if len(seen) == 2 and set(seen.values()) == {latest}:
                break
            time.sleep(0.05)
        visible_after = time.monotonic() - committed
        assert len(seen) == 2 and set(seen.values()) == {latest}, (seen, latest)
        assert visible_after < 2 * REFRESH_S + 3.0, (
            f"replicas answered from the new version after {visible_after:.1f} s"
        )
        assert {http.get("/v1/maps/desk").json()["frame_count"] for _ in range(4)} == {6}

        ray_answers, replicas = {}, set()
        deadline = time.monotonic() + 60
        while (len(replicas) < 2 or len(ray_answers) < len(queries)) and time.monotonic() < deadline:
            for j, q in enumerate(queries):
                answer, replica = _localize(http, q)
                replicas.add(replica)
                ray_answers.setdefault(j, []).append(answer)
        assert len(replicas) == 2, f"only replicas {replicas} answered (writers: {writers})"
        openapi_ray = http.get("/openapi.json").json()
        missing_ray = http.get("/v1/maps/nope")

    plain = server_process.start(store, model, tmp_path / "plain.log", args=["--no-grpc"])
    try:
        with httpx.Client(base_url=plain.rest_url, timeout=120) as http:
            plain_answers = [_localize(http, q)[0] for q in queries]
            openapi_plain = http.get("/openapi.json").json()
            missing_plain = http.get("/v1/maps/nope")
    finally:
        server_process.stop(plain)

    assert openapi_ray == openapi_plain
    assert missing_ray.status_code == missing_plain.status_code == 404
    assert (
        missing_ray.headers["content-type"]
        == missing_plain.headers["content-type"]
        == "application/problem+json"
    )
    assert {k: v for k, v in missing_ray.json().items() if k != "request_id"} == {
        k: v for k, v in missing_plain.json().items() if k != "request_id"
    }
    for j, expected in enumerate(plain_answers):
        assert expected["matches"], expected
        for got in ray_answers[j]:  # every answer, whichever replica gave it
            assert got["status"] == expected["status"]
            assert got["map_version"] == expected["map_version"]
            assert [m["frame_id"] for m in got["matches"]] == [m["frame_id"] for m in expected["matches"]]
            np.testing.assert_allclose(
                [m["score"] for m in got["matches"]], [m["score"] for m in expected["matches"]], atol=1e-5
            )
            if expected["pose"] is None:
                assert got["pose"] is None
            else:
                np.testing.assert_allclose(got["pose"], expected["pose"], atol=1e-6)
