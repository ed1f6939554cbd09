"""End to end, keypoint verification: a real `placerec serve` process running the SHIPPED (trained) model,
a map of TUM fr3/teddy ingested over REST, held-out frames localized over REST, gRPC (unary and
LocalizeStream) and both CLIs, and frames of other places refused.

The map is every 6th frame of the first 100 (17 frames); the queries are 3 frames after a map frame and
never ingested. What is asserted is what the feature promises: the map frames carry ORB keypoints, a
held-out query is LOCALIZED by the "keypoints" method within 5 cm / 5 degrees of its ground truth with
evidence from a map frame, every transport returns the same verdict and evidence (same frame bytes,
seeded RANSAC and ICP), and a frame of another place is NOT_LOCALIZED with its reasons. Measured with
the first shipped cpu model (uncalibrated defaults, keypoint inliers >= 30, ICP fitness >= 0.5): the
queries get 177-261 keypoint inliers, ICP fitness 0.59-0.65, pose errors 4-13 mm and 0.2-0.8 degrees;
ICL-NUIM and fr1/rpy frames get no keypoint pose at all.

Skipped without the shipped model (its scores, unlike the random test variant's, mean something) or
without the shared data.
"""

from __future__ import annotations

import json
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import server_process
from wire_frames import assert_served_order, frame_body, query_of, shipped_pose_order

pytestmark = [pytest.mark.slow, pytest.mark.data]

SEQUENCE = "tum/rgbd_dataset_freiburg3_teddy_first200"
MAP_FRAMES = list(range(0, 100, 6))  # 17 frames: 0, 6, ..., 96
QUERY_FRAMES = (3, 45, 93)  # 3 frames after a map frame, held out
MAX_METRES, MAX_DEGREES = 0.05, 5.0
EVIDENCE_KEYS = {
    "method",
    "candidate",
    "candidates_verified",
    "matches",
    "inliers",
    "inlier_ratio",
    "icp_fitness",
    "icp_rmse",
    "agreeing",
    "note",
}


@pytest.fixture(scope="module")
def map_ids(teddy) -> set[str]:
    return {teddy.frame_ids[i] for i in MAP_FRAMES}


@pytest.fixture(scope="module")
def queries(teddy) -> dict[int, tuple[dict, np.ndarray]]:
    """index -> (localize body, ground-truth camera->world pose) of each held-out query."""
    return {i: (query_of(frame_body(teddy[i])), np.asarray(teddy[i].pose)) for i in QUERY_FRAMES}


@pytest.fixture(scope="module")
def elsewhere(shared_data: Path) -> dict[str, dict]:
    """Localize bodies of frames of other places: ICL-NUIM living room (synthetic) and TUM fr1/rpy."""
    from model.data.sources import open_source

    living = open_source("redwood", shared_data / "icl_nuim/livingroom1_clean_micro")[0]
    office = open_source("tum", shared_data / "tum/rgbd_dataset_freiburg1_rpy")[0]
    return {"icl_livingroom": query_of(frame_body(living)), "fr1_rpy": query_of(frame_body(office))}


@pytest.fixture(scope="module")
def store_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("e2e-keypoints")


@pytest.fixture(scope="module")
def server(store_root: Path, trained_model: Path, teddy) -> Iterator[server_process.Server]:
    """A server over the shipped model whose store holds map "teddy" (MAP_FRAMES, ingested over REST)."""
    srv = server_process.start(store_root / "store", trained_model, store_root / "server.log")
    try:
        with httpx.Client(base_url=srv.rest_url, timeout=120) as http:
            created = http.post("/v1/maps", json={"map_id": "teddy"})
            assert created.status_code == 201, created.text
            for start in range(0, len(MAP_FRAMES), 6):
                frames = [frame_body(teddy[i]) for i in MAP_FRAMES[start : start + 6]]
                out = http.post("/v1/maps/teddy/frames", json={"frames": frames})
                assert out.status_code == 200, out.text
                assert out.json()["rejected"] == 0 and out.json()["stored"] == len(frames)
        yield srv
    finally:
        server_process.stop(srv)


def _rest_localize(server: server_process.Server, body: dict, map_id: str = "teddy") -> dict:
    response = httpx.post(f"{server.rest_url}/v1/maps/{map_id}/localize", json=body, timeout=120)
    assert response.status_code == 200, response.text
    return response.json()


def _pose_error(pose: list[float], reference: np.ndarray) -> tuple[float, float]:
    from model.geometry.registration.rigid import pose_error

    return pose_error(np.asarray(pose, dtype=np.float64).reshape(4, 4), reference)


