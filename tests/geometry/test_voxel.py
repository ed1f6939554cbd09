"""Voxel averaging and fixing the point count."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.errors import GeometryError, TooLittleGeometryError
from model.geometry.voxel import (
    count_voxels,
    fix_point_count,
    fixed_count_indices,
    voxel_downsample,
    voxel_keys,
)


def test_voxel_mean_hand_made() -> None:
    xyz = np.array(
        [
            [0.01, 0.01, 0.01],  # voxel (0, 0, 0)
            [0.03, 0.05, 0.07],  # voxel (0, 0, 0)
            [0.15, 0.02, 0.02],  # voxel (1, 0, 0)
            [-0.05, 0.02, 0.02],  # voxel (-1, 0, 0)
            [0.05, 0.09, 0.01],  # voxel (0, 0, 0)
        ],
        dtype=np.float32,
    )
    rgb = np.array([[1, 0, 0], [0, 1, 0], [0.5, 0.5, 0.5], [0, 0, 1], [0, 0, 1]], dtype=np.float32)
    out_xyz, out_rgb = voxel_downsample(xyz, rgb, 0.1)
    assert out_xyz.dtype == np.float32 and out_rgb.dtype == np.float32
    got = {tuple(p.astype(np.float64).round(5).tolist()): c for p, c in zip(out_xyz, out_rgb, strict=True)}
    expected = {
        (0.03, 0.05, 0.03): (1 / 3, 1 / 3, 1 / 3),
        (0.15, 0.02, 0.02): (0.5, 0.5, 0.5),
        (-0.05, 0.02, 0.02): (0.0, 0.0, 1.0),
    }
    assert set(got) == set(expected)
    for key, colour in expected.items():
        np.testing.assert_allclose(got[key], colour, atol=1e-5)


def test_voxel_downsample_matches_reference_and_is_deterministic() -> None:
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-1, 1, size=(5000, 3)).astype(np.float32)
    rgb = rng.uniform(0, 1, size=(5000, 3)).astype(np.float32)
    out_xyz, out_rgb = voxel_downsample(xyz, rgb, 0.25)
    cells = np.floor(xyz.astype(np.float64) / 0.25).astype(np.int64)
    ref = {}
    for c, p, col in zip(map(tuple, cells), xyz, rgb, strict=True):
        ref.setdefault(c, []).append(np.concatenate([p, col]))
    assert out_xyz.shape[0] == len(ref) == count_voxels(xyz, 0.25)
    ref_means = np.array(sorted(np.mean(v, axis=0).round(4).tolist() for v in ref.values()))
    ours = np.array(sorted(np.concatenate([out_xyz, out_rgb], axis=1).round(4).tolist()))
    np.testing.assert_allclose(ours, ref_means, atol=2e-4)
    again = voxel_downsample(xyz, rgb, 0.25)
    assert np.array_equal(again[0], out_xyz) and np.array_equal(again[1], out_rgb)


def test_voxel_keys_distinguish_cells() -> None:
    xyz = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.099], [0.0, 0.0, 0.1], [0.0, 0.1, 0.0], [0.1, 0.0, 0.0]])
    keys = voxel_keys(xyz, 0.1)
    assert keys[0] == keys[1]
    assert len(set(keys[[0, 2, 3, 4]].tolist())) == 4
    with pytest.raises(GeometryError):
        voxel_keys(xyz, 0.0)


def test_empty_cloud() -> None:
    out_xyz, out_rgb = voxel_downsample(np.empty((0, 3), np.float32), np.empty((0, 3), np.float32), 0.1)
    assert out_xyz.shape == (0, 3) and out_rgb.shape == (0, 3)
    assert count_voxels(np.empty((0, 3)), 0.1) == 0


def test_fix_point_count_more() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(5000, 3)).astype(np.float32)
    rgb = rng.uniform(size=(5000, 3)).astype(np.float32)
    out_xyz, out_rgb = fix_point_count(xyz, rgb, 3000, np.random.default_rng(1))
    assert out_xyz.shape == (3000, 3) and out_rgb.shape == (3000, 3)
    assert len(np.unique(out_xyz, axis=0)) == 3000  # without replacement
    idx = fixed_count_indices(5000, 3000, np.random.default_rng(1))
    assert np.array_equal(out_xyz, xyz[idx]) and np.array_equal(out_rgb, rgb[idx])
    assert np.array_equal(idx, fixed_count_indices(5000, 3000, np.random.default_rng(1)))


def test_fix_point_count_fewer_repeats_evenly() -> None:
    xyz = np.arange(1000 * 3, dtype=np.float32).reshape(1000, 3)
    out_xyz, _ = fix_point_count(xyz, xyz.copy(), 3000, np.random.default_rng(0))
    assert out_xyz.shape == (3000, 3)
    assert len(np.unique(out_xyz, axis=0)) == 1000
    idx = fixed_count_indices(1200, 3000, np.random.default_rng(0))
    counts = np.bincount(idx, minlength=1200)
    assert idx.shape == (3000,) and set(counts.tolist()) <= {2, 3}
    exact = fixed_count_indices(3000, 3000, np.random.default_rng(0))
    assert np.array_equal(np.sort(exact), np.arange(3000))


def test_fix_point_count_too_little_geometry() -> None:
    xyz = np.zeros((299, 3), np.float32)
    with pytest.raises(TooLittleGeometryError, match="too little geometry") as info:
        fix_point_count(xyz, xyz, 3000, np.random.default_rng(0), min_points=300)
    assert "299" in str(info.value) and "300" in str(info.value)
    with pytest.raises(TooLittleGeometryError):
        fixed_count_indices(0, 3000, min_points=0)
    assert fix_point_count(xyz, xyz, 3000, min_points=299)[0].shape == (3000, 3)


@pytest.mark.parametrize("extent", [1.0, 4000.0])
def test_dense_grid_and_sorted_keys_agree_with_unique(extent: float) -> None:
    # 1 m at 1 cm is 10^6 cells (occupancy marked in a dense grid); 4 km spans ~10^16 (keys sorted).
    rng = np.random.default_rng(3)
    xyz = rng.uniform(0.0, 1.0, size=(5000, 3)).astype(np.float32)
    xyz[::2] *= np.float32(extent)
    rgb = rng.uniform(size=xyz.shape).astype(np.float32)
    keys = voxel_keys(xyz, 0.01)
    unique, group = np.unique(keys, return_inverse=True)
    assert count_voxels(xyz, 0.01) == unique.shape[0]
    out_xyz, out_rgb = voxel_downsample(xyz, rgb, 0.01)
    counts = np.bincount(group)
    for c in range(3):
        np.testing.assert_array_equal(
            out_xyz[:, c], (np.bincount(group, weights=xyz[:, c]) / counts).astype(np.float32)
        )
        np.testing.assert_array_equal(
            out_rgb[:, c], (np.bincount(group, weights=rgb[:, c]) / counts).astype(np.float32)
        )
