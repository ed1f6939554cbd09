"""Point-to-plane ICP: convergence from perturbed starts, robustness to outlier points, fitness, failures."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.registration import (
    DegenerateRegistrationError,
    ICPConfig,
    ICPTarget,
    InvalidRegistrationInputError,
    icp,
)
from model.geometry.registration.rigid import pose_error
from model.geometry.registration.synthetic import make_pair, random_motion


@pytest.fixture(scope="module")
def pair():
    return make_pair(seed=5)


def _start(truth: np.ndarray, deg: float, metres: float, seed: int) -> np.ndarray:
    return random_motion(deg, metres, np.random.default_rng(seed)) @ truth


@pytest.mark.parametrize("kernel", ["tukey", "huber", "none"])
def test_converges_from_a_perturbed_start(pair, kernel: str) -> None:
    target = ICPTarget(pair.candidate.points, pair.candidate.normals)
    result = icp(
        pair.query.points,
        target,
        _start(pair.query_to_candidate, 5.0, 0.08, seed=1),
        ICPConfig(kernel=kernel, max_iterations=40),
        query_normals=pair.query.normals,
    )
    t_err, r_err = pose_error(result.transform, pair.query_to_candidate)
    assert t_err < 1e-3 and r_err < 0.1
    assert result.converged and result.fitness > 0.85 and result.rmse < 1e-3


def test_without_query_normals_it_still_converges_to_a_millimetre(pair) -> None:
    target = ICPTarget(pair.candidate.points, pair.candidate.normals)
    result = icp(pair.query.points, target, _start(pair.query_to_candidate, 3.0, 0.05, seed=2))
    assert pose_error(result.transform, pair.query_to_candidate)[0] < 1e-3


def test_tukey_weights_ignore_outlier_points(pair) -> None:
    rng = np.random.default_rng(3)
    points = pair.query.points.copy()
    corrupt = rng.choice(len(points), size=len(points) // 3, replace=False)
    # Points pushed 2-4 cm off their surface: within the gate, so only the robust kernel rejects them.
    points[corrupt] += rng.choice([-1.0, 1.0], size=(len(corrupt), 1)) * rng.uniform(
        0.02, 0.04, size=(len(corrupt), 3)
    )
    target = ICPTarget(pair.candidate.points, pair.candidate.normals)
    start = _start(pair.query_to_candidate, 2.0, 0.03, seed=4)
    robust = icp(points, target, start, ICPConfig(kernel="tukey", kernel_scale=0.01, max_iterations=40))
    plain = icp(points, target, start, ICPConfig(kernel="none", max_iterations=40))
    robust_err = pose_error(robust.transform, pair.query_to_candidate)[0]
    assert robust_err < 2e-3
    assert robust_err < pose_error(plain.transform, pair.query_to_candidate)[0]


def test_fitness_measures_the_overlap(pair) -> None:
    target = ICPTarget(pair.candidate.points, pair.candidate.normals)
    full = icp(pair.query.points, target, pair.query_to_candidate)
    # Move a quarter of the query points 1 m away from any surface: they lose their neighbours.
    points = pair.query.points.copy()
    points[: len(points) // 4] += np.array([0.0, 0.0, 5.0], dtype=np.float32)
    part = icp(points, target, pair.query_to_candidate, ICPConfig(max_points=3000))
    assert part.fitness == pytest.approx(0.75 * full.fitness, abs=0.03)


def test_normals_are_estimated_when_missing(pair) -> None:
    target = ICPTarget(pair.candidate.points)
    # PCA normals of a plane are exact up to sign, and face the camera at the origin.
    facing = np.einsum("ni,ni->n", target.normals, -target.points)
    assert (facing >= -1e-6).all()
    result = icp(pair.query.points, target, _start(pair.query_to_candidate, 3.0, 0.05, seed=5))
    assert pose_error(result.transform, pair.query_to_candidate)[0] < 5e-3


def test_no_overlap_fails_with_a_typed_error_and_bad_input_is_rejected(pair) -> None:
    target = ICPTarget(pair.candidate.points, pair.candidate.normals)
    far = pair.query.points + np.float32(10.0)
    with pytest.raises(DegenerateRegistrationError, match="too little overlap"):
        icp(far, target)
    with pytest.raises(InvalidRegistrationInputError, match="unit"):
        ICPTarget(pair.candidate.points, pair.candidate.normals * 2)
    with pytest.raises(InvalidRegistrationInputError, match="rigid"):
        icp(pair.query.points, target, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(InvalidRegistrationInputError, match="normals"):
        icp(pair.query.points, target, query_normals=pair.query.normals[:10])
