"""Proto <-> core conversions and metadata parsing, without a server."""

from __future__ import annotations

import pytest

from proto.placerec.v1 import placerec_pb2 as pb
from service.deadline import DeadlineExceeded
from service.errors import InvalidInput, NotFound, ServiceError, TooLarge, Unauthenticated
from service.frames import FrameInput
from service.grpc.credentials import api_key_from_metadata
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
        matches=[Match("a", 0.4, 0.9, pose), Match("b", 0.3, 0.8, pose, overlap=0.0)],
        map_version=3,
        timing_ms={"total": 12.5},
        reasons=["inliers 4 < 8"],
    )
    wire = pb.LocalizeResponse.FromString(localize_response(result, "r1").SerializeToString())
    # An unset overlap stays null; a zero overlap is a value (the field tracks presence).
    assert localize_response_dict(wire) == {
        "status": "NOT_LOCALIZED",
        "matches": [
            {"frame_id": "a", "score": 0.4, "global_score": 0.9, "pose": list(pose), "overlap": None},
            {"frame_id": "b", "score": 0.3, "global_score": 0.8, "pose": list(pose), "overlap": 0.0},
        ],
        "pose": None,
        "pose_confidence": None,
        "inliers": None,
        "pose_candidate": None,
        "reasons": ["inliers 4 < 8"],
        "map_version": 3,
        "timing_ms": {"total": 12.5},
        "evidence": None,
    }
    assert wire.request_id == "r1"
    located = LocalizeResult(
        "LOCALIZED", [], 1, {}, pose=pose, pose_confidence=0.0, inliers=0, pose_candidate="a"
    )
    as_dict = localize_response_dict(localize_response(located))
    # Zero confidence and zero inliers are values, not "absent".
    assert (as_dict["pose"], as_dict["pose_confidence"], as_dict["inliers"]) == (list(pose), 0.0, 0)


def _evidence_results() -> dict[str, object]:
    from service.results import LocalizeResult, Match, PoseEvidence

    pose = tuple(float(v) for v in range(16))
    matches = [Match("a", 0.8, 0.9, pose), Match("b", 0.3, 0.7, pose)]
    keypoints = PoseEvidence(
        method="keypoints",
        candidate="a",
        candidates_verified=3,
        matches=120,
        inliers=57,
        inlier_ratio=57 / 120,
        icp_fitness=0.83,
        icp_rmse=0.012,
        agreeing=2,
    )
    centres = PoseEvidence(
        method="centres",
        candidate=None,
        candidates_verified=0,
        matches=0,
        inliers=0,
        inlier_ratio=0.0,
        note="the map has no keypoints",
    )
    return {
        "without_evidence": LocalizeResult("LOCALIZED", matches, 4, {"total": 9.0}, pose=pose, inliers=7),
        "keypoints": LocalizeResult(
            "LOCALIZED",
            matches,
            4,
            {"pose": 3.5, "total": 9.0},
            pose=pose,
            pose_confidence=0.9,
            inliers=57,
            pose_candidate="a",
            evidence=keypoints,
        ),
        "centres_no_candidate": LocalizeResult(
            "NOT_LOCALIZED", matches, 4, {"total": 9.0}, reasons=["inliers 0 < 8"], evidence=centres
        ),
        # Zero ICP figures are values (not "unset"); an empty note reads as null on both transports.
        "zeros_and_empty_note": LocalizeResult(
            "NOT_LOCALIZED", [], 4, {}, evidence=PoseEvidence("keypoints", "b", 1, 5, 0, 0.0, 0.0, 0.0, 0, "")
        ),
    }


EVIDENCE_RESULTS = _evidence_results()


@pytest.mark.parametrize("name", list(EVIDENCE_RESULTS))
def test_localize_evidence_reads_the_same_over_rest_and_grpc(name: str) -> None:
    import json

    from service.grpc.result_messages import localize_response, localize_response_dict
    from service.rest.convert import localize_out

    result = EVIDENCE_RESULTS[name]
    rest = json.loads(localize_out(result).model_dump_json())  # the body FastAPI sends
    wire = pb.LocalizeResponse.FromString(localize_response(result).SerializeToString())
    grpc_dict = localize_response_dict(wire)
    assert grpc_dict == rest
    assert json.loads(json.dumps(grpc_dict)) == rest  # and the batch CLI's JSON line of it
    assert wire.HasField("evidence") == (result.evidence is not None)


def test_localize_evidence_json_shape() -> None:
    from service.grpc.result_messages import localize_response, localize_response_dict

    as_dict = localize_response_dict(localize_response(EVIDENCE_RESULTS["keypoints"]))
    assert as_dict["evidence"] == {
        "method": "keypoints",
        "candidate": "a",
        "candidates_verified": 3,
        "matches": 120,
        "inliers": 57,
        "inlier_ratio": 57 / 120,
        "icp_fitness": 0.83,
        "icp_rmse": 0.012,
        "agreeing": 2,
        "note": None,
    }
    centres = localize_response_dict(localize_response(EVIDENCE_RESULTS["centres_no_candidate"]))
    assert centres["evidence"]["candidate"] is None
    assert (centres["evidence"]["icp_fitness"], centres["evidence"]["icp_rmse"]) == (None, None)
    assert centres["evidence"]["note"] == "the map has no keypoints"
    zeros = localize_response_dict(localize_response(EVIDENCE_RESULTS["zeros_and_empty_note"]))
    assert (zeros["evidence"]["icp_fitness"], zeros["evidence"]["icp_rmse"], zeros["evidence"]["note"]) == (
        0.0,
        0.0,
        None,
    )
    assert localize_response_dict(localize_response(EVIDENCE_RESULTS["without_evidence"]))["evidence"] is None


def test_localize_response_evidence_field_number_is_new() -> None:
    # Existing fields keep their numbers; evidence takes the next free one.
    fields = {f.name: f.number for f in pb.LocalizeResponse.DESCRIPTOR.fields}
    assert fields["reasons"] == 10 and fields["evidence"] == 11
    assert pb.LocalizeResponse.DESCRIPTOR.fields_by_name["evidence"].message_type.name == "PoseEvidence"
