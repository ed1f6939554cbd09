"""Bad input never becomes a server error over gRPC: seeded random malformed frames get client-error codes."""

from __future__ import annotations

import math

import grpc
import numpy as np
import pytest
from grpc_harness import corner_depth_png, corner_frame

from proto.placerec.v1 import placerec_pb2 as pb

CLIENT_ERRORS = {"INVALID_ARGUMENT", "RESOURCE_EXHAUSTED", "NOT_FOUND", "FAILED_PRECONDITION"}
SPECIAL = [0.0, -1.0, math.nan, math.inf, -math.inf, 1e308, -1e-300, 5e9]


def _random_bytes(rng: np.random.Generator) -> bytes:
    choice = rng.integers(0, 5)
    if choice == 0:
        return b""
    if choice == 1:
        return rng.bytes(int(rng.integers(1, 64)))
    good = corner_depth_png()
    if choice == 2:  # a truncated PNG
        return good[: int(rng.integers(8, len(good)))]
    if choice == 3:  # a PNG with flipped bytes in the middle
        data = bytearray(good)
        for _ in range(8):
            data[int(rng.integers(40, len(data)))] ^= 0xFF
        return bytes(data)
    return good


def _malformed_frame(rng: np.random.Generator) -> pb.Frame:
    frame = corner_frame(pose=False)
    kind = rng.integers(0, 6)
    if kind == 0:
        frame.depth = _random_bytes(rng)
        frame.color = _random_bytes(rng)
    elif kind == 1:
        for name in ("fx", "fy", "cx", "cy"):
            if rng.random() < 0.5:
                setattr(frame.intrinsics, name, float(rng.choice(SPECIAL)))
    elif kind == 2:
        frame.depth_scale = float(rng.choice(SPECIAL))
    elif kind == 3:
        frame.ClearField("depth")
        n = int(rng.integers(0, 50))
        xyz = rng.normal(size=(n, 3)).astype("<f4")
        if n and rng.random() < 0.5:
            xyz[rng.integers(0, n), rng.integers(0, 3)] = rng.choice([np.nan, np.inf])
        raw = xyz.tobytes()[: max(0, len(xyz.tobytes()) - int(rng.integers(0, 3)))]
        frame.points.CopyFrom(pb.Points(xyz=raw, rgb=rng.bytes(int(rng.integers(0, 200)))))
    elif kind == 4:
        frame.timestamp = float(rng.choice(SPECIAL))
        frame.points.CopyFrom(pb.Points(xyz=rng.bytes(12 * 5)))  # both images and points
    else:
        frame.ClearField("intrinsics")
    return frame


@pytest.mark.slow
def test_random_malformed_queries_get_client_error_codes(admin, grpc_server) -> None:
    admin.stub.CreateMap(pb.CreateMapRequest(map_id="fuzz"), metadata=admin.metadata, timeout=30)
    rng = np.random.default_rng(7)
    requests = [
        pb.LocalizeRequest(map_id="fuzz", frame=_malformed_frame(rng), request_id=str(i)) for i in range(40)
    ]
    replies = list(admin.stub.LocalizeStream(iter(requests), metadata=admin.metadata, timeout=300))
    assert [r.request_id for r in replies] == [str(i) for i in range(40)]
    codes = {r.error.code for r in replies if r.HasField("error")}
    assert codes <= CLIENT_ERRORS, codes
    assert "INVALID_ARGUMENT" in codes


@pytest.mark.slow
def test_random_malformed_ingest_frames_are_rejected_not_failed(admin, grpc_server) -> None:
    admin.stub.CreateMap(pb.CreateMapRequest(map_id="fuzz-ingest"), metadata=admin.metadata, timeout=30)
    rng = np.random.default_rng(11)
    messages = []
    for m in range(4):
        frames = []
        for k in range(4):
            frame = _malformed_frame(rng)
            frame.frame_id = f"f{m}-{k}"
            pose = np.eye(4).reshape(16)
            if rng.random() < 0.5:
                pose[int(rng.integers(0, 16))] = float(rng.choice(SPECIAL))
            frame.pose.extend(pose[: 16 - int(rng.integers(0, 2))].tolist())
            frames.append(frame)
        messages.append(pb.IngestFramesRequest(map_id="fuzz-ingest", frames=frames))
    try:
        reply = admin.stub.IngestFrames(iter(messages), metadata=admin.metadata, timeout=300)
    except grpc.RpcError as exc:  # a whole-call error must still be a client error
        assert exc.code().name in CLIENT_ERRORS, (exc.code(), exc.details())
        return
    assert len(reply.outcomes) == 16
    info = admin.stub.GetMap(pb.GetMapRequest(map_id="fuzz-ingest"), metadata=admin.metadata, timeout=30)
    assert info.frame_count == reply.stored_count
    assert all(o.field for o in reply.outcomes if not o.stored)
