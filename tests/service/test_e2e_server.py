"""End to end with real `placerec serve` processes on 127.0.0.1 (free ports, parsed from its output):
ingest a real sequence (ICL-NUIM living room) through REST, localize held-out frames, restart and find
the map again, and run ingesting and localizing clients at once.

The server runs the seeded random-init `test` variant (a fixed, deterministic model), so these tests check the
serving pipeline, not the quality of whichever weights are shipped (the model card reports that). The top
match must be among the frames that overlap the query most, judged by the frames' own depth and poses
(dataset ground truth): untrained point convolutions still describe geometry, and this model achieves it.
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
from wire_frames import frame_body, query_of, synthetic_frame

pytestmark = [pytest.mark.slow, pytest.mark.data]

SEQUENCE = "icl_nuim/livingroom1_clean_micro"
MAP_FRAMES = list(range(0, 211, 14))  # 16 frames spread over the whole sequence
QUERY_FRAMES = [7, 49, 105, 161]  # held out, between map frames


@pytest.fixture(scope="module")
def sequence(shared_data: Path):
    from model.data.sources import open_source

    return open_source("redwood", shared_data / SEQUENCE)


@pytest.fixture(scope="module")
def served_model(model_dir: Path) -> tuple[Path, bool]:
    """(model folder, trained?) the servers of this module run: the seeded test variant, whose behaviour
    on this sequence is fixed (the shipped model changes with every training run)."""
    return model_dir, False


@pytest.fixture(scope="module")
def server_env(tmp_path_factory: pytest.TempPathFactory, served_model: tuple[Path, bool]):
    root = tmp_path_factory.mktemp("e2e")
    return root / "store", served_model[0], root


@pytest.fixture(scope="module")
def server(server_env, sequence) -> Iterator[server_process.Server]:
    """A server whose store holds map "room" (MAP_FRAMES of the sequence, ingested over REST)."""
    store, model, root = server_env
    srv = server_process.start(store, model, root / "server.log")
    try:
        with httpx.Client(base_url=srv.rest_url, timeout=120) as http:
            assert http.post("/v1/maps", json={"map_id": "room"}).status_code == 201
            for start in range(0, len(MAP_FRAMES), 5):
                frames = [frame_body(sequence[i]) for i in MAP_FRAMES[start : start + 5]]
                out = http.post("/v1/maps/room/frames", json={"frames": frames})
                assert out.status_code == 200, out.text
                assert out.json()["rejected"] == 0
        yield srv
    finally:
        server_process.stop(srv)


def _localize(url: str, body: dict, **options) -> dict:
    response = httpx.post(f"{url}/v1/maps/room/localize", json={**body, **options}, timeout=120)
    assert response.status_code == 200, response.text
    return response.json()


def test_held_out_frames_are_answered_from_the_map(server, sequence) -> None:
    map_ids = {sequence.frame_ids[i] for i in MAP_FRAMES}
    info = httpx.get(f"{server.rest_url}/v1/maps/room").json()
    assert info["frame_count"] == len(MAP_FRAMES)
    for index in QUERY_FRAMES:
        body = query_of(frame_body(sequence[index]))
        out = _localize(server.rest_url, body, top_n=10, top_k=5)
        assert out["status"] in ("LOCALIZED", "NOT_LOCALIZED")
        assert len(out["matches"]) == 5 and {m["frame_id"] for m in out["matches"]} <= map_ids
        assert [m["score"] for m in out["matches"]] == sorted(
            (m["score"] for m in out["matches"]), reverse=True
        )
        assert out["map_version"] == info["version"]
        assert out["timing_ms"]["total"] > 0
    # A map frame sent back as a query finds itself first by global descriptor (same preprocessing).
    traced = httpx.get(f"{server.rest_url}/v1/maps/room", headers={"X-Request-ID": "e2e-trace-7"}, timeout=30)
    assert traced.headers["x-request-id"] == "e2e-trace-7"
    time.sleep(0.5)  # the access log line is written after the response
    assert "[e2e-trace-7] GET /v1/maps/room 200" in server.log.read_text()
    own = _localize(server.rest_url, query_of(frame_body(sequence[MAP_FRAMES[3]])), rerank=False)
    assert own["matches"][0]["frame_id"] == sequence.frame_ids[MAP_FRAMES[3]]
    assert own["matches"][0]["global_score"] == pytest.approx(1.0, abs=1e-3)


def test_top_match_overlaps_the_query(server, sequence) -> None:
    from model.geometry.overlap import coverage, frame_voxels
    from model.geometry.rgbd import depth_to_points

    def voxels(i: int) -> np.ndarray:
        f = sequence[i]
        return frame_voxels(depth_to_points(f.depth, f.depth_scale, f.intrinsics, stride=4).xyz, f.pose)

    stored = {sequence.frame_ids[i]: voxels(i) for i in MAP_FRAMES}
    hits = 0
    for index in QUERY_FRAMES:
        query = voxels(index)
        # The room is small, so every map frame sees some of it: judge by rank, not by a threshold. A
        # ranking by chance (a broken pipeline) puts its top match among the 4 best-covering of 16 frames
        # for 3 of the 4 queries with probability ~5 %. Measured: 4 of 4 with the random-init test variant
        # (untrained point convolutions still describe geometry).
        by_coverage = sorted(stored, key=lambda fid: coverage(query, stored[fid]), reverse=True)
        # Global retrieval order (rerank=false): this checks the serving pipeline (descriptor -> FAISS ->
        # ids -> stored frames), not the reranker's quality, which the model's evaluation reports. (With
        # the first shipped cpu model, the CSCC order was the worse one on this sequence: 2 of 4.)
        body = {**query_of(frame_body(sequence[index])), "rerank": False}
        top = _localize(server.rest_url, body)["matches"][0]["frame_id"]
        hits += top in by_coverage[:4]
    assert hits >= len(QUERY_FRAMES) - 1, (
        f"only {hits} of {len(QUERY_FRAMES)} top matches overlap their query"
    )


def test_an_oversized_body_is_refused_before_it_is_sent(server) -> None:
    import socket
    from urllib.parse import urlparse

    where = urlparse(server.rest_url)
    with socket.create_connection((where.hostname, where.port), timeout=10) as sock:
        head = (
            "POST /v1/maps/room/frames HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {10**10}\r\n\r\n"
        )
        sock.sendall(head.encode())  # and not one byte of the 10 GB body
        reply = sock.recv(65536).decode("latin-1")
    assert reply.startswith("HTTP/1.1 413") and "application/problem+json" in reply


def test_concurrent_ingest_and_localize_clients(server, sequence) -> None:
    url = server.rest_url
    assert httpx.post(f"{url}/v1/maps", json={"map_id": "busy"}).status_code == 201
    queries = [query_of(frame_body(sequence[i])) for i in QUERY_FRAMES[:2]]
    errors: list[str] = []
    counts = {"ingest": 0, "localize": 0}
    lock = threading.Lock()
    stop_at = time.monotonic() + 20.0

    def ingester(worker: int) -> None:
        with httpx.Client(base_url=url, timeout=120) as http:
            n = 0
            while time.monotonic() < stop_at and n < 6:
                frames = [synthetic_frame(100 * worker + n, f"w{worker}-{n}")]
                r = http.post("/v1/maps/busy/frames", json={"frames": frames})
                if r.status_code != 200 or r.json()["stored"] != 1:
                    errors.append(f"ingest {r.status_code}: {r.text[:200]}")
                n += 1
            with lock:
                counts["ingest"] += n

    def localizer(worker: int) -> None:
        with httpx.Client(base_url=url, timeout=120) as http:
            n = 0
            while time.monotonic() < stop_at and n < 6:
                r = http.post("/v1/maps/room/localize", json=queries[(worker + n) % len(queries)])
                if r.status_code != 200 or not r.json()["matches"]:
                    errors.append(f"localize {r.status_code}: {r.text[:200]}")
                n += 1
            with lock:
                counts["localize"] += n

    threads = [threading.Thread(target=ingester, args=(w,)) for w in range(2)]
    threads += [threading.Thread(target=localizer, args=(w,)) for w in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors, errors[:3]
    assert counts["ingest"] >= 2 and counts["localize"] >= 2
    busy = httpx.get(f"{url}/v1/maps/busy").json()
    assert busy["frame_count"] == counts["ingest"]


def test_frames_written_by_another_process_are_served(server, server_env, shared_data: Path) -> None:
    import subprocess

    store, model, _ = server_env
    before = httpx.get(f"{server.rest_url}/v1/maps/room").json()
    cmd = [*server_process.placerec_cli(), "ingest", str(shared_data / "7scenes_layout/3dmatch_lounge")]
    cmd += [
        "--map",
        "room",
        "--source",
        "7scenes",
        "--limit",
        "2",
        "--store",
        str(store),
        "--model-dir",
        str(model),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, env=server_process.quiet_env(), timeout=300)
    assert done.returncode == 0, done.stderr
    query = query_of(frame_body(sequence_frame(shared_data / "7scenes_layout/3dmatch_lounge", 0)))
    deadline = time.monotonic() + 20
    while True:
        out = _localize(server.rest_url, query, rerank=False)
        if out["map_version"] > before["version"] or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert out["map_version"] > before["version"], "the server never saw the other process's commit"
    assert out["matches"][0]["frame_id"] == "frame-000000"


def test_cli_commands_over_rest(server, shared_data: Path) -> None:
    import json
    import subprocess

    lounge = str(shared_data / "7scenes_layout/3dmatch_lounge")
    url = ["--url", server.rest_url]

    def run(*args: str) -> subprocess.CompletedProcess:
        cmd = [*server_process.placerec_cli(), *args]
        return subprocess.run(
            cmd, capture_output=True, text=True, env=server_process.quiet_env(), timeout=300
        )

    ingested = run("ingest", lounge, "--map", "lounge", "--source", "7scenes", "--limit", "3", "--json", *url)
    assert ingested.returncode == 0, ingested.stderr
    assert json.loads(ingested.stdout)["stored"] == 3
    found = run("localize", lounge, "--map", "lounge", "--source", "7scenes", "--index", "4", "--json", *url)
    assert found.returncode == 0, found.stderr
    assert len(json.loads(found.stdout)["matches"]) == 3
    listed = json.loads(run("maps", "list", "--json", *url).stdout)["maps"]
    assert "lounge" in [m["map_id"] for m in listed]
    missing = run("maps", "show", "nope", "--json", *url)
    assert missing.returncode == 3 and "404" in json.loads(missing.stdout)["error"]
    assert run("maps", "delete", "lounge", *url).returncode == 0
    unreachable = run("maps", "list", "--url", "http://127.0.0.1:9", "--json")
    assert unreachable.returncode == 3


def sequence_frame(path: Path, index: int):
    from model.data.sources import open_source

    return open_source("7scenes", path)[index]


def test_the_map_survives_a_restart(server, server_env, sequence) -> None:
    store, model, root = server_env
    query = query_of(frame_body(sequence[QUERY_FRAMES[1]]))
    before_info = httpx.get(f"{server.rest_url}/v1/maps/room").json()
    before = _localize(server.rest_url, query)
    assert server_process.stop(server) == 0
    again = server_process.start(store, model, root / "server-restarted.log")
    try:
        info = httpx.get(f"{again.rest_url}/v1/maps/room").json()
        assert (info["frame_count"], info["version"]) == (before_info["frame_count"], before_info["version"])
        after = _localize(again.rest_url, query)
        assert [m["frame_id"] for m in after["matches"]] == [m["frame_id"] for m in before["matches"]]
        assert [m["score"] for m in after["matches"]] == pytest.approx(
            [m["score"] for m in before["matches"]]
        )
        ready = httpx.get(f"{again.rest_url}/readyz").json()
        assert "room" in ready["maps"]
    finally:
        server_process.stop(again)
