"""One localize answer, read over REST, over gRPC (json_format) and from the batch CLI: the same fields.

The three are produced by one JSON form (service/results.py `LocalizeResult.to_json`); this test runs the
same query against one real server (same map, same version) through each and compares field for field.
Only the stage timings differ between the runs (their names must not).
"""

from __future__ import annotations

import base64
import json
import subprocess
from pathlib import Path

import httpx
import pytest
from google.protobuf import json_format
from grpc_harness import ADMIN, corner_depth_png, corner_frame, intrinsics_for, placerec_cli, quiet_env

from proto.placerec.v1 import placerec_pb2 as pb
from service.grpc.client import connect

# Fields a LocalizeResponse leaves unset (optional) or empty (strings) when the JSON form has null.
_NULLABLE = {"pose", "pose_confidence", "inliers", "pose_candidate", "evidence"}
_EVIDENCE_NULLABLE = {"candidate", "icp_fitness", "icp_rmse", "note"}


def _as_json(message: pb.LocalizeResponse) -> dict:
    """json_format's view of the message, read by the documented rules: unset or empty -> null."""
    body = json_format.MessageToDict(
        message, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
    )
    body.pop("request_id")
    body["map_version"] = int(body["map_version"])  # int64 is a JSON string in proto3 JSON
    for key in _NULLABLE:
        body[key] = body.get(key) or None
    if body["evidence"] is not None:
        for key in _EVIDENCE_NULLABLE:
            body["evidence"][key] = body["evidence"].get(key) or None
    for match in body["matches"]:
        match["overlap"] = match.get("overlap")  # optional with presence: unset -> null, 0.0 stays 0.0
    return body


def _without_timings(body: dict) -> dict:
    return {**body, "timing_ms": sorted(body["timing_ms"])}


@pytest.mark.slow
def test_rest_grpc_and_batch_cli_answer_the_same_fields(grpc_server, tmp_path: Path) -> None:
    with connect(grpc_server.grpc_url, ADMIN) as client:
        client.stub.CreateMap(pb.CreateMapRequest(map_id="forms"), metadata=client.metadata, timeout=30)
        frames = [corner_frame(f"r{i}", shift=0.1 * i) for i in range(4)]
        reply = client.stub.IngestFrames(
            iter([pb.IngestFramesRequest(map_id="forms", frames=frames)]),
            metadata=client.metadata,
            timeout=120,
        )
        assert reply.stored_count == 4
        query = pb.LocalizeRequest(
            map_id="forms", frame=corner_frame(shift=0.12, pose=False), top_n=4, top_k=3
        )
        over_grpc = _as_json(client.stub.Localize(query, metadata=client.metadata, timeout=120))

    fx, fy, cx, cy = intrinsics_for(80, 60)
    frame = {
        "frame_id": "q",
        "depth": base64.b64encode(corner_depth_png(shift=0.12)).decode(),
        "depth_scale": 1000.0,
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
    }
    fields = {k: v for k, v in frame.items() if k != "frame_id"}
    response = httpx.post(
        f"{grpc_server.rest_url}/v1/maps/forms/localize",
        json={**fields, "top_n": 4, "top_k": 3},
        headers={"authorization": f"Bearer {ADMIN}"},
        timeout=120,
    )
    assert response.status_code == 200, response.text
    over_rest = response.json()

    queries, out = tmp_path / "q.jsonl", tmp_path / "out.jsonl"
    queries.write_text(json.dumps(frame) + "\n")
    cmd = [
        *placerec_cli(),
        "batch",
        "--url",
        grpc_server.grpc_url,
        "--no-progress",
        "--json",
        "--map",
        "forms",
    ]
    cmd += ["--top-n", "4", "--top-k", "3", str(queries), "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, env=quiet_env() | {"PLACEREC_API_KEY": ADMIN})
    assert done.returncode == 0, done.stderr
    line = json.loads(out.read_text().splitlines()[0])
    from_batch = {k: v for k, v in line.items() if k in over_rest}

    assert set(over_grpc) == set(over_rest) == set(from_batch)
    assert over_rest["matches"] and over_rest["evidence"] is not None  # the comparison covers them
    assert _without_timings(over_grpc) == _without_timings(over_rest) == _without_timings(from_batch)