def _assert_verified(out: dict, truth: np.ndarray, map_ids: set[str], where: str) -> None:
    """A LOCALIZED answer whose pose is within MAX_METRES / MAX_DEGREES, resting on keypoint evidence."""
    assert out["status"] == "LOCALIZED", f"{where}: {out['status']} {out['reasons']} {out['evidence']}"
    assert out["reasons"] == []
    metres, degrees = _pose_error(out["pose"], truth)
    assert metres < MAX_METRES and degrees < MAX_DEGREES, (
        f"{where}: pose off by {metres:.3f} m {degrees:.2f} deg"
    )
    evidence = out["evidence"]
    assert set(evidence) == EVIDENCE_KEYS, where
    assert evidence["method"] == "keypoints", where
    assert evidence["candidate"] in map_ids and evidence["candidate"] == out["pose_candidate"], where
    assert 0 < evidence["inliers"] <= evidence["matches"], where
    assert evidence["inlier_ratio"] == pytest.approx(evidence["inliers"] / evidence["matches"])
    assert evidence["icp_fitness"] is not None and 0.0 < evidence["icp_fitness"] <= 1.0, where
    assert evidence["icp_rmse"] is not None and 0.0 <= evidence["icp_rmse"] < 0.05, where
    assert (
        1 <= evidence["candidates_verified"] and 1 <= evidence["agreeing"] <= evidence["candidates_verified"]
    )
    assert evidence["note"] is None, where  # the geometry-only fallback explains itself; this is not it
    assert out["inliers"] == evidence["inliers"]
    assert 0.0 <= out["pose_confidence"] <= 1.0
    assert out["matches"], where
    assert_served_order(out, where, shipped_pose_order())
    assert {m["frame_id"] for m in out["matches"]} <= map_ids


def _same_evidence(a: dict, b: dict) -> None:
    """Two transports' answers to the same frame bytes: same verdict, candidate, counts; floats to 1e-6."""
    assert (a["status"], a["pose_candidate"], a["reasons"]) == (
        b["status"],
        b["pose_candidate"],
        b["reasons"],
    )
    ea, eb = a["evidence"], b["evidence"]
    for key in ("method", "candidate", "candidates_verified", "matches", "inliers", "agreeing", "note"):
        assert ea[key] == eb[key], key
    for key in ("inlier_ratio", "icp_fitness", "icp_rmse"):
        assert ea[key] == pytest.approx(eb[key], abs=1e-6), key
    assert a["pose"] == pytest.approx(b["pose"], abs=1e-6)
    assert [m["frame_id"] for m in a["matches"]] == [m["frame_id"] for m in b["matches"]]
    for ma, mb in zip(a["matches"], b["matches"], strict=True):
        assert (ma["overlap"] is None) == (mb["overlap"] is None)
        assert ma["overlap"] is None or ma["overlap"] == pytest.approx(mb["overlap"], abs=1e-6)


def test_the_map_frames_carry_keypoints(server, store_root: Path, map_ids: set[str]) -> None:
    """The service creates maps with keypoints and stores each textured frame's ORB keypoints (read back
    from the store by a second process, as a reader beside the serving one)."""
    from index import MapStore

    info = httpx.get(f"{server.rest_url}/v1/maps/teddy", timeout=30).json()
    assert info["frame_count"] == len(MAP_FRAMES) and info["compatible"]
    store = MapStore(store_root / "store")
    stored = store.open_map("teddy")
    try:
        assert stored.config.keypoint_bytes == 32 and stored.config.max_keypoints > 0
        view = stored.snapshot()
        assert view.has_keypoints
        ids = sorted(map_ids)
        for frame_id, kp in zip(ids, view.fetch_keypoints(ids), strict=True):
            count = kp.xyz.shape[0]
            # fr3/teddy is well textured: hundreds of keypoints with valid depth in every frame.
            assert 100 <= count <= stored.config.max_keypoints, (frame_id, count)
            assert kp.descriptors.shape == (count, 32) and kp.descriptors.dtype == np.uint8
            assert np.isfinite(kp.xyz).all() and (kp.xyz[:, 2] > 0).all()
    finally:
        stored.close()


def test_rest_localize_is_verified_with_keypoints(server, queries, map_ids: set[str]) -> None:
    for index, (body, truth) in queries.items():
        out = _rest_localize(server, {**body, "top_k": 5})
        _assert_verified(out, truth, map_ids, f"REST query {index}")
        assert len(out["matches"]) == 5
        assert out["timing_ms"]["keypoints"] >= 0 and out["timing_ms"]["pose"] > 0
    # Deterministic: the same frame gives the same verdict and evidence again.
    body, _ = queries[QUERY_FRAMES[0]]
    _same_evidence(_rest_localize(server, body), _rest_localize(server, body))


