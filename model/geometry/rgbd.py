"""Depth image -> coloured points in camera coordinates (the first step of every frame's preprocessing)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from model.geometry import fastgeom
from model.geometry.errors import GeometryError
from model.geometry.frame import Intrinsics

# 7-Scenes and some sensors mark invalid depth with the largest uint16 value.
INVALID_DEPTH_SENTINEL = 65535


@dataclass(frozen=True)
class CameraPoints:
    """Valid depth pixels back-projected into the camera frame.

    xyz: [N x 3] float32 metres, camera coordinates (x right, y down, z forward).
    rgb: [N x 3] float32 in [0, 1] (zeros when the frame has no colour).
    pixels: [N x 2] int32 (u, v) of each point in the depth image.
    """

    xyz: np.ndarray
    rgb: np.ndarray
    pixels: np.ndarray


@lru_cache(maxsize=16)
def _normalised_rays(height: int, width: int, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (x/z, y/z) ratios [H x W] float32 each; cached because every frame of a camera shares them."""
    u = (np.arange(width, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(height, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    return np.broadcast_to(u[None, :], (height, width)), np.broadcast_to(v[:, None], (height, width))


def depth_to_metres(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """depth [H x W] raw units -> [H x W] float32 metres, with every invalid pixel set to 0.

    Invalid: 0, the 65535 sentinel of uint16 sensors, NaN and infinities.
    """
    if depth.ndim != 2:
        raise GeometryError(f"depth must be a 2-D image, got shape {depth.shape}")
    if not np.isfinite(depth_scale) or depth_scale <= 0:
        raise GeometryError(
            f"depth_scale must be a positive number of depth units per metre, got {depth_scale}"
        )
    raw = depth
    if np.issubdtype(raw.dtype, np.integer):
        invalid = (raw == 0) | (raw == INVALID_DEPTH_SENTINEL)
        metres = raw.astype(np.float32) / np.float32(depth_scale)
        metres[invalid] = 0.0
        return metres
    metres = raw.astype(np.float32) / np.float32(depth_scale)
    metres[~np.isfinite(metres)] = 0.0
    return metres


def sample_colour(color: np.ndarray, pixels: np.ndarray, depth_shape: tuple[int, int]) -> np.ndarray:
    """Colour at depth pixels: color [h x w x 3] uint8, pixels [N x 2] (u, v) in the depth image -> [N x 3] float32.

    When colour and depth resolutions differ, the colour image is resized to the depth image's size
    (nearest neighbour at pixel centres), which is exact for registered sensors of another resolution.
    """
    if color.ndim != 3 or color.shape[2] < 3:
        raise GeometryError(f"colour must be an [h x w x 3] image, got shape {color.shape}")
    height, width = depth_shape
    ch, cw = color.shape[:2]
    cu = pixels[:, 0]
    cv = pixels[:, 1]
    if (ch, cw) != (height, width):
        cu = np.minimum(((cu + 0.5) * (cw / width)).astype(np.int32), cw - 1)
        cv = np.minimum(((cv + 0.5) * (ch / height)).astype(np.int32), ch - 1)
    rgb = color[cv, cu, :3]
    scale = 1.0 / 255.0 if color.dtype == np.uint8 else 1.0 / 65535.0 if color.dtype == np.uint16 else 1.0
    return rgb.astype(np.float32) * np.float32(scale)


def depth_to_points(
    depth: np.ndarray,
    depth_scale: float,
    intrinsics: Intrinsics,
    color: np.ndarray | None = None,
    *,
    min_range: float = 0.1,
    max_range: float = 8.0,
    stride: int = 1,
) -> CameraPoints:
    """Back-project a depth image into coloured camera-frame points.

    depth [H x W] raw units (metres = depth / depth_scale); color [h x w x 3] or None.
    Keeps pixels with min_range < z <= max_range (metres); drops 0, 65535, NaN and inf.
    stride > 1 keeps every stride-th pixel in both directions (a cheap pre-filter before voxelisation).
    Returns CameraPoints with xyz [N x 3] float32, rgb [N x 3] float32 in [0,1], pixels [N x 2] int32.
    """
    if depth.ndim != 2:
        raise GeometryError(f"depth must be a 2-D image, got shape {depth.shape}")
    height, width = depth.shape
    compiled = _compiled_points(depth, depth_scale, intrinsics, color, min_range, max_range, stride)
    if compiled is None:
        xyz, pixels = _numpy_points(depth, depth_scale, intrinsics, min_range, max_range, stride)
        rgb = None
    else:
        xyz, pixels, rgb = compiled
    if rgb is None:
        rgb = np.zeros_like(xyz) if color is None else sample_colour(color, pixels, (height, width))
    return CameraPoints(xyz=xyz, rgb=rgb, pixels=pixels)


def _numpy_points(
    depth: np.ndarray,
    depth_scale: float,
    intrinsics: Intrinsics,
    min_range: float,
    max_range: float,
    stride: int,
) -> tuple[np.ndarray, np.ndarray]:
    """depth_to_points's xyz [N x 3] float32 and pixels [N x 2] int32, in numpy."""
    height, width = depth.shape
    # Subsample the raw image before converting it: every later step is per pixel, so this is the same
    # result for stride^2 times less work.
    metres = depth_to_metres(depth[::stride, ::stride] if stride > 1 else depth, depth_scale)
    ray_x, ray_y = _normalised_rays(height, width, intrinsics)
    # One row / column of the ray grids is enough: x/z depends on u only, y/z on v only.
    ray_u = ray_x[0, ::stride]
    ray_v = ray_y[::stride, 0]
    valid = (metres > min_range) & (metres <= max_range)
    vs, us = np.nonzero(valid)
    z = metres[vs, us]
    xyz = np.empty((z.shape[0], 3), dtype=np.float32)
    np.multiply(ray_u[us], z, out=xyz[:, 0])
    np.multiply(ray_v[vs], z, out=xyz[:, 1])
    xyz[:, 2] = z
    pixels = np.stack([us * stride, vs * stride], axis=1).astype(np.int32)
    return xyz, pixels


def _compiled_points(
    depth: np.ndarray,
    depth_scale: float,
    intrinsics: Intrinsics,
    color: np.ndarray | None,
    min_range: float,
    max_range: float,
    stride: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """(xyz, pixels, rgb) by the compiled kernel for what it reproduces exactly (uint16 depth, a range
    starting at >= 0), rgb None unless the colour is uint8 of the depth's size (depth_to_points samples
    any other); None when the kernel does not apply and numpy computes the points."""
    if not (
        fastgeom.cloud_enabled()
        and depth.dtype == np.uint16
        and isinstance(stride, int)
        and stride >= 1
        and min_range >= 0
        and np.isfinite(depth_scale)
        and depth_scale > 0
    ):
        return None
    height, width = depth.shape
    same_colour = (
        color is not None
        and color.dtype == np.uint8
        and color.ndim == 3
        and color.shape[:2] == (height, width)
        and color.shape[2] >= 3
    )
    ray_x, ray_y = _normalised_rays(height, width, intrinsics)
    return fastgeom.backproject(
        depth,
        stride,
        np.float32(depth_scale),
        ray_x[0],
        ray_y[:, 0],
        (np.float32(min_range), np.float32(max_range)),
        color if same_colour else None,
    )
