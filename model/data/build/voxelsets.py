"""A frame's oriented world voxel set and what it needs to tell whether it observes another frame's voxels.

A frame's voxels are the 0.05 m world voxels its own depth points fall in (spec 11.1: frames come from
depth, so unlike the authors' frustum crop of a scene mesh, hidden surfaces never count). Each voxel
carries the mean normal of its points, oriented toward the camera: the side of the surface the frame
sees. Besides the voxels, a FrameVoxels keeps a coarse copy of the frame's depth image, its camera
centre and pose, so that another frame's voxels can be tested against what this frame observes
(frameoverlap.py).

Normals come from the depth image itself (cross product of the vectors to the neighbouring samples),
which costs a few vector operations per pixel instead of a kNN search per point: every frame of a
trajectory needs its voxel set for Algorithm 1, not only the keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.data.build.config import OverlapConfig
from model.geometry.errors import InvalidPoseError
from model.geometry.frame import RGBDFrame
from model.geometry.overlap import world_voxel_keys
from model.geometry.preprocess import pixel_stride
from model.geometry.rgbd import depth_to_metres


@dataclass(frozen=True, eq=False)
class FrameVoxels:
    """One posed frame as the overlap tests see it.

    keys: [M] int64 sorted unique world voxel keys (model.geometry.overlap.world_voxel_keys).
    centres: [M x 3] float32 world centroids of the frame's points in each voxel, metres. The centroid,
        not the voxel's geometric centre, is what another frame's depth is tested against: it lies on
        the observed surface, while the geometric centre lies up to 4.3 cm off it, which along a grazing
        ray (a floor seen from afar) is more than any sensible depth tolerance.
    sides: [M x 3] float32 unit world vectors: the mean surface normal in each voxel, facing the camera
        (zeros when OverlapConfig.same_side is off).
    depth: [h x w] float32 metres, the frame's depth sampled every `stride`-th pixel (0 = no depth).
    grid: (fx, fy, cx, cy) of that depth grid: grid pixel (u, v) is image pixel (u * stride, v * stride).
    pose: [4 x 4] float64 camera -> world.
    """

    keys: np.ndarray
    centres: np.ndarray
    sides: np.ndarray
    depth: np.ndarray
    grid: tuple[float, float, float, float]
    pose: np.ndarray

    def __len__(self) -> int:
        return int(self.keys.shape[0])

    @property
    def camera_centre(self) -> np.ndarray:
        """[3] float64 world position of the camera."""
        return self.pose[:3, 3]


def _grid_normals(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, valid: np.ndarray, step: int, max_jump: float
) -> np.ndarray:
    """Normals [n x 3] float32 of the valid samples of a camera-frame point grid, facing the camera.

    x, y, z [h x w] float32: the grid's camera coordinates (planar, so every operation runs over
    contiguous memory); valid [h x w] bool marks samples with depth; n = valid.sum(), in the row-major
    order of x[valid]. Where a sample or one of its 4 neighbours (step samples away) has no depth, or
    the neighbours straddle a depth edge, the normal is the unit vector toward the camera instead (it
    still names the side the frame sees).
    """
    height, width = valid.shape
    points = np.stack([x[valid], y[valid], z[valid]], axis=1)
    normals = -points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-9)
    k = step
    if height <= 2 * k or width <= 2 * k:
        return normals
    rows, cols = slice(k, height - k), slice(k, width - k)
    horizontal = (rows, slice(2 * k, width)), (rows, slice(0, width - 2 * k))
    vertical = (slice(2 * k, height), cols), (slice(0, height - 2 * k), cols)
    du = [c[horizontal[0]] - c[horizontal[1]] for c in (x, y, z)]
    dv = [c[vertical[0]] - c[vertical[1]] for c in (x, y, z)]
    zc = z[rows, cols]
    ok = valid[rows, cols] & valid[horizontal[0]] & valid[horizontal[1]]
    ok &= valid[vertical[0]] & valid[vertical[1]]
    ok &= np.abs(du[2]) <= max_jump * zc
    ok &= np.abs(dv[2]) <= max_jump * zc
    du = [c[ok] for c in du]
    dv = [c[ok] for c in dv]
    cross = np.stack(
        [du[1] * dv[2] - du[2] * dv[1], du[2] * dv[0] - du[0] * dv[2], du[0] * dv[1] - du[1] * dv[0]], axis=1
    )
    length = np.linalg.norm(cross, axis=1)
    good = length > 1e-12
    unit = cross[good] / length[good, None]
    # Orient toward the camera: a visible surface's normal makes an acute angle with the view ray back.
    facing = unit[:, 0] * x[rows, cols][ok][good] + unit[:, 1] * y[rows, cols][ok][good]
    facing += unit[:, 2] * zc[ok][good]
    unit[facing > 0] *= -1.0
    # Where among the valid samples (row-major) the interior samples with a normal sit.
    index = np.cumsum(valid.reshape(-1)).reshape(valid.shape) - 1
    normals[index[rows, cols][ok][good]] = unit
    return normals


def _check_pose(frame: RGBDFrame) -> np.ndarray:
    if frame.pose is None:
        raise InvalidPoseError(f"frame {frame.frame_id} has no pose; voxel sets need camera->world poses")
    pose = np.asarray(frame.pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InvalidPoseError(f"frame {frame.frame_id}: pose must be a finite 4x4 matrix")
    return pose


def frame_voxel_set(frame: RGBDFrame, cfg: OverlapConfig | None = None) -> FrameVoxels:
    """The world voxels frame's valid depth falls in (with camera-facing normals) and its coarse depth.

    Needs frame.pose ([4 x 4] camera->world). Depth outside min_range < z <= max_range is dropped; the
    voxels come from every s-th pixel (s from cfg.max_pixels), the kept depth grid from every s'-th
    (s' from cfg.observe_max_pixels).
    """
    cfg = OverlapConfig() if cfg is None else cfg
    pose = _check_pose(frame)
    height, width = frame.shape
    intr = frame.intrinsics
    metres = depth_to_metres(frame.depth, frame.depth_scale)
    metres[(metres <= cfg.min_range) | (metres > cfg.max_range)] = 0.0
    grid_stride = pixel_stride(height, width, cfg.observe_max_pixels)
    depth_grid = np.ascontiguousarray(metres[::grid_stride, ::grid_stride])
    grid = (intr.fx / grid_stride, intr.fy / grid_stride, intr.cx / grid_stride, intr.cy / grid_stride)

    stride = pixel_stride(height, width, cfg.max_pixels)
    z = np.ascontiguousarray(metres[::stride, ::stride])
    valid = z > 0
    rotation, translation = pose[:3, :3], pose[:3, 3]
    if not valid.any():
        empty = np.empty((0, 3), np.float32)
        return FrameVoxels(np.empty(0, np.int64), empty, empty, depth_grid, grid, pose)
    ray_x = (np.arange(0, width, stride, dtype=np.float32) - np.float32(intr.cx)) / np.float32(intr.fx)
    ray_y = (np.arange(0, height, stride, dtype=np.float32) - np.float32(intr.cy)) / np.float32(intr.fy)
    x = ray_x[None, :] * z
    y = ray_y[:, None] * z
    # Planar per-coordinate arithmetic: (N x 3) @ (3 x 3) goes through BLAS, slow for such thin products.
    cam = [c[valid].astype(np.float64) for c in (x, y, z)]
    world = np.stack(
        [
            rotation[k, 0] * cam[0] + rotation[k, 1] * cam[1] + rotation[k, 2] * cam[2] + translation[k]
            for k in range(3)
        ],
        axis=1,
    )
    keys = world_voxel_keys(world, cfg.voxel)
    unique, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse.reshape(-1)
    size = unique.shape[0]
    counts = np.bincount(inverse, minlength=size).astype(np.float64)
    centroids = np.stack(
        [np.bincount(inverse, weights=world[:, k], minlength=size) for k in range(3)], axis=1
    )
    centroids /= counts[:, None]
    sides = np.zeros((size, 3), dtype=np.float64)
    if cfg.same_side:
        normals = _grid_normals(x, y, z, valid, cfg.normal_step, cfg.max_depth_jump).astype(np.float64)
        for k in range(3):
            world_normal = normals[:, 0] * rotation[k, 0] + normals[:, 1] * rotation[k, 1]
            world_normal += normals[:, 2] * rotation[k, 2]
            sides[:, k] = np.bincount(inverse, weights=world_normal, minlength=size)
        sides /= np.maximum(np.linalg.norm(sides, axis=1, keepdims=True), 1e-12)
    return FrameVoxels(
        keys=unique,
        centres=centroids.astype(np.float32),
        sides=sides.astype(np.float32),
        depth=depth_grid,
        grid=grid,
        pose=pose,
    )
