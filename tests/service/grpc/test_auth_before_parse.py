"""The API key is checked from metadata before a request message is parsed (unary and streams), and an
ingested near-rigid pose comes back with its correction over gRPC too.

Raw bytes that are no protobuf message at all make the difference visible: parsed first, they end the
call with a deserialization failure; refused first, they end it with UNAUTHENTICATED.
"""

from __future__ import annotations

import grpc
import pytest
from grpc_harness import ADMIN, corner_frame

from proto.placerec.v1 import placerec_pb2 as pb

GARBAGE = b"\xff\xff\xff\xff\x0f not a protobuf message" * 1000
SERVICE = "/placerec.v1.PlaceRecognition/"


def _raw_unary(channel: grpc.Channel, method: str):
    return channel.unary_unary(SERVICE + method, request_serializer=None, response_deserializer=None)


@pytest.mark.slow
def test_unary_without_a_key_is_refused_before_parsing(grpc_server) -> None:
    with grpc.insecure_channel(grpc_server.grpc_url) as channel:
        for method in ("Localize", "CreateMap", "GetFrame"):
            with pytest.raises(grpc.RpcError) as info:
                _raw_unary(channel, method)(GARBAGE, timeout=30)
            assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED, (method, info.value.details())
        with pytest.raises(grpc.RpcError) as info:
            _raw_unary(channel, "Localize")(GARBAGE, metadata=(("authorization", "Bearer nope"),), timeout=30)
        assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED


@pytest.mark.slow
def test_streams_without_a_key_are_refused_before_the_first_message(grpc_server) -> None:
    with grpc.insecure_channel(grpc_server.grpc_url) as channel:
        ingest = channel.stream_unary(
            SERVICE + "IngestFrames", request_serializer=None, response_deserializer=None
        )
        with pytest.raises(grpc.RpcError) as info:
            ingest(iter([GARBAGE, GARBAGE]), timeout=30)
        assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
        stream = channel.stream_stream(
            SERVICE + "LocalizeStream", request_serializer=None, response_deserializer=None
        )
        with pytest.raises(grpc.RpcError) as info:
            list(stream(iter([GARBAGE]), timeout=30))
        assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED


@pytest.mark.slow
def test_with_a_key_the_message_is_parsed(grpc_server) -> None:
    with grpc.insecure_channel(grpc_server.grpc_url) as channel:
        with pytest.raises(grpc.RpcError) as info:
            _raw_unary(channel, "Localize")(
                GARBAGE, metadata=(("authorization", f"Bearer {ADMIN}"),), timeout=30
            )
        assert info.value.code() != grpc.StatusCode.UNAUTHENTICATED


@pytest.mark.slow
def test_ingest_reports_the_pose_correction(admin) -> None:
    admin.stub.CreateMap(pb.CreateMapRequest(map_id="near-rigid"), metadata=admin.metadata, timeout=30)
    frame = corner_frame("scaled")
    pose = list(frame.pose)
    for i in (0, 5, 10):
        pose[i] = 0.9998  # det 0.9994, as 7-Scenes ground truth
    frame.pose[:] = pose
    reply = admin.stub.IngestFrames(
        iter([pb.IngestFramesRequest(map_id="near-rigid", frames=[frame, corner_frame("exact", 0.1)])]),
        metadata=admin.metadata,
        timeout=120,
    )
    assert reply.stored_count == 2, reply
    corrections = {o.frame_id: o.pose_correction for o in reply.outcomes}
    assert corrections["scaled"] == pytest.approx(2e-4, rel=1e-6) and corrections["exact"] == 0.0
    stored = admin.stub.GetFrame(
        pb.GetFrameRequest(map_id="near-rigid", frame_id="scaled"), metadata=admin.metadata, timeout=30
    )
    assert list(stored.pose)[0] == pytest.approx(1.0, abs=1e-12)
