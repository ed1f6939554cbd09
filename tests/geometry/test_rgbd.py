"""depth_to_points: invalid depth dropped, colour sampled at the right pixel, shapes and dtypes."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.errors import GeometryError
from model.geometry.frame import Intrinsics
from model.geometry.rgbd import depth_to_points

K = Intrinsics(fx=100.0, fy=110.0, cx=3.5, cy=2.5)


def test_shapes_dtypes_and_backprojection() -> None:
    depth = np.full((6, 8), 2000, dtype=np.uint16)  # 2 m at depth_scale 1000
    cloud = depth_to_points(depth, 1000.0, K)
    assert cloud.xyz.shape == (48, 3) and cloud.xyz.dtype == np.float32
    assert cloud.rgb.shape == (48, 3) and cloud.rgb.dtype == np.float32 and not cloud.rgb.any()
    assert cloud.pixels.shape == (48, 2) and cloud.pixels.dtype == np.int32
    u, v = cloud.pixels[:, 0], cloud.pixels[:, 1]
    np.testing.assert_allclose(cloud.xyz[:, 0], (u - K.cx) / K.fx * 2.0, rtol=1e-6)
    np.testing.assert_allclose(cloud.xyz[:, 1], (v - K.cy) / K.fy * 2.0, rtol=1e-6)
    np.testing.assert_allclose(cloud.xyz[:, 2], 2.0)


def test_invalid_integer_depth_dropped() -> None:
    depth = np.full((4, 5), 1500, dtype=np.uint16)
    depth[0, 0] = 0  # no measurement
    depth[0, 1] = 65535  # 7-Scenes style sentinel
    depth[1, 1] = 50  # 0.05 m: inside min_range
    depth[2, 2] = 100  # exactly min_range (0.1 m): excluded, the bound is open
    depth[3, 3] = 9000  # 9 m: beyond max_range
    depth[3, 4] = 8000  # exactly max_range: kept, the bound is closed
    cloud = depth_to_points(depth, 1000.0, K, min_range=0.1, max_range=8.0)
    kept = {tuple(p) for p in cloud.pixels.tolist()}
    assert len(kept) == 20 - 5
    for u, v in [(0, 0), (1, 0), (1, 1), (2, 2), (3, 3)]:
        assert (u, v) not in kept
    assert (4, 3) in kept
    assert np.isfinite(cloud.xyz).all()
    assert cloud.xyz[:, 2].min() > 0.1 and cloud.xyz[:, 2].max() <= 8.0


def test_invalid_float_depth_dropped() -> None:
    depth = np.full((3, 3), 1.25, dtype=np.float32)
    depth[0, 0] = np.nan
    depth[1, 1] = np.inf
    depth[2, 2] = -1.0
    cloud = depth_to_points(depth, 1.0, K)
    assert cloud.xyz.shape[0] == 6
    assert np.isfinite(cloud.xyz).all()


def test_colour_of_twice_the_depth_resolution() -> None:
    height, width = 4, 6
    depth = np.full((height, width), 1000, dtype=np.uint16)
    # Colour at 2x, constant over each 2x2 block, so every sane resampling gives the block's colour.
    cv, cu = np.mgrid[0 : 2 * height, 0 : 2 * width]
    colour = np.stack([cu // 2 * 10, cv // 2 * 20, np.full_like(cu, 255)], axis=-1).astype(np.uint8)
    cloud = depth_to_points(depth, 1000.0, K, colour)
    u, v = cloud.pixels[:, 0], cloud.pixels[:, 1]
    expected = np.stack([u * 10, v * 20, np.full_like(u, 255)], axis=1) / 255.0
    np.testing.assert_allclose(cloud.rgb, expected, atol=1e-6)


def test_colour_of_same_resolution_and_stride() -> None:
    depth = np.full((6, 8), 1000, dtype=np.uint16)
    vv, uu = np.mgrid[0:6, 0:8]
    colour = np.stack([uu * 30, vv * 40, uu + vv], axis=-1).astype(np.uint8)
    cloud = depth_to_points(depth, 1000.0, K, colour, stride=2)
    assert cloud.xyz.shape[0] == 12
    u, v = cloud.pixels[:, 0], cloud.pixels[:, 1]
    assert (u % 2 == 0).all() and (v % 2 == 0).all()
    np.testing.assert_allclose(cloud.rgb * 255.0, np.stack([u * 30, v * 40, u + v], axis=1), atol=1e-4)
    np.testing.assert_allclose(cloud.xyz[:, 0], (u - K.cx) / K.fx, rtol=1e-6)


def test_bad_depth_shape_or_scale() -> None:
    with pytest.raises(GeometryError):
        depth_to_points(np.ones((2, 2, 2), np.uint16), 1000.0, K)
    with pytest.raises(GeometryError):
        depth_to_points(np.ones((2, 2), np.uint16), 0.0, K)
