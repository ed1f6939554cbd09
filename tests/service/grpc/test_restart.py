"""A map ingested over gRPC is still there, frame for frame, after the server restarts on the same store."""

from __future__ import annotations

from pathlib import Path

import pytest
from grpc_harness import corner_frame, start_server, stop_server

from proto.placerec.v1 import placerec_pb2 as pb
from service.grpc.client import connect


@pytest.mark.slow
def test_map_survives_a_server_restart(model_dir: Path, tmp_path: Path) -> None:
    store = tmp_path / "store"
    server = start_server(store, model_dir, tmp_path / "first.log", {})
    try:
        with connect(server.grpc_url) as c:
            c.stub.CreateMap(pb.CreateMapRequest(map_id="kept"), timeout=30)
            reply = c.stub.IngestFrames(
                iter(
                    [
                        pb.IngestFramesRequest(
                            map_id="kept", frames=[corner_frame("k0"), corner_frame("k1", 0.3)]
                        )
                    ]
                ),
                timeout=120,
            )
            assert reply.stored_count == 2
            before = c.stub.GetFrame(pb.GetFrameRequest(map_id="kept", frame_id="k1"), timeout=30)
    finally:
        stop_server(server)
    assert server.proc.returncode == 0, server.log_text()[-2000:]
    server = start_server(store, model_dir, tmp_path / "second.log", {})
    try:
        with connect(server.grpc_url) as c:
            info = c.stub.GetMap(pb.GetMapRequest(map_id="kept"), timeout=30)
            assert (info.frame_count, info.version) == (2, reply.map_version)
            assert c.stub.GetFrame(pb.GetFrameRequest(map_id="kept", frame_id="k1"), timeout=30) == before
            answer = c.stub.Localize(
                pb.LocalizeRequest(map_id="kept", frame=corner_frame(pose=False)), timeout=60
            )
            assert {m.frame_id for m in answer.matches} <= {"k0", "k1"} and answer.matches
    finally:
        stop_server(server)
