"""World voxel sets and overlap ratios (spec 6), and the visibility test."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.errors import GeometryError, InvalidPoseError
from model.geometry.frame import Intrinsics
from model.geometry.overlap import (
    coverage,
    frame_voxels,
    intersection_over_max,
    intersection_size,
    iou,
    observed_by,
    shared_view,
    visible_fraction,
    voxel_centres,
    world_voxel_keys,
)

K = Intrinsics(fx=100.0, fy=100.0, cx=49.5, cy=39.5)  # 100 x 80 image


def _pose(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    pose[:3, 3] = t
    return pose


def _wall_points(rng: np.random.Generator, n: int = 20000, half_width: float = 1.0) -> np.ndarray:
    """Camera-frame points of a (2 half_width) m x 1.6 m wall at z = 2 m."""
    return np.column_stack(
        [rng.uniform(-half_width, half_width, n), rng.uniform(-0.8, 0.8, n), np.full(n, 2.0)]
    )


def test_keys_round_trip_and_sort() -> None:
    xyz = np.array([[0.01, 0.02, 0.03], [-0.01, 0.0, 0.0], [10.0, -20.0, 3.3], [-1000.0, 5.0, 0.049]])
    keys = world_voxel_keys(xyz, 0.05)
    centres = voxel_centres(keys, 0.05)
    assert np.all(np.abs(centres - xyz) <= 0.025 + 1e-9)
    assert np.array_equal(world_voxel_keys(centres, 0.05), keys)
    assert keys[0] != keys[1]  # -0.01 and 0.01 are in different cells
    with pytest.raises(GeometryError):
        world_voxel_keys(np.array([[1e6, 0.0, 0.0]]), 0.05)


def test_frame_voxels_are_in_world_coordinates() -> None:
    rng = np.random.default_rng(0)
    world = rng.uniform(-1, 1, size=(5000, 3)) + [0.0, 0.0, 3.0]
    pose = _pose(0.7, (1.0, -0.5, 2.0))
    # The same world points seen from this camera: x_cam = R^T (x_world - t).
    cam = (world - pose[:3, 3]) @ pose[:3, :3]
    keys = frame_voxels(cam, pose)
    assert keys.dtype == np.int64
    assert np.all(keys[1:] > keys[:-1])
    assert np.array_equal(keys, np.unique(world_voxel_keys(world)))
    with pytest.raises(InvalidPoseError):
        frame_voxels(cam, np.full((4, 4), np.nan))
    with pytest.raises(InvalidPoseError):
        frame_voxels(cam, np.eye(3))


def test_ratios() -> None:
    rng = np.random.default_rng(1)
    pose = np.eye(4)
    a = frame_voxels(_wall_points(rng), pose)
    assert coverage(a, a) == 1.0 and iou(a, a) == 1.0 and intersection_over_max(a, a) == 1.0
    far = frame_voxels(_wall_points(rng), _pose(0.0, (10.0, 0.0, 0.0)))
    assert coverage(a, far) == 0.0 and iou(a, far) == 0.0 and intersection_over_max(a, far) == 0.0
    # b = the left half of a: coverage is asymmetric.
    b = a[voxel_centres(a)[:, 0] < 0]
    assert 0.4 < len(b) / len(a) < 0.6
    assert coverage(b, a) == 1.0
    assert coverage(a, b) == pytest.approx(len(b) / len(a))
    assert iou(a, b) == pytest.approx(len(b) / len(a))
    assert intersection_over_max(a, b) == pytest.approx(len(b) / len(a))
    c = np.union1d(b, far)
    assert intersection_size(a, c) == len(b)
    assert iou(a, c) == pytest.approx(len(b) / (len(a) + len(far)))
    assert intersection_over_max(a, c) == pytest.approx(len(b) / max(len(a), len(c)))
    empty = np.empty(0, np.int64)
    assert (
        coverage(empty, a) == 0.0 and iou(empty, empty) == 0.0 and intersection_over_max(empty, empty) == 0.0
    )


def test_ratios_match_set_arithmetic() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        a = np.unique(rng.integers(0, 500, size=rng.integers(0, 300)))
        b = np.unique(rng.integers(0, 500, size=rng.integers(1, 300)))
        sa, sb = set(a.tolist()), set(b.tolist())
        assert intersection_size(a, b) == len(sa & sb)
        if sa:
            assert coverage(a, b) == pytest.approx(len(sa & sb) / len(sa))
        assert iou(a, b) == pytest.approx(len(sa & sb) / len(sa | sb))


def test_unsorted_sets_are_rejected() -> None:
    with pytest.raises(GeometryError):
        coverage(np.array([3, 1, 2]), np.array([1, 2]))
    with pytest.raises(GeometryError):
        iou(np.array([1, 1, 2]), np.array([1, 2]))


def test_observed_by() -> None:
    depth = np.full((80, 100), 2.0, dtype=np.float32)  # a wall at 2 m, frame i at the origin
    depth[:, :10] = 0.0  # no measurement in the left columns
    pose = np.eye(4)
    centres = np.array(
        [
            [0.0, 0.0, 2.03],  # on the wall: observed
            [0.0, 0.0, 3.0],  # behind the wall: occluded
            [0.0, 0.0, 1.0],  # in the free space in front of the wall
            [0.0, 0.0, -2.0],  # behind the camera
            [5.0, 0.0, 2.0],  # outside the image
            [-0.9, 0.0, 2.0],  # projects onto a pixel without depth
            [0.5, 0.3, 1.95],  # on the wall, off-centre: observed
        ]
    )
    mask = observed_by(centres, pose, K, depth, tol=0.1)
    assert mask.tolist() == [True, False, False, False, False, False, True]
    # The same test from a moved camera: world points and pose move together.
    moved = _pose(0.4, (0.3, -0.2, 1.0))
    world = centres @ moved[:3, :3].T + moved[:3, 3]
    assert np.array_equal(observed_by(world, moved, K, depth, tol=0.1), mask)
    depth_nan = depth.copy()
    depth_nan[40, 50] = np.nan
    assert not observed_by(centres[:1], pose, K, depth_nan)[0]


def test_visible_fraction() -> None:
    rng = np.random.default_rng(3)
    pose = np.eye(4)
    keys = frame_voxels(_wall_points(rng, 40000, half_width=2.0), pose)
    # Frame i sees the same wall at 2 m; its 100 x 80 pixel image spans 2 m x 1.6 m of the 4 m x 1.6 m wall.
    depth = np.full((80, 100), 2.0, dtype=np.float32)
    fraction = visible_fraction(keys, pose, K, depth)
    assert fraction == pytest.approx(0.5, abs=0.03)
    assert visible_fraction(frame_voxels(_wall_points(rng), pose), pose, K, depth) == 1.0
    occluder = np.full((80, 100), 1.0, dtype=np.float32)
    assert visible_fraction(keys, pose, K, occluder) == 0.0
    assert visible_fraction(np.empty(0, np.int64), pose, K, depth) == 0.0


def test_shared_view_is_the_share_of_the_query_points_a_frame_holds_points_near() -> None:
    rng = np.random.default_rng(3)
    wall = _wall_points(rng, 3000)  # x in [-1, 1]
    left = wall[wall[:, 0] < 0]
    beside = wall + [0.0, 0.0, 0.02]  # 2 cm off the surface: within one voxel, so it counts
    away = wall + [0.0, 0.0, 0.5]  # half a metre behind: shares nothing
    got = shared_view(wall, [wall, left, beside, away, np.zeros((0, 3))])
    assert got[0] == 1.0 and got[2] == 1.0 and got[3] == 0.0 and got[4] == 0.0
    # Half the wall, plus the query points within one voxel of its edge.
    assert 0.5 <= got[1] < 0.55
    # More frames than one 64-bit mask holds give each frame its own share.
    many = shared_view(wall, [left, away] * 40)
    np.testing.assert_array_equal(many, np.tile([got[1], 0.0], 40))
    assert shared_view(np.zeros((0, 3)), [wall]).tolist() == [0.0]


def test_shared_view_refuses_points_that_are_not_n_by_3() -> None:
    with pytest.raises(GeometryError, match="query_world"):
        shared_view(np.zeros((4, 2)), [np.zeros((3, 3))])
    with pytest.raises(GeometryError, match=r"frames_world\[1\]"):
        shared_view(np.zeros((4, 3)), [np.zeros((3, 3)), np.zeros(3)])
