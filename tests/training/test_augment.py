"""Training augmentation: the light rigid path keeps cached pyramids; point-set changes re-derive the input."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from model.geometry.preprocess import PreprocessConfig
from model.geometry.pyramid import build_pyramid
from model.training.augment import (
    REAL_FRAMES,
    AugmentConfig,
    augment_frame,
    augment_points,
    augmented_batch,
    collate_augmented,
    safe_coverage,
)

HEAVY = AugmentConfig(
    view_shift_m=0.2,
    view_turn_deg=10.0,
    crop=1.0,
    holes=3.0,
    point_dropout=0.15,
    depth_noise=1.0,
    saturation=0.3,
    contrast=0.3,
)
# Point-set changes only (no rigid rotation, no viewpoint move), so output points are input points.
SUBSET = AugmentConfig(
    max_yaw_deg=0.0, max_roll_deg=0.0, crop=1.0, crop_min_area=0.6, holes=2.0, point_dropout=0.1
)


def _wall_points(count: int = 3000, seed: int = 0) -> np.ndarray:
    """[count x 9] network-like points: a wall 3 m ahead and a floor, on a 3 cm grid (no two share a
    1 cm voxel), normals towards the camera, random colours."""
    g = np.arange(-1.5, 1.5, 0.03)
    wx, wy = np.meshgrid(g, np.arange(-1.0, 0.8, 0.03))
    wall = np.stack([wx.ravel(), wy.ravel(), np.full(wx.size, 3.0)], axis=1)
    fx, fz = np.meshgrid(g, np.arange(1.0, 3.0, 0.03))
    floor = np.stack([fx.ravel(), np.full(fx.size, 0.8), fz.ravel()], axis=1)
    normals = np.concatenate(
        [np.tile([0.0, 0.0, -1.0], (len(wall), 1)), np.tile([0.0, -1.0, 0.0], (len(floor), 1))]
    )
    xyz = np.concatenate([wall, floor])
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(xyz), count, replace=False)
    rgb = rng.uniform(0.1, 0.9, (count, 3))
    return np.concatenate([xyz[pick], normals[pick], rgb], axis=1).astype(np.float32)


def test_defaults_keep_the_light_augmentation_and_the_cached_pyramid() -> None:
    cfg = AugmentConfig()
    assert not cfg.changes_point_set and not AugmentConfig(enabled=False, crop=1.0).changes_point_set
    points = _wall_points()
    out = augment_frame(points, cfg, np.random.default_rng(4))
    assert out.tables is None and out.kept == 1.0
    np.testing.assert_array_equal(out.points, augment_points(points, cfg, np.random.default_rng(4)))


def test_point_set_changes_give_a_valid_consistent_network_input() -> None:
    pre = PreprocessConfig()
    points = _wall_points()
    for seed in range(3):
        out = augment_frame(points, HEAVY, np.random.default_rng(seed), pre)
        assert out.points.shape == (pre.num_points, 9) and out.points.dtype == np.float32
        assert np.isfinite(out.points).all()
        np.testing.assert_allclose(np.linalg.norm(out.points[:, 3:6], axis=1), 1.0, atol=1e-4)
        assert out.points[:, 6:9].min() >= 0.0 and out.points[:, 6:9].max() <= 1.0
        assert HEAVY.min_keep <= out.kept < 1.0
        # The tables are the pyramid of the returned points, as preprocessing builds it.
        pyr = build_pyramid(np.ascontiguousarray(out.points[:, 0:3]), pre.pyramid)
        for s in range(len(pre.pyramid.sizes)):
            np.testing.assert_array_equal(out.tables[f"idx_{s + 1}"], pyr.absolute[s + 1])
            np.testing.assert_array_equal(out.tables[f"edges_{s}"], pyr.edges[s])
            np.testing.assert_array_equal(out.tables[f"self_edges_{s}"], pyr.self_edges[s])


def test_augmentation_is_deterministic_per_seed() -> None:
    points = _wall_points()
    a = augment_frame(points, HEAVY, np.random.default_rng(9))
    b = augment_frame(points, HEAVY, np.random.default_rng(9))
    c = augment_frame(points, HEAVY, np.random.default_rng(10))
    np.testing.assert_array_equal(a.points, b.points)
    for key in a.tables:
        np.testing.assert_array_equal(a.tables[key], b.tables[key])
    assert not np.array_equal(a.points, c.points)


def test_crops_and_dropout_keep_only_points_of_the_valid_region() -> None:
    points = _wall_points()
    source = {tuple(p) for p in np.round(points[:, 0:3], 5)}
    ang = points[:, 0:2] / points[:, 2:3]
    lo, hi = ang.min(axis=0), ang.max(axis=0)
    for seed in range(4):
        out = augment_frame(points, SUBSET, np.random.default_rng(seed))
        xyz = out.points[:, 0:3]
        assert {tuple(p) for p in np.round(xyz, 5)} <= source  # no new points, only fewer
        a = xyz[:, 0:2] / xyz[:, 2:3]
        assert (a >= lo - 1e-6).all() and (a <= hi + 1e-6).all()
        distinct = len(np.unique(xyz, axis=0))
        assert SUBSET.min_keep * len(points) <= distinct < len(points)
        # A crop is a rectangle: its angular span is narrower than the frame's on some axis.
        assert ((a.max(axis=0) - a.min(axis=0)) < 0.999 * (hi - lo)).any()


def test_depth_noise_follows_the_measured_real_noise() -> None:
    points = _wall_points()
    wall = np.isclose(points[:, 2], 3.0)
    cfg = AugmentConfig(max_yaw_deg=0.0, max_roll_deg=0.0, depth_noise=1.0)
    out = augment_frame(
        points[wall][:2000], cfg, np.random.default_rng(3), PreprocessConfig(num_points=2000, min_points=300)
    )
    # Points move along their rays, so the wall's depth z = 3 m gets exactly the axial noise.
    sigma = 0.0009 + 0.00125 * (3.0 - 0.4) ** 2  # noise.py's fitted sigma(3 m), 9.35 mm
    assert abs(np.std(out.points[:, 2] - 3.0) - sigma) < 0.15 * sigma
    assert abs(np.mean(out.points[:, 2] - 3.0)) < 0.1 * sigma


def test_point_set_share_sends_the_other_frames_down_the_light_path() -> None:
    points = _wall_points()
    cfg = AugmentConfig(point_dropout=0.1, point_set_share=0.3)
    light = [augment_frame(points, cfg, np.random.default_rng(s)).tables is None for s in range(40)]
    assert 0.45 < np.mean(light) < 0.9  # about 70 % light
    assert not AugmentConfig(point_dropout=0.1, point_set_share=0.0).changes_point_set


def test_min_keep_bounds_the_overlap_a_positive_can_lose() -> None:
    assert safe_coverage(0.7, 0.2) == pytest.approx(0.44)
    points = _wall_points()
    harsh = AugmentConfig(crop=1.0, crop_min_area=0.2, holes=6.0, point_dropout=0.3, min_keep=0.6)
    for seed in range(5):
        assert augment_frame(points, harsh, np.random.default_rng(seed)).kept >= 0.6


@pytest.mark.slow
def test_collate_augmented_mixes_cached_and_rederived_tables(tiny_dataset: Path, tmp_path: Path) -> None:
    from model.data.build.config import SPLITS
    from model.training.frame_table import DatasetSelection, FrameTable

    pre = PreprocessConfig()
    table = FrameTable.load([DatasetSelection(tiny_dataset, SPLITS)], pre.pyramid, tmp_path, log=False)
    frames = [0, 1]
    light = augment_frame(table.network_points(0), AugmentConfig(), np.random.default_rng(0), pre)
    heavy = augment_frame(table.network_points(1), HEAVY, np.random.default_rng(0), pre)
    batch = collate_augmented(table, frames, [light, heavy])
    cached = table.batch(frames)
    np.testing.assert_array_equal(batch["points"][0], light.points)
    np.testing.assert_array_equal(batch["points"][1], heavy.points)
    for key in heavy.tables:
        np.testing.assert_array_equal(batch[key][0], cached[key][0])
        np.testing.assert_array_equal(batch[key][1], heavy.tables[key])
    assert not np.array_equal(batch["edges_0"][1], cached["edges_0"][1])


def _tiny_table(tiny_dataset: Path, cache: Path, pre: PreprocessConfig):  # -> FrameTable
    from model.data.build.config import SPLITS
    from model.training.frame_table import DatasetSelection, FrameTable

    return FrameTable.load([DatasetSelection(tiny_dataset, SPLITS)], pre.pyramid, cache, log=False)


def test_the_default_training_batch_is_the_light_path_draw_for_draw(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    pre = PreprocessConfig()
    table = _tiny_table(tiny_dataset, tmp_path, pre)
    frames = [0, 3, 7, 11, 20, 41, 59]
    cfg = AugmentConfig()
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    batch = augmented_batch(table, frames, cfg, rng_a, pre)
    before = table.batch(frames, [augment_points(table.network_points(f), cfg, rng_b) for f in frames])
    assert batch.keys() == before.keys()
    for key in batch:
        np.testing.assert_array_equal(batch[key], before[key], err_msg=key)
    # The same number of draws: the generator is left where the old path left it.
    assert rng_a.random() == rng_b.random()


def test_the_real_frame_preset_changes_the_training_batch(tiny_dataset: Path, tmp_path: Path) -> None:
    pre = PreprocessConfig()
    table = _tiny_table(tiny_dataset, tmp_path, pre)
    frames = list(range(0, 60, 3))
    light = augmented_batch(table, frames, AugmentConfig(), np.random.default_rng(2), pre)
    real = augmented_batch(table, frames, REAL_FRAMES, np.random.default_rng(2), pre)
    cached = table.batch(frames)
    assert {k: v.shape for k, v in real.items()} == {k: v.shape for k, v in light.items()}
    rederived = [
        i for i in range(len(frames)) if not np.array_equal(real["edges_0"][i], cached["edges_0"][i])
    ]
    # point_set_share 0.3 of 20 frames: some, not all, get a new point set and their own pyramid.
    assert 0 < len(rederived) < len(frames), rederived
    for i in rederived:
        assert not np.array_equal(real["points"][i], light["points"][i])
        assert set(np.unique(real["idx_1"][i])) <= set(range(pre.num_points))
    every = augmented_batch(
        table, frames[:4], replace(REAL_FRAMES, point_set_share=1.0), np.random.default_rng(2), pre
    )
    for i in range(4):
        assert not np.array_equal(every["edges_0"][i], cached["edges_0"][i])
