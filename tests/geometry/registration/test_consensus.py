"""Pose agreement and combination across candidates."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.registration import ConsensusConfig, InvalidRegistrationInputError, combine_poses
from model.geometry.registration.consensus import mean_pose, pose_agreement
from model.geometry.registration.rigid import pose_error, se3_exp
from model.geometry.registration.synthetic import random_motion


def test_agreement_uses_both_tolerances() -> None:
    base = random_motion(30.0, 1.0, np.random.default_rng(0))
    near = base @ se3_exp(np.r_[np.radians(5.0), 0, 0, 0.05, 0, 0])
    turned = base @ se3_exp(np.r_[np.radians(15.0), 0, 0, 0, 0, 0])
    shifted = base.copy()
    shifted[:3, 3] += [0.0, 0.2, 0.0]
    agree = pose_agreement(np.stack([base, near, turned, shifted]), ConsensusConfig(0.1, 10.0))
    assert agree[0].tolist() == [True, True, False, False]
    assert (agree == agree.T).all()


def test_the_majority_wins_and_is_averaged() -> None:
    rng = np.random.default_rng(1)
    truth = random_motion(40.0, 2.0, rng)
    jitter = [
        truth @ se3_exp(np.r_[rng.normal(scale=0.01, size=3), rng.normal(scale=0.01, size=3)])
        for _ in range(3)
    ]
    outlier = random_motion(90.0, 3.0, rng)
    # The outlier is the most confident single pose, but three agreeing ones outweigh it.
    result = combine_poses(np.stack([outlier, *jitter]), [0.9, 0.5, 0.5, 0.5])
    assert result.members.tolist() == [1, 2, 3] and result.agreeing == 2
    t_err, r_err = pose_error(result.pose, truth)
    assert t_err < 0.02 and r_err < 1.5
    assert result.confidence == pytest.approx(1 - 0.5**3)


def test_mean_pose_of_identical_poses_is_that_pose() -> None:
    pose = random_motion(70.0, 1.0, np.random.default_rng(2))
    np.testing.assert_allclose(mean_pose(np.stack([pose, pose]), np.array([0.2, 0.8])), pose, atol=1e-12)


def test_bad_input_raises() -> None:
    with pytest.raises(InvalidRegistrationInputError):
        combine_poses(np.zeros((0, 4, 4)), [])
    with pytest.raises(InvalidRegistrationInputError, match=r"\[0, 1\]"):
        combine_poses(np.eye(4)[None], [1.5])
