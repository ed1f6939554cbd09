"""Voxel sets and coverage of hand-made frames: self, facing away, subsets, and the thin wall."""

from __future__ import annotations

import numpy as np
import pytest

from model.data.build.config import OverlapConfig
from model.data.build.frameoverlap import coverage, coverage_matrix, intersection_over_max, iou
from model.data.build.voxelsets import frame_voxel_set

METHODS = [OverlapConfig(), OverlapConfig(method="voxels")]


def test_voxel_set_of_a_wall_holds_its_footprint_with_normals_facing_the_camera(kit) -> None:
    voxels = frame_voxel_set(kit.make_frame("a", kit.pose_at(), [kit.wall_z(3.025)]))
    # 4.8 m x 3.6 m at 5 cm: 96 x 72 voxels, plus at most one partial row/column on each side.
    assert 96 * 72 <= len(voxels) <= 98 * 74
    assert np.all(voxels.keys[1:] > voxels.keys[:-1])
    # The wall's normal faces back at the camera; samples on the image border have no neighbours on one
    # side and use the direction to the camera instead, which still faces it.
    frontal = np.all(np.abs(voxels.sides - [0.0, 0.0, -1.0]) < 1e-3, axis=1)
    assert frontal.mean() > 0.95
    assert np.all(np.einsum("ij,ij->i", voxels.sides, -voxels.centres) > 0)
    assert np.allclose(voxels.centres[:, 2], 3.025, atol=1e-3)  # centroids lie on the surface


@pytest.mark.parametrize("cfg", METHODS, ids=lambda c: c.method)
def test_coverage_of_a_frame_with_itself_is_one(kit, cfg: OverlapConfig) -> None:
    a = frame_voxel_set(kit.make_frame("a", kit.pose_at(0.3, -0.2), [kit.wall_z(3.025)]), cfg)
    assert coverage(a, a, cfg) == pytest.approx(1.0, abs=1e-3)
    assert iou(a, a, cfg) == pytest.approx(1.0, abs=1e-3)
    assert np.diag(coverage_matrix([a, a], cfg)).tolist() == [1.0, 1.0]


@pytest.mark.parametrize("cfg", METHODS, ids=lambda c: c.method)
def test_frames_facing_away_from_each_other_do_not_overlap(kit, cfg: OverlapConfig) -> None:
    walls = [kit.wall_z(3.025), kit.wall_z(-3.025)]
    front = frame_voxel_set(kit.make_frame("f", kit.pose_at(), walls), cfg)
    back = frame_voxel_set(kit.make_frame("b", kit.pose_at(facing="-z"), walls), cfg)
    assert len(front) > 5000 and len(back) > 5000
    assert coverage(front, back, cfg) == 0.0
    assert coverage(back, front, cfg) == 0.0
    assert iou(front, back, cfg) == 0.0


@pytest.mark.parametrize("cfg", METHODS, ids=lambda c: c.method)
def test_coverage_is_asymmetric_when_one_frame_sees_a_subset_of_the_other(kit, cfg: OverlapConfig) -> None:
    wall = [kit.wall_z(3.025)]
    far = frame_voxel_set(kit.make_frame("far", kit.pose_at(0.0, 0.0, 0.0), wall), cfg)
    near = frame_voxel_set(kit.make_frame("near", kit.pose_at(0.0, 0.0, 1.525), wall), cfg)
    # near sees 2.4 m x 1.8 m of the wall, all inside far's 4.8 m x 3.6 m: a quarter of it.
    assert coverage(near, far, cfg) == pytest.approx(1.0, abs=0.01)
    assert coverage(far, near, cfg) == pytest.approx(0.25, abs=0.02)
    cov = coverage_matrix([far, near], cfg)
    assert cov[1, 0] == pytest.approx(1.0, abs=0.01) and cov[0, 1] == pytest.approx(0.25, abs=0.02)


@pytest.mark.parametrize("method", ["observed", "voxels"])
def test_cameras_on_opposite_sides_of_a_thin_wall_do_not_overlap(kit, method: str) -> None:
    # A 1 cm wall: its two faces lie in the same 5 cm voxel layer (3.00-3.05 m).
    wall = [kit.wall_z(3.005, half=2.0), kit.wall_z(3.015, half=2.0)]
    front = kit.make_frame("front", kit.pose_at(0.0, 0.0, 0.0), wall)  # sees the face at 3.005
    back = kit.make_frame("back", kit.pose_at(0.0, 0.0, 6.02, facing="-z"), wall)  # sees the face at 3.015
    assert front.depth[60, 80] == 3005 and back.depth[60, 80] == 3005

    naive = OverlapConfig(method=method, same_side=False)
    a, b = frame_voxel_set(front, naive), frame_voxel_set(back, naive)
    assert coverage(a, b, naive) > 0.9  # what a test without sides would believe

    sided = OverlapConfig(method=method)
    a, b = frame_voxel_set(front, sided), frame_voxel_set(back, sided)
    assert np.array_equal(a.keys, b.keys)  # the very same voxels ...
    assert coverage(a, b, sided) == 0.0  # ... seen from opposite sides
    assert coverage(b, a, sided) == 0.0
    assert iou(a, b, sided) == 0.0 and intersection_over_max(a, b, sided) == 0.0


def test_observed_overlap_ignores_what_the_other_frame_cannot_see(kit) -> None:
    # A screen between B and the wall hides the wall's left half from B; A sees all of it. Keys of a's
    # hidden voxels are not in b's set, and the observed test agrees: B's depth there is the screen.
    wall = kit.wall_z(3.025)
    screen = kit.Rect((-1.2, 0.0, 2.025), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 1.2, 3.0)
    a = frame_voxel_set(kit.make_frame("a", kit.pose_at(), [wall]))
    b = frame_voxel_set(kit.make_frame("b", kit.pose_at(), [wall, screen]))
    assert 0.4 < coverage(a, b) < 0.6


def test_coverage_matrix_on_a_subset_of_voxels_agrees_with_all_of_them(kit) -> None:
    wall = [kit.wall_z(3.025)]
    frames = [
        frame_voxel_set(kit.make_frame(str(k), kit.pose_at(0.7 * k, 0.0, 0.4 * k), wall)) for k in range(4)
    ]
    full = coverage_matrix(frames, OverlapConfig(coverage_max_voxels=0))
    sampled = coverage_matrix(frames, OverlapConfig(coverage_max_voxels=500))
    exact = np.array([[coverage(a, b) if a is not b else 1.0 for b in frames] for a in frames])
    assert np.allclose(full, exact, atol=1e-6)
    assert np.abs(sampled - full).max() < 0.03
