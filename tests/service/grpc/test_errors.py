"""Status codes of placerec.v1: each error a client can cause gets its code, a message naming the field,
and leaves stored data as it was."""

from __future__ import annotations

import math

import grpc
import pytest
from grpc_harness import (
    ADMIN,
    FOREIGN_MAP,
    MAX_BODY_BYTES,
    MAX_FRAMES_PER_REQUEST,
    READER,
    WRITER,
    corner_frame,
)

from proto.placerec.v1 import placerec_pb2 as pb
from service.grpc.client import connect


def _code(info: pytest.ExceptionInfo) -> grpc.StatusCode:
    return info.value.code()


def _field(info: pytest.ExceptionInfo) -> str | None:
    return dict(info.value.trailing_metadata() or ()).get("placerec-field")


@pytest.fixture(scope="module")
def errors_map(grpc_server):
    """Map "errs" with two frames."""
    with connect(grpc_server.grpc_url, ADMIN) as c:
        c.stub.CreateMap(pb.CreateMapRequest(map_id="errs"), metadata=c.metadata, timeout=30)
        reply = c.stub.IngestFrames(
            iter(
                [pb.IngestFramesRequest(map_id="errs", frames=[corner_frame("e0"), corner_frame("e1", 0.2)])]
            ),
            metadata=c.metadata,
            timeout=120,
        )
        assert reply.stored_count == 2
        return c.stub.GetMap(pb.GetMapRequest(map_id="errs"), metadata=c.metadata, timeout=30)


def _map_now(admin) -> pb.MapInfo:
    return admin.stub.GetMap(pb.GetMapRequest(map_id="errs"), metadata=admin.metadata, timeout=30)


def test_undecodable_depth_is_invalid_argument_naming_depth(admin, errors_map) -> None:
    frame = corner_frame(pose=False)
    frame.depth = b"\x89PNG but not really"
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.Localize(
            pb.LocalizeRequest(map_id="errs", frame=frame), metadata=admin.metadata, timeout=30
        )
    assert _code(info) == grpc.StatusCode.INVALID_ARGUMENT
    assert _field(info) == "depth"
    assert "depth" in info.value.details()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda f: setattr(f.intrinsics, "fx", 0.0), "intrinsics.fx"),
        (lambda f: setattr(f.intrinsics, "fy", -5.0), "intrinsics.fy"),
        (lambda f: setattr(f, "depth_scale", 0.0), "depth_scale"),
        (lambda f: f.ClearField("intrinsics"), "intrinsics"),
    ],
)
def test_bad_query_fields_are_invalid_argument(admin, errors_map, change, field: str) -> None:
    frame = corner_frame(pose=False)
    change(frame)
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.Localize(
            pb.LocalizeRequest(map_id="errs", frame=frame), metadata=admin.metadata, timeout=30
        )
    assert _code(info) == grpc.StatusCode.INVALID_ARGUMENT
    assert _field(info) == field


def test_nan_points_are_invalid_argument(admin, errors_map) -> None:
    import numpy as np

    xyz = np.ones((400, 3), dtype="<f4")
    xyz[7, 1] = math.nan
    frame = pb.Frame(
        intrinsics=pb.Intrinsics(fx=500, fy=500, cx=320, cy=240), points=pb.Points(xyz=xyz.tobytes())
    )
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.Localize(
            pb.LocalizeRequest(map_id="errs", frame=frame), metadata=admin.metadata, timeout=30
        )
    assert _code(info) == grpc.StatusCode.INVALID_ARGUMENT
    assert _field(info) == "points.xyz"


