"""The whole pose pipeline: a synthetic pair with a known motion is recovered to 1 mm / 0.1 degrees."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from model.geometry.pose import rigid_inverse
from model.geometry.registration import (
    ICPTarget,
    InvalidRegistrationInputError,
    PoseConfig,
    combine_estimates,
    estimate_pose,
    estimate_poses,
)
from model.geometry.registration.rigid import pose_error
from model.geometry.registration.synthetic import make_pair, random_motion


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_known_motion_recovered_to_a_millimetre_with_half_the_pairs_wrong(seed: int) -> None:
    pair = make_pair(outlier_ratio=0.5, rotation_deg=25.0, translation=0.3, seed=seed)
    est = estimate_pose(pair.query, pair.candidate)
    assert est.success, est.failure
    t_err, r_err = pose_error(est.query_to_candidate, pair.query_to_candidate)
    assert t_err < 1e-3 and r_err < 0.1
    assert est.T_query_to_candidate is est.query_to_candidate
    # The chained map pose is the candidate's stored pose times the relative motion.
    np.testing.assert_allclose(est.pose, pair.candidate.pose @ pair.query_to_candidate, atol=1e-3)
    assert est.correspondences == 100 and est.inliers >= int(pair.inlier.sum())
    assert est.fitness > 0.85 and est.rmse < 1e-3 and est.confidence > 0.95
    assert set(est.timing_ms) == {"match", "ransac", "icp"}


def test_noisy_points_and_centres_give_bounded_errors() -> None:
    pair = make_pair(outlier_ratio=0.5, point_noise=0.005, centre_noise=0.03, seed=3)
    est = estimate_pose(pair.query, pair.candidate)
    assert est.success, est.failure
    t_err, r_err = pose_error(est.query_to_candidate, pair.query_to_candidate)
    # 5 mm depth noise on 800 points over planes of ~2 m: the fit averages it down to millimetres.
    assert t_err < 5e-3 and r_err < 0.3
    assert 0.003 < est.rmse < 0.008  # the point noise shows in the point-to-plane residual


def test_a_precomputed_similarity_and_a_cached_target_give_the_same_pose() -> None:
    pair = make_pair(seed=4)
    plain = estimate_pose(pair.query, pair.candidate)
    q = pair.query.centre_features.astype(np.float32)
    c = pair.candidate.centre_features.astype(np.float32)
    sim = (q / np.linalg.norm(q, axis=1, keepdims=True)) @ (c / np.linalg.norm(c, axis=1, keepdims=True)).T
    target = ICPTarget(pair.candidate.points, pair.candidate.normals)
    bare = replace(pair.candidate, centre_features=None, points=None, normals=None)
    other = estimate_pose(replace(pair.query, centre_features=None), bare, similarity=sim, target=target)
    np.testing.assert_allclose(other.query_to_candidate, plain.query_to_candidate, atol=1e-9)


def test_fewer_than_three_pairs_is_an_explicit_failure() -> None:
    pair = make_pair(num_centres=2, outlier_ratio=0.0, seed=5)
    est = estimate_pose(pair.query, pair.candidate)
    assert not est.success and est.pose is None and est.confidence == 0.0
    assert "at least 3" in est.failure and est.correspondences == 2


def test_collinear_centres_are_an_explicit_failure() -> None:
    pair = make_pair(seed=6)
    line = np.outer(np.linspace(0.5, 2.0, 100), [0.2, 0.1, 1.0]).astype(np.float32)
    est = estimate_pose(replace(pair.query, centre_xyz=line), replace(pair.candidate, centre_xyz=line + 0.1))
    assert not est.success and "collinear" in est.failure


def test_an_unrelated_candidate_fails_or_is_not_confident() -> None:
    pair, other = make_pair(seed=7), make_pair(seed=8)
    # The features do not match (another frame's centres), so RANSAC finds no consensus.
    est = estimate_pose(pair.query, other.candidate)
    assert not est.success or est.confidence < 0.2


def test_malformed_input_raises() -> None:
    pair = make_pair(seed=9)
    bad_points = pair.query.points.copy()
    bad_points[0, 0] = np.nan
    with pytest.raises(InvalidRegistrationInputError, match="NaN"):
        estimate_pose(replace(pair.query, points=bad_points), pair.candidate)
    with pytest.raises(InvalidRegistrationInputError, match="candidate pose"):
        estimate_pose(pair.query, replace(pair.candidate, pose=np.diag([1.0, 1.0, 2.0, 1.0])))
    with pytest.raises(InvalidRegistrationInputError, match="no points"):
        estimate_pose(replace(pair.query, points=None), pair.candidate)


def _seen_from_elsewhere(frame, motion: np.ndarray):
    """The same stored geometry expressed in another camera (motion: this camera -> the other one)."""
    rot, shift = motion[:3, :3].astype(np.float32), motion[:3, 3].astype(np.float32)
    return replace(
        frame,
        centre_xyz=frame.centre_xyz @ rot.T + shift,
        points=frame.points @ rot.T + shift,
        normals=frame.normals @ rot.T,
        pose=frame.pose @ rigid_inverse(motion),
    )


def test_several_candidates_that_agree_form_the_consensus() -> None:
    pair = make_pair(seed=10)
    truth_map = pair.candidate.pose @ pair.query_to_candidate
    # A second stored frame of the same place, 20 cm and 10 degrees away: its pose agrees.
    second = _seen_from_elsewhere(pair.candidate, random_motion(10.0, 0.2, np.random.default_rng(0)))
    # A frame whose stored pose is wrong by a metre: its estimate succeeds but disagrees.
    wrong = replace(
        pair.candidate, pose=pair.candidate.pose @ random_motion(20.0, 1.0, np.random.default_rng(1))
    )
    estimates = estimate_poses(pair.query, [wrong, pair.candidate, second], PoseConfig())
    assert all(e.success for e in estimates)
    assert max(pose_error(estimates[2].pose, truth_map)) < 1e-3
    result = combine_estimates(estimates)
    assert result is not None and result.members.tolist() == [1, 2] and result.agreeing == 1
    assert max(pose_error(result.pose, truth_map)) < 1e-3
    assert result.confidence >= max(e.confidence for e in estimates)
    failed = estimate_pose(
        pair.query,
        replace(
            pair.candidate,
            centre_xyz=pair.candidate.centre_xyz[:0],
            centre_features=pair.candidate.centre_features[:0],
        ),
    )
    assert not failed.success and combine_estimates([failed]) is None


def test_the_same_input_gives_the_same_estimate() -> None:
    pair = make_pair(outlier_ratio=0.6, point_noise=0.004, centre_noise=0.02, seed=11)
    a, b = estimate_pose(pair.query, pair.candidate), estimate_pose(pair.query, pair.candidate)
    np.testing.assert_array_equal(a.query_to_candidate, b.query_to_candidate)
    assert (a.inliers, a.fitness, a.rmse, a.ransac_iterations) == (
        b.inliers,
        b.fitness,
        b.rmse,
        b.ransac_iterations,
    )
