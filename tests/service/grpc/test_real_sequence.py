"""A real TUM sequence through gRPC: IngestFrames streams part of it, LocalizeStream queries held-out frames."""

from __future__ import annotations

import dataclasses

import pytest
from grpc_harness import ADMIN

from proto.placerec.v1 import placerec_pb2 as pb
from service.cli.batch_inputs import from_source
from service.grpc.client import connect
from service.grpc.frame_messages import frame_to_proto

pytestmark = [pytest.mark.data, pytest.mark.slow]

SEQUENCE = "tum/rgbd_dataset_freiburg3_cabinet_keyframes"
MAP_EVERY = 6  # frames 0, 6, 12, ... go into the map (10 of 58)
HELD_OUT = (3, 15, 27, 45)  # between map frames, never ingested


@pytest.fixture(scope="module")
def cabinet(grpc_server, shared_data):
    """The map "cabinet" ingested over one IngestFrames stream (two frames per message); returns the reply,
    the map frames' poses by id, and the held-out queries."""
    map_frames = list(from_source("tum", shared_data / SEQUENCE, stride=MAP_EVERY).frames)
    held_out = list(from_source("tum", shared_data / SEQUENCE, indices=list(HELD_OUT)).frames)
    assert not {q.frame.frame_id for q in held_out} & {q.frame.frame_id for q in map_frames}

    def messages():
        for i in range(0, len(map_frames), 2):
            batch = [
                frame_to_proto(dataclasses.replace(q.frame, pose=q.known_pose)) for q in map_frames[i : i + 2]
            ]
            yield pb.IngestFramesRequest(map_id="cabinet", frames=batch)

    with connect(grpc_server.grpc_url, ADMIN) as c:
        c.stub.CreateMap(pb.CreateMapRequest(map_id="cabinet"), metadata=c.metadata, timeout=30)
        reply = c.stub.IngestFrames(messages(), metadata=c.metadata, timeout=300)
    poses = {q.frame.frame_id: q.known_pose for q in map_frames}
    return reply, poses, held_out


def test_ingest_stream_stores_every_real_frame(admin, cabinet) -> None:
    reply, poses, _ = cabinet
    assert reply.stored_count == len(poses) and reply.rejected_count == 0
    assert [o.frame_id for o in reply.outcomes] == list(poses)
    info = admin.stub.GetMap(pb.GetMapRequest(map_id="cabinet"), metadata=admin.metadata, timeout=30)
    assert (info.frame_count, info.version) == (len(poses), reply.map_version)
    some_id = list(poses)[3]
    stored = admin.stub.GetFrame(
        pb.GetFrameRequest(map_id="cabinet", frame_id=some_id), metadata=admin.metadata
    )
    assert list(stored.pose) == pytest.approx(list(poses[some_id]), abs=1e-9)
    assert (stored.image_width, stored.image_height) == (640, 480)
    assert stored.timestamp > 0


def test_localize_stream_of_held_out_frames(admin, cabinet) -> None:
    reply, poses, held_out = cabinet
    requests = [
        pb.LocalizeRequest(
            map_id="cabinet", frame=frame_to_proto(q.frame), top_n=5, top_k=3, request_id=q.frame.frame_id
        )
        for q in held_out
    ]
    answers = list(admin.stub.LocalizeStream(iter(requests), metadata=admin.metadata, timeout=300))
    assert [a.request_id for a in answers] == [q.frame.frame_id for q in held_out]
    for answer in answers:
        assert answer.WhichOneof("outcome") == "result", answer.error
        result = answer.result
        assert result.map_version == reply.map_version
        assert len(result.matches) == 3
        for match in result.matches:
            assert match.frame_id in poses
            # Each match carries the stored pose of that frame, as ingested.
            assert list(match.pose) == pytest.approx(list(poses[match.frame_id]), abs=1e-9)