def test_bad_frames_are_rejected_per_frame_and_store_nothing(admin, errors_map) -> None:
    before = _map_now(admin)
    non_rigid = corner_frame("skewed")
    non_rigid.pose[0] = 2.0  # a scale, not a rotation
    nan_pose = corner_frame("nan-pose")
    nan_pose.pose[3] = math.nan
    no_pose = corner_frame("no-pose", pose=False)
    bad_id = corner_frame("tab\tid")  # refused by the store's record check (Map.validate), frame by frame
    reply = admin.stub.IngestFrames(
        iter([pb.IngestFramesRequest(map_id="errs", frames=[non_rigid, nan_pose, no_pose, bad_id])]),
        metadata=admin.metadata,
        timeout=120,
    )
    assert reply.stored_count == 0
    assert [(o.frame_id, o.stored, o.field) for o in reply.outcomes] == [
        ("skewed", False, "pose"),
        ("nan-pose", False, "pose"),
        ("no-pose", False, "pose"),
        ("tab\tid", False, "frame_id"),
    ]
    assert all(o.error for o in reply.outcomes)
    assert "control characters" in reply.outcomes[3].error
    assert _map_now(admin).frame_count == before.frame_count


def test_unknown_map_and_frame_are_not_found(admin, errors_map) -> None:
    calls = [
        lambda: admin.stub.GetMap(pb.GetMapRequest(map_id="nowhere"), metadata=admin.metadata, timeout=30),
        lambda: admin.stub.DeleteMap(
            pb.DeleteMapRequest(map_id="nowhere"), metadata=admin.metadata, timeout=30
        ),
        lambda: admin.stub.Localize(
            pb.LocalizeRequest(map_id="nowhere", frame=corner_frame(pose=False)),
            metadata=admin.metadata,
            timeout=30,
        ),
        lambda: admin.stub.GetFrame(
            pb.GetFrameRequest(map_id="errs", frame_id="missing"), metadata=admin.metadata, timeout=30
        ),
        lambda: admin.stub.IngestFrames(
            iter([pb.IngestFramesRequest(map_id="nowhere", frames=[corner_frame("x")])]),
            metadata=admin.metadata,
            timeout=30,
        ),
    ]
    for call in calls:
        with pytest.raises(grpc.RpcError) as info:
            call()
        assert _code(info) == grpc.StatusCode.NOT_FOUND
        assert _field(info) in ("map_id", "frame_id")


def test_duplicate_map_is_already_exists(admin, errors_map) -> None:
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.CreateMap(pb.CreateMapRequest(map_id="errs"), metadata=admin.metadata, timeout=30)
    assert _code(info) == grpc.StatusCode.ALREADY_EXISTS
    assert _field(info) == "map_id"


def test_invalid_map_name_is_invalid_argument(admin) -> None:
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.CreateMap(pb.CreateMapRequest(map_id="../escape"), metadata=admin.metadata, timeout=30)
    assert _code(info) == grpc.StatusCode.INVALID_ARGUMENT
    assert _field(info) == "map_id"


def test_a_message_over_the_size_limit_is_resource_exhausted(admin, errors_map) -> None:
    frame = corner_frame(pose=False)
    frame.color = b"\0" * (MAX_BODY_BYTES + 1024)
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.Localize(
            pb.LocalizeRequest(map_id="errs", frame=frame), metadata=admin.metadata, timeout=60
        )
    assert _code(info) == grpc.StatusCode.RESOURCE_EXHAUSTED


def test_a_cloud_over_the_4mib_default_is_accepted(admin, errors_map) -> None:
    # 640 x 480 points of float32 xyz + uint8 rgb is 4.6 MB: over gRPC's default, under the set limit.
    import numpy as np

    rng = np.random.default_rng(0)
    xyz = np.column_stack(
        [rng.uniform(-1, 1, 307_200), rng.uniform(-1, 1, 307_200), rng.uniform(2, 3, 307_200)]
    )
    rgb = rng.integers(0, 256, size=(307_200, 3), dtype=np.uint8)
    points = pb.Points(xyz=xyz.astype("<f4").tobytes(), rgb=rgb.tobytes(), image_width=640, image_height=480)
    frame = pb.Frame(intrinsics=pb.Intrinsics(fx=525, fy=525, cx=319.5, cy=239.5), points=points)
    assert frame.ByteSize() > 4 * 1024 * 1024
    reply = admin.stub.Localize(
        pb.LocalizeRequest(map_id="errs", frame=frame), metadata=admin.metadata, timeout=120
    )
    assert reply.matches