def test_grpc_localize_and_stream_give_the_rest_answer(server, queries, map_ids: set[str]) -> None:
    from proto.placerec.v1 import placerec_pb2 as pb
    from service.cli.batch_inputs import frame_from_json
    from service.grpc.client import connect
    from service.grpc.frame_messages import frame_to_proto
    from service.grpc.result_messages import localize_response_dict

    assert server.grpc_addr is not None
    # The very frame bytes the REST query sends, as a gRPC frame.
    requests = {
        index: pb.LocalizeRequest(
            map_id="teddy", frame=frame_to_proto(frame_from_json(body, "query").frame), request_id=f"q{index}"
        )
        for index, (body, _) in queries.items()
    }
    with connect(server.grpc_addr) as client:
        unary = {
            index: client.stub.Localize(request, metadata=client.metadata, timeout=120)
            for index, request in requests.items()
        }
        streamed = list(
            client.stub.LocalizeStream(iter(requests.values()), metadata=client.metadata, timeout=300)
        )
    assert [s.request_id for s in streamed] == [f"q{i}" for i in requests]
    for (index, (body, truth)), answer in zip(queries.items(), streamed, strict=True):
        assert answer.WhichOneof("outcome") == "result", answer.error
        message = unary[index]
        assert message.status == pb.LocalizeResponse.LOCALIZED
        assert message.HasField("evidence") and answer.result.HasField("evidence")
        assert message.evidence.method == "keypoints" and message.evidence.HasField("icp_fitness")
        grpc_out = localize_response_dict(message)
        stream_out = localize_response_dict(answer.result)
        _assert_verified(grpc_out, truth, map_ids, f"gRPC Localize {index}")
        _assert_verified(stream_out, truth, map_ids, f"gRPC LocalizeStream {index}")
        rest_out = _rest_localize(server, body)
        _same_evidence(grpc_out, rest_out)
        _same_evidence(stream_out, rest_out)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*server_process.placerec_cli(), *args],
        capture_output=True,
        text=True,
        env=server_process.quiet_env(),
        timeout=300,
    )


def test_cli_localize_json_prints_the_verified_pose(server, shared_data: Path, teddy, map_ids) -> None:
    index = QUERY_FRAMES[1]
    done = _cli(
        "localize",
        str(shared_data / SEQUENCE),
        "--source",
        "tum",
        "--index",
        str(index),
        "--map",
        "teddy",
        "--url",
        server.rest_url,
        "--json",
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    # Read by the CLI's own dataset reader (colour re-encoded as JPEG 95): still the same place and pose.
    _assert_verified(out, np.asarray(teddy[index].pose), map_ids, "placerec localize --json")


def test_cli_batch_over_grpc_writes_the_evidence(server, queries, elsewhere, map_ids, tmp_path: Path) -> None:
    frames = [
        {**body, "frame_id": f"teddy-{i}", "pose": truth.reshape(-1).tolist()}
        for i, (body, truth) in queries.items()
    ]
    frames.append({**elsewhere["icl_livingroom"], "frame_id": "livingroom-0"})
    inputs = tmp_path / "queries.jsonl"
    inputs.write_text("".join(json.dumps(f) + "\n" for f in frames))
    results = tmp_path / "results.jsonl"
    assert server.grpc_addr is not None
    done = _cli(
        "batch",
        str(inputs),
        "--url",
        server.grpc_addr,
        "--map",
        "teddy",
        "--out",
        str(results),
        "--json",
        "--no-progress",
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["ok"] and summary["errors"] == 0
    assert (summary["queries"], summary["localized"], summary["not_localized"]) == (
        len(frames),
        len(queries),
        1,
    )
    lines = [json.loads(line) for line in results.read_text().splitlines()]
    assert [line["index"] for line in lines] == list(range(len(frames)))
    assert [line["frame_id"] for line in lines] == [f["frame_id"] for f in frames]
    for line, (index, (_, truth)) in zip(lines, queries.items(), strict=False):
        # known_pose is the input's own pose (never sent), kept for scoring: the ground truth here.
        assert line["known_pose"] == pytest.approx(truth.reshape(-1).tolist())
        _assert_verified(line, truth, map_ids, f"placerec batch line {index}")
    other = lines[-1]
    assert other["status"] == "NOT_LOCALIZED" and other["reasons"] and other["known_pose"] is None
    assert set(other["evidence"]) == EVIDENCE_KEYS and other["evidence"]["method"] == "keypoints"


def test_frames_of_other_places_are_not_localized(server, elsewhere) -> None:
    from proto.placerec.v1 import placerec_pb2 as pb
    from service.cli.batch_inputs import frame_from_json
    from service.grpc.client import connect
    from service.grpc.frame_messages import frame_to_proto

    for name, body in elsewhere.items():
        out = _rest_localize(server, body)
        assert out["status"] == "NOT_LOCALIZED", (name, out["evidence"])
        assert out["reasons"] and all(isinstance(r, str) and r for r in out["reasons"]), name
        assert out["evidence"]["method"] == "keypoints" and out["evidence"]["note"] is None, name
        # Whatever pose a stray hypothesis gave, it did not earn the calibrated keypoint + ICP criteria.
        assert out["matches"], name
    assert server.grpc_addr is not None
    with connect(server.grpc_addr) as client:
        request = pb.LocalizeRequest(
            map_id="teddy", frame=frame_to_proto(frame_from_json(elsewhere["fr1_rpy"], "fr1_rpy").frame)
        )
        message = client.stub.Localize(request, metadata=client.metadata, timeout=120)
    assert message.status == pb.LocalizeResponse.NOT_LOCALIZED and list(message.reasons)
    assert message.HasField("evidence") and message.evidence.method == "keypoints"


def test_the_server_logged_no_internal_error(server) -> None:
    """Every answer above was a 200; the log must not hide a handled exception either."""
    log = server.log.read_text()
    assert "Traceback" not in log, log[-3000:]
    assert not re.search(r"\b(GET|POST|PUT|DELETE) \S+ 5\d\d\b", log), log[-3000:]
