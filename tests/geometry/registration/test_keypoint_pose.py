"""Keypoint verification of retrieved candidates on real TUM frames: the right map frame among decoys gives
the ground-truth pose, another place gives none, and ICP is kept only while it explains the keypoints.

Map frame: fr3/teddy frame 10 (its ground-truth pose as the stored camera -> map pose); query: frame 14
(about 0.13 s later); decoys: fr1/xyz frames (another room). Skipped when ../shared/data is absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from model.geometry.frame import RGBDFrame
from model.geometry.registration.keypoint_pose import (
    KeypointCandidate,
    Verification,
    VerificationConfig,
    verify_candidates,
)
from model.geometry.registration.keypoints import FrameKeypoints, frame_keypoints
from model.geometry.registration.rigid import pose_error

TEDDY = "tum/rgbd_dataset_freiburg3_teddy_first200"
XYZ = "tum/rgbd_dataset_freiburg1_xyz_first10"
MAP_INDEX, QUERY_INDEX, SECOND_MAP_INDEX = 10, 14, 12


@dataclass(frozen=True)
class _Query:
    frame: RGBDFrame
    keypoints: FrameKeypoints
    points: np.ndarray
    normals: np.ndarray

    def verify(
        self, candidates: list[KeypointCandidate], cfg: VerificationConfig | None = None
    ) -> Verification:
        return verify_candidates(
            self.keypoints.xyz, self.keypoints.descriptors, self.points, self.normals, candidates, cfg
        )


def _open(shared_data: Path, folder: str):
    from model.data.sources import open_source

    path = shared_data / folder
    if not path.is_dir():
        pytest.skip(f"{path} not found; set PLACEREC_SHARED_DATA")
    return open_source("tum", path)


def _prepared(frame: RGBDFrame) -> tuple[FrameKeypoints, np.ndarray, np.ndarray]:
    from model.geometry.preprocess import PreprocessConfig, preprocess_frame

    net = preprocess_frame(frame, PreprocessConfig())
    return frame_keypoints(frame), net.xyz, net.normals


def _candidate(frame: RGBDFrame) -> KeypointCandidate:
    kp, points, normals = _prepared(frame)
    return KeypointCandidate(frame.frame_id, kp.xyz, kp.descriptors, points, normals, frame.pose)


@pytest.fixture(scope="module")
def scene(shared_data: Path) -> dict:
    teddy = _open(shared_data, TEDDY)
    xyz = _open(shared_data, XYZ)
    query_frame = teddy[QUERY_INDEX]
    kp, points, normals = _prepared(query_frame)
    return {
        "query": _Query(query_frame, kp, points, normals),
        "right": _candidate(teddy[MAP_INDEX]),
        "second": _candidate(teddy[SECOND_MAP_INDEX]),
        "decoys": [_candidate(xyz[i]) for i in (0, 3, 6, 9)],
    }


def _within(pose: np.ndarray, truth: np.ndarray, metres: float, degrees: float) -> bool:
    t_err, r_err = pose_error(pose, truth)
    return t_err <= metres and r_err <= degrees


@pytest.mark.slow
@pytest.mark.data
def test_the_right_candidate_among_decoys_gives_the_ground_truth_pose(scene: dict) -> None:
    query, right, decoys = scene["query"], scene["right"], scene["decoys"]
    candidates = [decoys[0], decoys[1], right, decoys[2], decoys[3]]
    result = query.verify(candidates)
    assert result.best == 2 and result.failure is None
    assert result.pose is not None and result.query_to_candidate is not None
    assert _within(result.pose, query.frame.pose, 0.05, 5.0), pose_error(result.pose, query.frame.pose)
    # The query -> map pose is the candidate's stored pose chained with query -> candidate.
    np.testing.assert_allclose(result.pose, right.pose @ result.query_to_candidate, atol=1e-9)
    assert result.inliers >= 30 and result.matches >= result.inliers
    assert 0.0 < result.inlier_ratio <= 1.0
    assert np.isfinite(result.icp_fitness) and 0.0 < result.icp_fitness <= 1.0
    assert np.isfinite(result.icp_rmse)
    # Every candidate's matches were counted; the right one has by far the most.
    counts = [o.matches for o in result.per_candidate]
    assert len(counts) == len(candidates)
    assert counts[2] == max(counts) and counts[2] > 5 * max(counts[:2] + counts[3:])
    assert result.agreeing >= 1


@pytest.mark.slow
@pytest.mark.data
def test_only_decoys_give_no_pose_or_very_few_inliers(scene: dict) -> None:
    from model.localization import MIN_INLIERS_FLOOR

    query = scene["query"]
    result = query.verify(scene["decoys"])
    assert result.pose is None or result.inliers < MIN_INLIERS_FLOOR, (result.inliers, result.matches)
    if result.pose is None:
        assert result.best is None and result.failure
        assert np.isnan(result.icp_fitness) and not result.refined


@pytest.mark.data
def test_refine_false_still_gives_the_pose_without_icp_evidence(scene: dict) -> None:
    query, right = scene["query"], scene["right"]
    result = query.verify([right], VerificationConfig(refine=False))
    assert result.best == 0 and result.pose is not None
    assert _within(result.pose, query.frame.pose, 0.05, 5.0), pose_error(result.pose, query.frame.pose)
    assert not result.refined
    assert np.isnan(result.icp_fitness) and np.isnan(result.icp_rmse)
    assert "icp" not in result.timing_ms
    # Same RANSAC (seeded): the hypothesis is that of a refined run, the pose differs only by ICP.
    refined = query.verify([right])
    assert refined.inliers == result.inliers and refined.matches == result.matches


@pytest.mark.data
def test_the_icp_guard_keeps_the_ransac_pose_when_icp_would_move_the_keypoint_inliers(scene: dict) -> None:
    from model.geometry.registration.icp import ICPTarget, icp

    query, right = scene["query"], scene["right"]
    cfg = VerificationConfig()
    ransac_only = query.verify([right], VerificationConfig(refine=False))
    # The stored cloud (not the keypoints) shifted 3 cm along the candidate's optical axis: ICP follows the
    # cloud, away from where the keypoints put the query.
    shifted = KeypointCandidate(
        right.frame_id,
        right.keypoint_xyz,
        right.descriptors,
        (right.points + np.array([0.0, 0.0, 0.03], np.float32)).astype(np.float32),
        right.normals,
        right.pose,
    )
    # The construction does what it says: ICP alone moves the pose by well over the keypoints' accuracy.
    moved = icp(
        query.points,
        ICPTarget(shifted.points, shifted.normals),
        ransac_only.query_to_candidate,
        cfg.icp,
        query_normals=query.normals,
    )
    assert pose_error(moved.transform, ransac_only.query_to_candidate)[0] > 0.015

    result = query.verify([shifted], cfg)
    assert result.pose is not None and not result.refined
    np.testing.assert_allclose(result.query_to_candidate, ransac_only.query_to_candidate, atol=1e-12)
    assert _within(result.pose, query.frame.pose, 0.05, 5.0)
    # ICP still ran and reports its evidence for the decision.
    assert np.isfinite(result.icp_fitness) and "icp" in result.timing_ms


@pytest.mark.data
def test_icp_that_agrees_with_the_keypoints_is_kept(scene: dict) -> None:
    query, right = scene["query"], scene["right"]
    result = query.verify([right])
    assert result.refined
    assert _within(result.pose, query.frame.pose, 0.05, 5.0)


@pytest.mark.data
def test_two_right_candidates_agree(scene: dict) -> None:
    query = scene["query"]
    # Both right candidates get a RANSAC when the leader is never decisive.
    cfg = VerificationConfig(decisive_inliers=1_000_000)
    result = query.verify([scene["right"], scene["second"], scene["decoys"][0]], cfg)
    assert result.best in (0, 1)
    assert result.agreeing == 2
    assert _within(result.pose, query.frame.pose, 0.05, 5.0)


@pytest.mark.data
def test_a_decisive_leader_spares_the_runner_up_its_ransac(scene: dict) -> None:
    query = scene["query"]
    result = query.verify(
        [scene["right"], scene["second"], scene["decoys"][0]], VerificationConfig(decisive_inliers=20)
    )
    assert result.inliers >= 20 and result.agreeing == 1
    assert sum(c.pose is not None for c in result.per_candidate) == 1
    assert _within(result.pose, query.frame.pose, 0.05, 5.0)


@pytest.mark.data
def test_only_the_first_candidates_are_verified(scene: dict) -> None:
    query, right, decoys = scene["query"], scene["right"], scene["decoys"]
    result = query.verify(decoys + [right], VerificationConfig(candidates=4, hypotheses=2))
    assert len(result.per_candidate) == 4
    assert result.pose is None or result.inliers < 12


@pytest.mark.data
def test_too_few_matches_give_no_pose_and_say_why(scene: dict) -> None:
    query, right = scene["query"], scene["right"]
    result = query.verify([right], VerificationConfig(min_matches=10_000))
    assert result.pose is None and result.best is None
    assert result.failure and "match" in result.failure
    assert result.matches == result.per_candidate[0].matches > 0


@pytest.mark.data
def test_no_candidates_or_a_query_without_keypoints_gives_no_pose(scene: dict) -> None:
    query, right = scene["query"], scene["right"]
    none = query.verify([])
    assert none.pose is None and none.best is None and none.failure
    bare = verify_candidates(
        np.zeros((0, 3), np.float32), np.zeros((0, 32), np.uint8), query.points, query.normals, [right]
    )
    assert bare.pose is None and bare.matches == 0 and bare.failure


@pytest.mark.parametrize(
    "kwargs",
    [
        {"candidates": 0},
        {"hypotheses": 0},
        {"candidates": 3, "hypotheses": 4},
        {"min_matches": 2},
        {"keep_refined_within": 0.5},
    ],
)
def test_bad_verification_config_values_raise(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        VerificationConfig(**kwargs)
