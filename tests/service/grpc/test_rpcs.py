"""Every placerec.v1 RPC against a real `placerec serve` process: happy paths, health and reflection."""

from __future__ import annotations

import queue
import threading

import grpc
import pytest
from grpc_harness import ADMIN, corner_frame
from grpc_health.v1 import health_pb2, health_pb2_grpc

from proto.placerec.v1 import placerec_pb2 as pb


def _ingest(client, map_id: str, frames: list[pb.Frame], per_message: int = 2) -> pb.IngestFramesResponse:
    def messages():
        for i in range(0, len(frames), per_message):
            # Only the first message names the map: later ones may leave it empty.
            yield pb.IngestFramesRequest(map_id=map_id if i == 0 else "", frames=frames[i : i + per_message])

    return client.stub.IngestFrames(messages(), metadata=client.metadata, timeout=120)


@pytest.fixture(scope="module")
def corner_map(grpc_server):
    """Map "corner" holding five frames c0..c4 of the synthetic corner scene (shifted 0..0.4 m)."""
    from service.grpc.client import connect

    with connect(grpc_server.grpc_url, ADMIN) as client:
        client.stub.CreateMap(pb.CreateMapRequest(map_id="corner"), metadata=client.metadata, timeout=30)
        reply = _ingest(client, "corner", [corner_frame(f"c{i}", shift=0.1 * i) for i in range(5)])
    assert reply.stored_count == 5, reply
    return reply


def test_health_is_serving_for_the_server_and_the_service(grpc_server) -> None:
    with grpc.insecure_channel(grpc_server.grpc_url) as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        for service in ("", "placerec.v1.PlaceRecognition"):
            reply = stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=10)
            assert reply.status == health_pb2.HealthCheckResponse.SERVING
        with pytest.raises(grpc.RpcError) as info:
            stub.Check(health_pb2.HealthCheckRequest(service="no.such.Service"), timeout=10)
        assert info.value.code() == grpc.StatusCode.NOT_FOUND


def test_reflection_describes_the_service(grpc_server) -> None:
    from google.protobuf.descriptor_pool import DescriptorPool
    from grpc_reflection.v1alpha.proto_reflection_descriptor_database import (
        ProtoReflectionDescriptorDatabase,
    )

    with grpc.insecure_channel(grpc_server.grpc_url) as channel:
        database = ProtoReflectionDescriptorDatabase(channel)
        services = set(database.get_services())
        assert {"placerec.v1.PlaceRecognition", "grpc.health.v1.Health"} <= services
        pool = DescriptorPool(database)
        service = pool.FindServiceByName("placerec.v1.PlaceRecognition")
        assert {m.name for m in service.methods} >= {"IngestFrames", "LocalizeStream", "Localize"}
        assert pool.FindMessageTypeByName("placerec.v1.LocalizeResponse").fields_by_name["pose"].is_repeated


def test_map_lifecycle(admin) -> None:
    md = admin.metadata
    created = admin.stub.CreateMap(pb.CreateMapRequest(map_id="life"), metadata=md, timeout=30)
    assert (created.map_id, created.frame_count, created.compatible) == ("life", 0, True)
    assert created.model_fingerprint
    assert "life" in {
        m.map_id for m in admin.stub.ListMaps(pb.ListMapsRequest(), metadata=md, timeout=30).maps
    }
    described = admin.stub.GetMap(pb.GetMapRequest(map_id="life"), metadata=md, timeout=30)
    assert described.version == created.version
    assert admin.stub.DeleteMap(pb.DeleteMapRequest(map_id="life"), metadata=md, timeout=30).map_id == "life"
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.GetMap(pb.GetMapRequest(map_id="life"), metadata=md, timeout=30)
    assert info.value.code() == grpc.StatusCode.NOT_FOUND


def test_ingest_reports_every_frame_in_order_and_frames_read_back(admin, corner_map) -> None:
    assert [o.frame_id for o in corner_map.outcomes] == [f"c{i}" for i in range(5)]
    assert [o.index for o in corner_map.outcomes] == list(range(5))
    assert corner_map.rejected_count == 0
    assert {"decode", "preprocess", "embed", "store"} <= set(corner_map.timing_ms)
    info = admin.stub.GetMap(pb.GetMapRequest(map_id="corner"), metadata=admin.metadata, timeout=30)
    assert info.frame_count >= 5
    frame = admin.stub.GetFrame(
        pb.GetFrameRequest(map_id="corner", frame_id="c3"), metadata=admin.metadata, timeout=30
    )
    assert frame.frame_id == "c3"
    assert list(frame.pose) == pytest.approx(list(corner_frame("c3", shift=0.3).pose))
    assert (frame.image_width, frame.image_height) == (80, 60)
    assert frame.num_points > 0