def test_too_many_frames_in_one_message_is_resource_exhausted_and_stores_nothing(admin, errors_map) -> None:
    before = _map_now(admin)
    frames = [corner_frame(f"many{i}") for i in range(MAX_FRAMES_PER_REQUEST + 1)]
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.IngestFrames(
            iter([pb.IngestFramesRequest(map_id="errs", frames=frames)]), metadata=admin.metadata, timeout=60
        )
    assert _code(info) == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert _field(info) == "frames"
    assert _map_now(admin).frame_count == before.frame_count


def test_ingest_stream_must_name_one_map(admin, errors_map) -> None:
    for messages in (
        [pb.IngestFramesRequest(frames=[corner_frame("anon")])],
        [
            pb.IngestFramesRequest(map_id="errs", frames=[]),
            pb.IngestFramesRequest(map_id="corner-other", frames=[corner_frame("x")]),
        ],
    ):
        with pytest.raises(grpc.RpcError) as info:
            admin.stub.IngestFrames(iter(messages), metadata=admin.metadata, timeout=30)
        assert _code(info) == grpc.StatusCode.INVALID_ARGUMENT
        assert _field(info) == "map_id"


def test_a_map_of_another_model_is_failed_precondition(admin) -> None:
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.Localize(
            pb.LocalizeRequest(map_id=FOREIGN_MAP, frame=corner_frame(pose=False)),
            metadata=admin.metadata,
            timeout=30,
        )
    assert _code(info) == grpc.StatusCode.FAILED_PRECONDITION
    listed = admin.stub.ListMaps(pb.ListMapsRequest(), metadata=admin.metadata, timeout=30).maps
    assert [m.compatible for m in listed if m.map_id == FOREIGN_MAP] == [False]


@pytest.mark.parametrize(
    "metadata",
    [(), (("authorization", "Bearer not-a-key"),), (("authorization", f"Basic {ADMIN}"),)],
    ids=["missing", "unknown", "wrong-scheme"],
)
def test_missing_or_bad_keys_are_unauthenticated(grpc_server, metadata) -> None:
    with connect(grpc_server.grpc_url) as c:
        for call in (
            lambda: c.stub.ListMaps(pb.ListMapsRequest(), metadata=metadata, timeout=30),
            lambda: c.stub.GetMap(pb.GetMapRequest(map_id="errs"), metadata=metadata, timeout=30),
            lambda: list(c.stub.LocalizeStream(iter([]), metadata=metadata, timeout=30)),
        ):
            with pytest.raises(grpc.RpcError) as info:
                call()
            assert _code(info) == grpc.StatusCode.UNAUTHENTICATED
            assert _field(info) == "authorization"


def test_keys_without_the_scope_are_permission_denied(grpc_server, errors_map) -> None:
    with connect(grpc_server.grpc_url, READER) as reader, connect(grpc_server.grpc_url, WRITER) as writer:
        # A reader reads but may not write.
        assert reader.stub.GetMap(
            pb.GetMapRequest(map_id="errs"), metadata=reader.metadata, timeout=30
        ).frame_count
        with pytest.raises(grpc.RpcError) as info:
            reader.stub.CreateMap(
                pb.CreateMapRequest(map_id="by-reader"), metadata=reader.metadata, timeout=30
            )
        assert _code(info) == grpc.StatusCode.PERMISSION_DENIED
        # The writer may write maps named w-*, and nothing else; it cannot even see other maps.
        writer.stub.CreateMap(pb.CreateMapRequest(map_id="w-mine"), metadata=writer.metadata, timeout=30)
        with pytest.raises(grpc.RpcError) as info:
            writer.stub.IngestFrames(
                iter([pb.IngestFramesRequest(map_id="errs", frames=[corner_frame("intruder")])]),
                metadata=writer.metadata,
                timeout=30,
            )
        assert _code(info) == grpc.StatusCode.PERMISSION_DENIED
        visible = {
            m.map_id for m in writer.stub.ListMaps(pb.ListMapsRequest(), metadata=writer.metadata).maps
        }
        assert "w-mine" in visible and "errs" not in visible
        # In a stream, a query on a map the key may not read is an item error; the stream goes on.
        replies = list(
            writer.stub.LocalizeStream(
                iter(
                    [pb.LocalizeRequest(map_id="errs", frame=corner_frame(pose=False), request_id="denied")]
                ),
                metadata=writer.metadata,
                timeout=60,
            )
        )
        assert [(r.request_id, r.error.code) for r in replies] == [("denied", "PERMISSION_DENIED")]


