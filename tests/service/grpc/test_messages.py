"""Proto <-> core conversions and metadata parsing, without a server."""

from __future__ import annotations

import pytest

from proto.placerec.v1 import placerec_pb2 as pb
from service.errors import InvalidInput, NotFound, ServiceError, TooLarge, Unauthenticated
from service.frames import FrameInput
from service.grpc.credentials import api_key_from_metadata
from service.grpc.deadline import DeadlineExceeded
from service.grpc.frame_messages import frame_from_proto, frame_to_proto
from service.grpc.status import status_code_of

IMAGES = FrameInput(
    frame_id="f1",
    color=b"jpeg",
    depth=b"png",
    depth_scale=5000.0,
    intrinsics=(517.3, 516.5, 318.6, 255.3),
    pose=tuple(float(v) for v in range(16)),
    timestamp=12.5,
)
POINTS = FrameInput(
    frame_id=None,
    intrinsics=(500.0, 500.0, 320.0, 240.0),
    points_xyz=b"\0" * 24,
    points_rgb=b"\1" * 6,
    image_size=(640, 480),
)


@pytest.mark.parametrize("frame", [IMAGES, POINTS], ids=["images", "points"])
def test_frames_survive_the_wire(frame: FrameInput) -> None:
    wire = pb.Frame.FromString(frame_to_proto(frame).SerializeToString())
    assert frame_from_proto(wire) == frame


def test_unset_fields_are_absent_but_explicit_zeros_reach_validation() -> None:
    unset = frame_from_proto(pb.Frame(depth=b"png"))
    assert (unset.depth_scale, unset.timestamp, unset.pose, unset.intrinsics, unset.color) == (
        FrameInput().depth_scale,
        None,
        None,
        None,
        None,
    )
    zero = frame_from_proto(pb.Frame(depth=b"png", depth_scale=0.0, timestamp=0.0))
    assert (zero.depth_scale, zero.timestamp) == (0.0, 0.0)
    assert not unset.is_points
    assert frame_from_proto(pb.Frame(points=pb.Points())).is_points  # empty cloud: refused by decode


@pytest.mark.parametrize(
    ("metadata", "key"),
    [((), None), ((("authorization", "Bearer abc"),), "abc"), ((("Authorization", "bearer  xyz "),), "xyz")],
)
def test_bearer_keys_are_read_from_metadata(metadata, key) -> None:
    assert api_key_from_metadata(metadata) == key


@pytest.mark.parametrize("value", ["Basic abc", "Bearer", "abc"])
def test_malformed_authorization_is_unauthenticated(value: str) -> None:
    with pytest.raises(Unauthenticated) as info:
        api_key_from_metadata((("authorization", value),))
    assert info.value.field == "authorization"


@pytest.mark.parametrize(
    ("error", "code"),
    [
        (InvalidInput("x", "depth"), "INVALID_ARGUMENT"),
        (NotFound("x"), "NOT_FOUND"),
        (TooLarge("x"), "RESOURCE_EXHAUSTED"),
        (DeadlineExceeded("x"), "DEADLINE_EXCEEDED"),
        (ServiceError("x"), "INTERNAL"),
    ],
)
def test_status_codes_come_from_the_error_classes(error: ServiceError, code: str) -> None:
    assert status_code_of(error).name == code


def test_localize_results_become_rest_shaped_json() -> None:
    from service.grpc.result_messages import localize_response, localize_response_dict
    from service.results import LocalizeResult, Match

    pose = tuple(float(v) for v in range(16))
    result = LocalizeResult(
        status="NOT_LOCALIZED",
        matches=[Match("a", 0.4, 0.9, pose)],
        map_version=3,
        timing_ms={"total": 12.5},
        reasons=["inliers 4 < 8"],
    )
    wire = pb.LocalizeResponse.FromString(localize_response(result, "r1").SerializeToString())
    assert localize_response_dict(wire) == {
        "status": "NOT_LOCALIZED",
        "matches": [{"frame_id": "a", "score": 0.4, "global_score": 0.9, "pose": list(pose)}],
        "pose": None,
        "pose_confidence": None,
        "inliers": None,
        "pose_candidate": None,
        "reasons": ["inliers 4 < 8"],
        "map_version": 3,
        "timing_ms": {"total": 12.5},
    }
    assert wire.request_id == "r1"
    located = LocalizeResult(
        "LOCALIZED", [], 1, {}, pose=pose, pose_confidence=0.0, inliers=0, pose_candidate="a"
    )
    as_dict = localize_response_dict(localize_response(located))
    # Zero confidence and zero inliers are values, not "absent".
    assert (as_dict["pose"], as_dict["pose_confidence"], as_dict["inliers"]) == (list(pose), 0.0, 0)
