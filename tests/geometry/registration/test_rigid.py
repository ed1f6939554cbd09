"""Rigid fits: Kabsch/Umeyama (weighted, reflection-safe), closed-form triple fits, SE(3) helpers."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.errors import GeometryError
from model.geometry.registration import DegenerateRegistrationError, InvalidRegistrationInputError, kabsch
from model.geometry.registration.rigid import (
    pose_error,
    rotation_angle_deg,
    se3_exp,
    transform_points,
    triangle_transforms,
)
from model.geometry.registration.synthetic import random_motion


def test_kabsch_recovers_a_known_motion_exactly() -> None:
    rng = np.random.default_rng(0)
    truth = random_motion(35.0, 0.8, rng)
    src = rng.uniform(-2, 2, size=(50, 3))
    fit = kabsch(src, transform_points(truth, src))
    t_err, r_err = pose_error(fit, truth)
    assert t_err < 1e-9 and r_err < 1e-7


def test_zero_weights_ignore_outliers_and_weights_pull_the_fit() -> None:
    rng = np.random.default_rng(1)
    truth = random_motion(20.0, 0.3, rng)
    src = rng.uniform(-1, 1, size=(40, 3))
    dst = transform_points(truth, src)
    dst[:10] += rng.normal(scale=0.5, size=(10, 3))
    weights = np.r_[np.zeros(10), np.ones(30)]
    assert max(pose_error(kabsch(src, dst, weights), truth)) < 1e-7
    # Unweighted, the corrupted rows spoil the fit.
    assert pose_error(kabsch(src, dst), truth)[0] > 1e-3


def test_a_mirrored_set_still_gives_a_proper_rotation() -> None:
    rng = np.random.default_rng(2)
    src = rng.uniform(-1, 1, size=(20, 3))
    fit = kabsch(src, src * np.array([1.0, 1.0, -1.0]))  # a reflection is not a rigid motion
    assert np.linalg.det(fit[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(fit[:3, :3].T @ fit[:3, :3], np.eye(3), atol=1e-12)


@pytest.mark.parametrize(
    "points",
    [
        np.zeros((2, 3)),  # too few
        np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]]),  # collinear
        np.ones((5, 3)),  # coincident
    ],
)
def test_degenerate_sets_raise_a_typed_error(points: np.ndarray) -> None:
    with pytest.raises(DegenerateRegistrationError) as err:
        kabsch(points, points + 1.0)
    assert isinstance(err.value, GeometryError)


def test_nan_and_bad_shapes_are_invalid_input() -> None:
    good = np.random.default_rng(3).random((5, 3))
    bad = good.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InvalidRegistrationInputError, match="NaN"):
        kabsch(bad, good)
    with pytest.raises(InvalidRegistrationInputError, match="pair up"):
        kabsch(good, good[:4])
    with pytest.raises(InvalidRegistrationInputError, match=r"\[N x 3\]"):
        kabsch(good[:, :2], good[:, :2])
    with pytest.raises(InvalidRegistrationInputError, match="non-negative"):
        kabsch(good, good, -np.ones(5))


def test_triangle_fits_are_exact_for_rigid_triples_and_flag_collinear_ones() -> None:
    rng = np.random.default_rng(4)
    motions = [random_motion(a, 0.5, rng) for a in (5.0, 60.0, 170.0)]
    src = rng.uniform(-1, 1, size=(3, 3, 3))
    src[2] = [[0, 0, 0], [1, 1, 0], [2, 2, 0]]  # collinear triple
    dst = np.stack([transform_points(m, s) for m, s in zip(motions, src, strict=True)])
    rotations, translations, ok = triangle_transforms(src, dst)
    assert ok.tolist() == [True, True, False]
    for h in range(2):
        np.testing.assert_allclose(rotations[h], motions[h][:3, :3], atol=1e-10)
        np.testing.assert_allclose(translations[h], motions[h][:3, 3], atol=1e-10)


def test_rotation_angle_is_accurate_for_tiny_and_large_angles() -> None:
    for deg in (1e-6, 0.05, 90.0, 179.0):
        motion = se3_exp(np.r_[np.radians(deg) * np.array([0.0, 0.6, 0.8]), 0.0, 0.0, 0.0])
        assert rotation_angle_deg(motion[:3, :3]) == pytest.approx(deg, rel=1e-6)