def test_a_too_short_deadline_is_deadline_exceeded_on_both_sides(grpc_server, admin, errors_map) -> None:
    metadata = admin.metadata + (("x-request-id", "deadline-probe-1"),)
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.Localize(
            pb.LocalizeRequest(map_id="errs", frame=corner_frame(pose=False)), metadata=metadata, timeout=0.02
        )
    assert _code(info) == grpc.StatusCode.DEADLINE_EXCEEDED
    # The server stopped the call for the deadline too (rather than finishing it late as a success).
    line = grpc_server.wait_for_log(r"grpc Localize request_id=deadline-probe-1 code=")
    assert "code=DEADLINE_EXCEEDED" in line, line


def test_a_stream_past_its_deadline_ends_with_deadline_exceeded(grpc_server, admin, errors_map) -> None:
    metadata = admin.metadata + (("x-request-id", "deadline-probe-2"),)
    requests = (
        pb.LocalizeRequest(map_id="errs", frame=corner_frame(pose=False), request_id=str(i))
        for i in range(200)
    )
    answered = []
    with pytest.raises(grpc.RpcError) as info:
        for reply in admin.stub.LocalizeStream(requests, metadata=metadata, timeout=1.0):
            answered.append(reply.request_id)
    assert _code(info) == grpc.StatusCode.DEADLINE_EXCEEDED
    assert len(answered) < 200
    line = grpc_server.wait_for_log(r"grpc LocalizeStream request_id=deadline-probe-2 code=")
    assert "code=DEADLINE_EXCEEDED" in line, line


def test_a_stream_the_client_cancels_long_before_its_deadline_is_logged_cancelled(
    grpc_server, admin, errors_map
) -> None:
    metadata = admin.metadata + (("x-request-id", "cancel-probe-1"),)
    requests = (
        pb.LocalizeRequest(map_id="errs", frame=corner_frame(pose=False), request_id=str(i))
        for i in range(20_000)
    )
    call = admin.stub.LocalizeStream(requests, metadata=metadata, timeout=60.0)
    next(call)  # one answer, then the client gives up with ~60 s left
    call.cancel()
    line = grpc_server.wait_for_log(r"grpc LocalizeStream request_id=cancel-probe-1 code=")
    assert "code=CANCELLED" in line, line


def _answered_localizes(rest_url: str) -> float:
    """placerec_localize_status_total summed over statuses: queries the recognizer finished."""
    import httpx

    text = httpx.get(f"{rest_url}/metrics", timeout=30).text
    return sum(
        float(line.rsplit(" ", 1)[1])
        for line in text.splitlines()
        if line.startswith("placerec_localize_status_total{")
    )


@pytest.mark.slow
def test_a_query_past_its_deadline_stops_between_stages(grpc_server, admin, errors_map) -> None:
    import time

    before = _answered_localizes(grpc_server.rest_url)
    with pytest.raises(grpc.RpcError) as info:
        admin.stub.Localize(
            pb.LocalizeRequest(map_id="errs", frame=corner_frame(pose=False)),
            metadata=admin.metadata,
            timeout=0.02,
        )
    assert _code(info) == grpc.StatusCode.DEADLINE_EXCEEDED
    time.sleep(2.0)  # long enough for an unstopped localize to finish in its worker thread and be counted
    assert _answered_localizes(grpc_server.rest_url) == before
    # A query with time to spare is still answered and counted.
    admin.stub.Localize(
        pb.LocalizeRequest(map_id="errs", frame=corner_frame(pose=False)), metadata=admin.metadata, timeout=60
    )
    assert _answered_localizes(grpc_server.rest_url) == before + 1
