"""Admission control of a real `placerec serve` under overload (issue 16, finding 2), with small limits so
that a handful of slow requests provoke it:

- past `work_queue_limit` calls in progress or queued, REST answers 503 problem+json with Retry-After
  and gRPC RESOURCE_EXHAUSTED at once, while /healthz keeps answering;
- localize past the server's `work_deadline_s` answers 504 / DEADLINE_EXCEEDED;
- queued work whose REST client went away never runs;
- writers waiting for one map's write lock give up after `map_lock_timeout_s` with 409 / ABORTED
  "map busy" instead of queueing behind each other (and holding every worker thread);
- an ingest of large frames keeps one decoded frame at a time (finding 3 / 9: peak RSS).
"""

from __future__ import annotations

import base64
import fcntl
import json
import socket
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from urllib.parse import urlsplit

import grpc
import httpx
import numpy as np
import pytest
import server_process
from wire_frames import png16, synthetic_frame

from proto.placerec.v1 import placerec_pb2 as pb
from service.grpc.client import connect


def _flat(side: int) -> dict:
    """A localize body whose depth is a flat wall of side x side pixels (slow to preprocess, tiny on the wire)."""
    return {
        "depth": png16(np.full((side, side), 2000, np.uint16)),
        "depth_scale": 1000.0,
        "intrinsics": {"fx": side, "fy": side, "cx": side / 2, "cy": side / 2},
    }


def _flat_frames(count: int, side: int, prefix: str) -> list[dict]:
    """Ingest bodies of `count` flat-wall frames of side x side pixels (ids prefix0, prefix1, ...)."""
    pose = np.eye(4).reshape(-1).tolist()
    return [{**_flat(side), "frame_id": f"{prefix}{i}", "pose": pose} for i in range(count)]


SLOW = _flat(2048)  # 0.5-1 s of work for the test model on one core


def _start(root: Path, model_dir: Path, **settings: object) -> server_process.Server:
    env = {f"PLACEREC_{k.upper()}": str(v) for k, v in settings.items()}
    server = server_process.start(root / "store", model_dir, root / "server.log", env=env)
    assert httpx.post(server.rest_url + "/v1/maps", json={"map_id": "m"}, timeout=60).status_code == 201
    with connect(server.grpc_addr) as client:  # the client's deadline, not the server's short one
        messages = [
            pb.IngestFramesRequest(map_id="m", frames=[_pb_frame(synthetic_frame(i, f"f{i}"))])
            for i in range(3)
        ]
        assert client.stub.IngestFrames(iter(messages), timeout=60).stored_count == 3
        # Warm up on the slow query (the first call of a kind pays one-off costs under the GIL).
        client.stub.Localize(pb.LocalizeRequest(map_id="m", frame=_pb_frame(SLOW)), timeout=60)
    return server