def test_localize_answers_with_matches_from_the_map(admin, corner_map) -> None:
    request = pb.LocalizeRequest(map_id="corner", frame=corner_frame(shift=0.2, pose=False), top_n=5, top_k=3)
    reply = admin.stub.Localize(request, metadata=admin.metadata, timeout=60)
    assert reply.status in (pb.LocalizeResponse.LOCALIZED, pb.LocalizeResponse.NOT_LOCALIZED)
    assert 1 <= len(reply.matches) <= 3
    assert {m.frame_id for m in reply.matches} <= {f"c{i}" for i in range(5)}
    scores = [m.score for m in reply.matches]
    assert scores == sorted(scores, reverse=True)
    top = admin.stub.GetFrame(
        pb.GetFrameRequest(map_id="corner", frame_id=reply.matches[0].frame_id), metadata=admin.metadata
    )
    assert list(reply.matches[0].pose) == pytest.approx(list(top.pose))
    assert reply.map_version == corner_map.map_version
    assert {"decode", "preprocess", "embed", "search", "rerank", "total"} <= set(reply.timing_ms)
    # NOT_LOCALIZED says why; LOCALIZED has nothing to explain.
    assert bool(reply.reasons) == (reply.status == pb.LocalizeResponse.NOT_LOCALIZED)


def test_localize_stream_answers_in_order_with_request_ids_and_item_errors(admin, corner_map) -> None:
    requests = [
        pb.LocalizeRequest(map_id="corner", frame=corner_frame(shift=0.1 * i, pose=False), request_id=f"q{i}")
        for i in range(4)
    ]
    # A bad query in the middle is answered with an error and the stream goes on.
    requests.insert(
        2, pb.LocalizeRequest(map_id="corner", frame=pb.Frame(depth=b"not a png"), request_id="bad")
    )
    replies = list(admin.stub.LocalizeStream(iter(requests), metadata=admin.metadata, timeout=120))
    assert [r.request_id for r in replies] == ["q0", "q1", "bad", "q2", "q3"]
    bad = replies[2]
    assert bad.WhichOneof("outcome") == "error"
    assert bad.error.code == "INVALID_ARGUMENT"
    assert bad.error.field
    for reply in replies[:2] + replies[3:]:
        assert reply.WhichOneof("outcome") == "result"
        assert reply.result.request_id == reply.request_id
        assert reply.result.matches


def test_localize_stream_serves_a_client_that_waits_for_each_answer(admin, corner_map) -> None:
    # The client sends the next query only after the previous answer: the server must not wait for more.
    outbox: queue.Queue = queue.Queue()

    def requests():
        while (item := outbox.get()) is not None:
            yield item

    call = admin.stub.LocalizeStream(requests(), metadata=admin.metadata, timeout=120)
    answers = []
    for i in range(3):
        outbox.put(pb.LocalizeRequest(map_id="corner", frame=corner_frame(pose=False), request_id=str(i)))
        answers.append(next(call).request_id)
    outbox.put(None)
    assert list(call) == []
    assert answers == ["0", "1", "2"]


def test_delete_frame_then_it_is_gone(admin, corner_map) -> None:
    md = admin.metadata
    reply = _ingest(admin, "corner", [corner_frame("doomed", shift=0.05)])
    assert reply.stored_count == 1
    deleted = admin.stub.DeleteFrame(pb.DeleteFrameRequest(map_id="corner", frame_id="doomed"), metadata=md)
    assert deleted.map_version > reply.map_version
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.GetFrame(pb.GetFrameRequest(map_id="corner", frame_id="doomed"), metadata=md, timeout=30)
    assert info.value.code() == grpc.StatusCode.NOT_FOUND


def test_concurrent_clients_ingest_and_localize_without_errors(grpc_server, corner_map) -> None:
    from service.grpc.client import connect

    errors: list[BaseException] = []

    def localize_client() -> None:
        try:
            with connect(grpc_server.grpc_url, ADMIN) as c:
                for _ in range(3):
                    c.stub.Localize(
                        pb.LocalizeRequest(map_id="corner", frame=corner_frame(pose=False)),
                        metadata=c.metadata,
                        timeout=120,
                    )
        except BaseException as exc:  # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    def ingest_client() -> None:
        try:
            with connect(grpc_server.grpc_url, ADMIN) as c:
                reply = _ingest(c, "corner", [corner_frame(f"cc{i}", shift=0.02 * i) for i in range(3)], 1)
                assert reply.stored_count == 3
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=localize_client) for _ in range(2)] + [
        threading.Thread(target=ingest_client)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors


def test_grpc_requests_are_counted_in_the_shared_metrics(grpc_server, admin, corner_map) -> None:
    import httpx

    admin.stub.Localize(
        pb.LocalizeRequest(map_id="corner", frame=corner_frame(pose=False)),
        metadata=admin.metadata,
        timeout=60,
    )
    with pytest.raises(grpc.RpcError):
        admin.stub.GetMap(pb.GetMapRequest(map_id="not-there"), metadata=admin.metadata, timeout=30)
    text = httpx.get(f"{grpc_server.rest_url}/metrics", timeout=30).text
    counted = {
        line.split(" ")[0]: float(line.split(" ")[1])
        for line in text.splitlines()
        if line.startswith("placerec_requests_total{") and 'transport="grpc"' in line
    }
    ok = [v for k, v in counted.items() if 'operation="Localize"' in k and 'code="OK"' in k]
    not_found = [v for k, v in counted.items() if 'operation="GetMap"' in k and 'code="NOT_FOUND"' in k]
    assert ok and ok[0] >= 1 and not_found and not_found[0] >= 1, counted
    assert 'placerec_stage_seconds_count{operation="localize",stage="embed"}' in text
