"""Pose maths: quaternions, axis-angle, rigidity checks, inversion and trajectory interpolation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from model.geometry.errors import GeometryError, InvalidPoseError
from model.geometry.pose import (
    axis_angle_to_matrix,
    check_rigid,
    interpolate_pose,
    is_rigid,
    make_pose,
    matrix_to_quaternion,
    pose_from_tum,
    pose_to_tum,
    quaternion_to_matrix,
    rigid_inverse,
    slerp,
)


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_quaternion_round_trip_on_random_rotations() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        rotation = quaternion_to_matrix(q)
        assert is_rigid(make_pose(rotation, np.zeros(3)), tol=1e-9)
        back = matrix_to_quaternion(rotation)
        assert np.allclose(back, q if q[3] >= 0 else -q, atol=1e-9)
        assert np.allclose(quaternion_to_matrix(back), rotation, atol=1e-12)


def test_quaternion_order_is_tum_xyzw() -> None:
    half = math.sqrt(0.5)
    assert np.allclose(quaternion_to_matrix(np.array([0.0, 0.0, half, half])), _rot_z(math.pi / 2))
    assert np.allclose(quaternion_to_matrix(np.array([0.0, 0.0, 0.0, 2.0])), np.eye(3))  # normalised


def test_matrix_to_quaternion_handles_180_degree_rotations() -> None:
    for rotation in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(rotation)), rotation, atol=1e-12)


def test_pose_from_tum_and_back() -> None:
    t = np.array([1.3357, 0.6698, 1.6180])
    q = np.array([0.6504, 0.6012, -0.3056, -0.3496])
    pose = pose_from_tum(t, q)
    assert pose.shape == (4, 4) and pose.dtype == np.float64
    assert np.allclose(pose[:3, 3], t) and np.allclose(pose[3], [0, 0, 0, 1])
    t2, q2 = pose_to_tum(pose)
    assert np.allclose(t2, t) and np.allclose(q2, -q / np.linalg.norm(q))  # qw made positive


@pytest.mark.parametrize("bad", [np.zeros(4), np.array([np.nan, 0, 0, 1.0]), np.ones(3)])
def test_bad_quaternions_raise(bad: np.ndarray) -> None:
    with pytest.raises(InvalidPoseError):
        quaternion_to_matrix(bad)


def test_axis_angle() -> None:
    assert np.allclose(axis_angle_to_matrix(np.array([0.0, 0.0, math.pi / 2])), _rot_z(math.pi / 2))
    assert np.allclose(axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    small = axis_angle_to_matrix(np.array([1e-9, 0.0, 0.0]))
    assert is_rigid(make_pose(small, np.zeros(3)), tol=1e-12)
    rotvec = np.array([0.3, -0.2, 0.9])
    angle = np.linalg.norm(rotvec)
    rotation = axis_angle_to_matrix(rotvec)
    assert np.allclose(rotation @ rotvec, rotvec)  # the axis is fixed
    assert math.isclose(math.acos((np.trace(rotation) - 1) / 2), angle, rel_tol=1e-9)


def test_rigid_inverse_single_and_batched() -> None:
    pose = make_pose(axis_angle_to_matrix(np.array([0.2, 0.4, -0.1])), np.array([1.0, -2.0, 0.5]))
    assert np.allclose(rigid_inverse(pose) @ pose, np.eye(4), atol=1e-12)
    batch = np.stack([pose, np.eye(4)])
    inverse = rigid_inverse(batch)
    assert inverse.shape == (2, 4, 4)
    assert np.allclose(inverse[0], np.linalg.inv(pose)) and np.allclose(inverse[1], np.eye(4))


def test_check_rigid_accepts_rigid_and_returns_float64() -> None:
    pose = make_pose(_rot_z(0.3), np.array([1.0, 2.0, 3.0])).astype(np.float32)
    out = check_rigid(pose)
    assert out.dtype == np.float64 and np.allclose(out, pose)


@pytest.mark.parametrize(
    ("label", "matrix", "reason"),
    [
        ("scaled", make_pose(1.01 * _rot_z(0.3), np.ones(3)), "determinant"),
        ("uniformly scaled", make_pose(2.0 * np.eye(3), np.zeros(3)), "determinant"),
        (
            "sheared",
            make_pose(np.array([[1.0, 0.05, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3)),
            "orthonormal",
        ),
        ("reflected", make_pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3)), "determinant"),
        ("nan", np.where(np.eye(4) == 1, np.nan, 0.0), "NaN"),
        ("inf", np.full((4, 4), -np.inf), "NaN or infinite"),
        ("bottom row", np.vstack([np.eye(4)[:3], [0.0, 0.0, 0.1, 1.0]]), "bottom row"),
        ("shape", np.eye(3), "4 x 4"),
    ],
)
def test_check_rigid_rejects(label: str, matrix: np.ndarray, reason: str) -> None:
    assert not is_rigid(matrix)
    with pytest.raises(InvalidPoseError, match=reason) as info:
        check_rigid(matrix, name="my pose")
    assert "my pose" in str(info.value), label


def test_slerp_midpoint_and_shortest_arc() -> None:
    q0 = matrix_to_quaternion(_rot_z(0.0))
    q1 = matrix_to_quaternion(_rot_z(math.pi / 2))
    assert np.allclose(quaternion_to_matrix(slerp(q0, q1, 0.5)), _rot_z(math.pi / 4))
    assert np.allclose(quaternion_to_matrix(slerp(q0, -q1, 0.5)), _rot_z(math.pi / 4))  # q and -q alike
    assert np.allclose(slerp(q0, q1, 0.0), q0) and np.allclose(slerp(q0, q1, 1.0), q1)


def _trajectory() -> tuple[np.ndarray, np.ndarray]:
    times = np.array([0.0, 1.0, 2.0, 10.0])
    poses = np.stack(
        [
            make_pose(_rot_z(0.0), [0.0, 0.0, 0.0]),
            make_pose(_rot_z(math.pi / 2), [2.0, 0.0, 0.0]),
            make_pose(_rot_z(math.pi / 2), [2.0, 4.0, 0.0]),
            make_pose(_rot_z(0.0), [0.0, 0.0, 0.0]),
        ]
    )
    return times, poses


def test_interpolation_midpoint() -> None:
    times, poses = _trajectory()
    mid = interpolate_pose(times, poses, 0.5)
    assert mid is not None
    assert np.allclose(mid[:3, :3], _rot_z(math.pi / 4)) and np.allclose(mid[:3, 3], [1.0, 0.0, 0.0])
    quarter = interpolate_pose(times, poses, 1.25)
    assert np.allclose(quarter[:3, 3], [2.0, 1.0, 0.0]) and np.allclose(quarter[:3, :3], _rot_z(math.pi / 2))
    assert check_rigid(mid) is not None


def test_interpolation_exact_samples_and_limits() -> None:
    times, poses = _trajectory()
    assert np.allclose(interpolate_pose(times, poses, 2.0), poses[2])
    assert np.allclose(interpolate_pose(times, poses, 0.0, max_gap=0.1), poses[0])  # exact: no bracket needed
    assert interpolate_pose(times, poses, -0.5) is None
    assert interpolate_pose(times, poses, 10.5) is None
    assert interpolate_pose(times, poses, 5.0, max_gap=2.0) is None  # 8 s bracket
    assert interpolate_pose(times, poses, 5.0) is not None
    assert interpolate_pose(times, poses, 0.5, max_dt=0.4) is None  # nearest sample 0.5 s away
    with pytest.raises(GeometryError, match="outside"):
        interpolate_pose(times, poses, 11.0, strict=True)
    with pytest.raises(GeometryError, match="max_gap"):
        interpolate_pose(times, poses, 5.0, max_gap=2.0, strict=True)