@pytest.fixture(scope="module")
def tight(model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[server_process.Server]:
    """One worker thread, two calls per transport in progress or queued, a 0.5 s server deadline."""
    server = _start(
        tmp_path_factory.mktemp("tight"), model_dir, worker_threads=1, work_queue_limit=2, work_deadline_s=0.5
    )
    try:
        yield server
    finally:
        server_process.stop(server)


def _wait_idle(server: server_process.Server) -> None:
    """Until a small call is admitted and answered (the worker has finished what it was doing)."""
    end = time.monotonic() + 30
    while time.monotonic() < end:
        if httpx.get(server.rest_url + "/v1/maps/m", timeout=30).status_code == 200:
            return
        time.sleep(0.2)
    raise AssertionError("the server did not become idle")


@pytest.mark.slow
def test_rest_refuses_work_past_the_queue_limit_and_healthz_answers(tight) -> None:
    _wait_idle(tight)
    # Clients made up front: making one costs the test process tens of ms of CPU (its TLS context).
    with httpx.Client(base_url=tight.rest_url, timeout=60) as http, httpx.Client(timeout=10) as probe:
        with ThreadPoolExecutor(6) as pool:
            replies = [pool.submit(http.post, "/v1/maps/m/localize", json=SLOW) for _ in range(6)]
            time.sleep(0.2)
            start = time.perf_counter()
            health = probe.get(tight.rest_url + "/healthz")
            health_s = time.perf_counter() - start
            replies = [r.result() for r in replies]
    assert health.status_code == 200 and health_s < 1.0, health_s
    codes = sorted(r.status_code for r in replies)
    assert codes.count(503) >= 4, codes  # at most 2 admitted
    assert set(codes) <= {200, 503, 504}, codes  # admitted ones finish or end at the 0.5 s deadline
    refused = next(r for r in replies if r.status_code == 503)
    assert refused.headers["content-type"].startswith("application/problem+json")
    assert refused.headers["retry-after"] == "1"
    assert "limit" in refused.json()["detail"]


@pytest.mark.slow
def test_rest_ingest_past_the_server_deadline_is_504_and_stores_nothing(tight) -> None:
    _wait_idle(tight)
    frames = _flat_frames(8, 2048, "late")  # seconds of work, far past the 0.5 s deadline
    reply = httpx.post(tight.rest_url + "/v1/maps/m/frames", json={"frames": frames}, timeout=120)
    assert reply.status_code == 504, reply.text[:300]
    assert reply.json()["title"] == "Deadline exceeded"
    _wait_idle(tight)
    assert httpx.get(tight.rest_url + "/v1/maps/m/frames/late0", timeout=30).status_code == 404


@pytest.mark.slow
def test_queued_work_of_a_client_that_left_never_runs(writers) -> None:
    _wait_idle(writers)
    # Both worker threads busy for seconds: one ingest call of 6 frames of 4096^2 each (~0.5 s of work a
    # frame on an idle core), into maps of their own so neither waits for the other's write lock.
    for name in ("busy0", "busy1"):
        httpx.post(writers.rest_url + "/v1/maps", json={"map_id": name}, timeout=30)
    busy_calls = [
        pb.IngestFramesRequest(map_id=f"busy{k}", frames=[_pb_frame(f) for f in _flat_frames(6, 4096, "b")])
        for k in range(2)
    ]
    with connect(writers.grpc_addr) as client, ThreadPoolExecutor(2) as pool:
        busy = [pool.submit(client.stub.IngestFrames, iter([m]), timeout=120) for m in busy_calls]
        _wait_busy(writers)  # both worker threads are taken
        body = json.dumps({"frames": [synthetic_frame(7, "ghost")]}).encode()
        parts = urlsplit(writers.rest_url)
        with socket.create_connection((parts.hostname, parts.port)) as raw:
            raw.sendall(
                b"POST /v1/maps/m/frames HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                + f"Content-Length: {len(body)}\r\n\r\n".encode()
                + body
            )
            time.sleep(0.3)  # parsed and queued behind the busy queries; then the client goes
        for future in busy:
            future.result()
    _wait_idle(writers)
    time.sleep(0.3)
    assert httpx.get(writers.rest_url + "/v1/maps/m/frames/ghost", timeout=30).status_code == 404


def _wait_busy(server: server_process.Server) -> None:
    """Until a small REST call is no longer answered at once: every worker thread is taken. (A probe that
    times out leaves, so its own queued call never runs.)"""
    end = time.monotonic() + 30
    while time.monotonic() < end:
        try:
            httpx.get(server.rest_url + "/v1/maps/m", timeout=0.25)
        except httpx.TimeoutException:
            return
        time.sleep(0.05)
    raise AssertionError("the workers never became busy")


def _pb_frame(body: dict) -> pb.Frame:
    """A REST frame body as a placerec.v1.Frame."""
    k = body["intrinsics"]
    return pb.Frame(
        frame_id=body.get("frame_id", ""),
        depth=base64.b64decode(body["depth"]),
        color=base64.b64decode(body["color"]) if "color" in body else b"",
        depth_scale=body["depth_scale"],
        intrinsics=pb.Intrinsics(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"]),
        pose=body.get("pose", []),
    )


@pytest.mark.slow
def test_grpc_refuses_work_past_the_queue_limit_and_applies_the_server_deadline(tight) -> None:
    _wait_idle(tight)
    request = pb.LocalizeRequest(map_id="m", frame=_pb_frame(SLOW))
    with connect(tight.grpc_addr) as client:

        def call() -> grpc.StatusCode:
            try:
                client.stub.Localize(request)  # no client deadline: the server's applies
            except grpc.RpcError as error:
                return error.code()
            return grpc.StatusCode.OK

        with ThreadPoolExecutor(6) as pool:
            codes = list(pool.map(lambda _: call(), range(6)))
        names = sorted(c.name for c in codes)
        assert names.count("RESOURCE_EXHAUSTED") >= 4, names
        assert set(names) <= {"OK", "RESOURCE_EXHAUSTED", "DEADLINE_EXCEEDED"}, names
        _wait_idle(tight)
        message = pb.IngestFramesRequest(
            map_id="m", frames=[_pb_frame(f) for f in _flat_frames(8, 2048, "g")]
        )
        with pytest.raises(grpc.RpcError) as late:
            client.stub.IngestFrames(iter([message]))  # seconds of work, no client deadline
        assert late.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED


@pytest.fixture(scope="module")
def writers(model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[server_process.Server]:
    """Two worker threads, a 3 s wait for a map's write lock, at most 2 gRPC calls and 8 HTTP
    connections and requests at once (the work queue, 16 calls, refuses nothing of the tests)."""
    server = _start(
        tmp_path_factory.mktemp("writers"),
        model_dir,
        worker_threads=2,
        map_lock_timeout_s=3.0,
        grpc_max_concurrent_rpcs=2,
        http_limit_concurrency=8,
    )
    try:
        yield server
    finally:
        server_process.stop(server)


@pytest.mark.slow
def test_writers_waiting_for_a_busy_map_give_up_with_409(writers) -> None:
    lock_path = next(writers.log.parent.glob("store/**/m/writer.lock"))
    fd = open(lock_path, "rb+")  # noqa: SIM115 - held across the requests
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # another process writing to this map for a long time

        def ingest(i: int) -> tuple[int, float, dict]:
            start = time.perf_counter()
            reply = http.post("/v1/maps/m/frames", json={"frames": [synthetic_frame(20 + i, f"w{i}")]})
            return reply.status_code, time.perf_counter() - start, reply.json()

        with httpx.Client(base_url=writers.rest_url, timeout=60) as http, ThreadPoolExecutor(2) as pool:
            results = list(pool.map(ingest, range(2)))
    finally:
        fd.close()
    assert [r[0] for r in results] == [409, 409], results
    assert all(r[2]["title"] == "Map busy" for r in results)
    # Both waited the 3 s timeout side by side (plus < 1 s of decoding and embedding); queued on the
    # mutex behind the first, the second would wait 3 s for the mutex and then 3 s for the file lock.
    assert max(r[1] for r in results) < 5.0, results
    with connect(writers.grpc_addr) as client:
        ingest_ok = client.stub.IngestFrames(
            iter([pb.IngestFramesRequest(map_id="m")]), timeout=30
        )  # the lock is free again: an empty ingest answers the map
        assert ingest_ok.map_id == "m"


@pytest.mark.slow
def test_concurrent_rpcs_and_http_connections_are_bounded(writers) -> None:
    _wait_idle(writers)
    request = pb.LocalizeRequest(map_id="m", frame=_pb_frame(SLOW))
    with connect(writers.grpc_addr) as client:

        def call(_: int) -> str:
            try:
                client.stub.Localize(request, timeout=60)
            except grpc.RpcError as error:
                return error.code().name
            return "OK"

        with ThreadPoolExecutor(5) as pool:
            codes = sorted(pool.map(call, range(5)))
    assert codes.count("RESOURCE_EXHAUSTED") >= 3, codes  # at most 2 calls open at once
    _wait_idle(writers)
    with httpx.Client(base_url=writers.rest_url, timeout=60) as http, ThreadPoolExecutor(12) as pool:
        replies = list(pool.map(lambda _: http.post("/v1/maps/m/localize", json=SLOW), range(12)))
    codes = sorted(r.status_code for r in replies)
    assert codes.count(503) >= 2 and set(codes) <= {200, 503}, codes  # at most 8 connections served


def _rss_peak_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise AssertionError("no VmHWM")


@pytest.mark.slow
def test_ingest_of_large_frames_keeps_one_decoded_frame_at_a_time(writers) -> None:
    frames = _flat_frames(12, 4096, "big")
    before = _rss_peak_kb(writers.process.pid)
    reply = httpx.post(writers.rest_url + "/v1/maps/m/frames", json={"frames": frames}, timeout=300)
    assert reply.status_code == 200 and reply.json()["stored"] == 12, reply.text[:300]
    grown_mb = (_rss_peak_kb(writers.process.pid) - before) / 1024
    # Measured with every decoded frame kept to the commit: +336 MB here (the peak before includes an
    # earlier 4096^2 query); one at a time, 6 such frames on a fresh server: +100 MB (kept: +250 MB).
    assert grown_mb < 250, grown_mb
