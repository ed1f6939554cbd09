"""Hand-made posed RGB-D frames of flat rectangles (ray-cast with numpy), and a 7-Scenes-layout writer.

The default camera: 160 x 120 pixels, fx = fy = 100, so a wall 3 m ahead fills 4.8 m x 3.6 m (about
96 x 72 voxels of 5 cm). Walls sit at the centre of a voxel layer (z = 3.025) so noise-free depth never
straddles a voxel face.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from model.geometry.frame import Intrinsics, RGBDFrame

K = Intrinsics(fx=100.0, fy=100.0, cx=79.5, cy=59.5)
SHAPE = (120, 160)


@dataclass(frozen=True)
class Rect:
    """A rectangle: centre [3], unit normal [3], in-plane unit axes a, b [3] and half sizes (metres)."""

    centre: tuple[float, float, float]
    normal: tuple[float, float, float]
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    half_a: float = 50.0
    half_b: float = 50.0


def wall_z(z: float, half: float = 50.0) -> Rect:
    """The plane z = const (normal along +z), extending half metres in x and y."""
    return Rect((0.0, 0.0, z), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), half, half)


def pose_at(x: float = 0.0, y: float = 0.0, z: float = 0.0, facing: str = "+z") -> np.ndarray:
    """Camera->world pose at (x, y, z) looking along world +z ("+z", camera axes = world axes) or -z
    (turned 180 degrees about the world y axis)."""
    pose = np.eye(4)
    if facing == "-z":
        pose[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    pose[:3, 3] = (x, y, z)
    return pose


def render_depth(
    pose: np.ndarray, rects: list[Rect], k: Intrinsics = K, shape: tuple[int, int] = SHAPE
) -> np.ndarray:
    """Depth [H x W] float64 metres along the camera z axis of the nearest rectangle hit (0 = none)."""
    height, width = shape
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, dtype=np.float64)], axis=-1)
    rays = rays_cam @ pose[:3, :3].T  # world direction whose camera z component is 1: t = depth
    origin = pose[:3, 3]
    depth = np.full(shape, np.inf)
    for rect in rects:
        c, n = np.array(rect.centre), np.array(rect.normal)
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((c - origin) @ n) / denom
        hit = origin + t[..., None] * rays
        inside = (np.abs((hit - c) @ np.array(rect.a)) <= rect.half_a) & (
            np.abs((hit - c) @ np.array(rect.b)) <= rect.half_b
        )
        ok = np.isfinite(t) & (t > 1e-6) & inside & (t < depth)
        depth[ok] = t[ok]
    depth[~np.isfinite(depth)] = 0.0
    return depth


def make_frame(frame_id: str, pose: np.ndarray, rects: list[Rect], k: Intrinsics = K) -> RGBDFrame:
    """An RGBDFrame with uint16 millimetre depth of the rectangles and a colour gradient."""
    depth = np.rint(render_depth(pose, rects, k) * 1000.0).astype(np.uint16)
    height, width = depth.shape
    color = np.zeros((height, width, 3), dtype=np.uint8)
    color[..., 0] = np.linspace(0, 255, width, dtype=np.uint8)[None, :]
    color[..., 1] = np.linspace(0, 255, height, dtype=np.uint8)[:, None]
    return RGBDFrame(frame_id=frame_id, depth=depth, depth_scale=1000.0, intrinsics=k, color=color, pose=pose)


def write_sevenscenes(root: Path, frames: list[RGBDFrame]) -> Path:
    """A 7-Scenes-layout folder (camera-intrinsics.txt, seq-01/frame-NNNNNN.{depth,color}.png, .pose.txt)."""
    k = frames[0].intrinsics
    root.mkdir(parents=True, exist_ok=True)
    (root / "camera-intrinsics.txt").write_text(f"{k.fx} 0 {k.cx}\n0 {k.fy} {k.cy}\n0 0 1\n")
    seq = root / "seq-01"
    seq.mkdir(exist_ok=True)
    for n, frame in enumerate(frames):
        stem = seq / f"frame-{n:06d}"
        Image.fromarray(frame.depth).save(f"{stem}.depth.png")
        Image.fromarray(frame.color).save(f"{stem}.color.png")
        np.savetxt(f"{stem}.pose.txt", frame.pose, fmt="%.9f")
    return root


def tiny_scene_frames() -> list[RGBDFrame]:
    """Four frames: A (x=0), B (x=2), C (x=4) facing the wall z=3.025, D at x=0 facing the wall z=-3.025.

    Expected coverage (noise-free): c(A->B) = c(B->A) = c(B->C) = c(C->B) = 2.8/4.8 = 0.583,
    c(A->C) = c(C->A) = 0.8/4.8 = 0.167, and 0 between D and the others.
    """
    walls = [wall_z(3.025), wall_z(-3.025)]
    return [
        make_frame("A", pose_at(0.0), walls),
        make_frame("B", pose_at(2.0), walls),
        make_frame("C", pose_at(4.0), walls),
        make_frame("D", pose_at(0.0, facing="-z"), walls),
    ]


@pytest.fixture
def kit():
    """The helpers of this module, as attributes (kit.make_frame(...), kit.wall_z(...), ...)."""

    class _Kit:
        K = K
        Rect = Rect
        wall_z = staticmethod(wall_z)
        pose_at = staticmethod(pose_at)
        render_depth = staticmethod(render_depth)
        make_frame = staticmethod(make_frame)
        write_sevenscenes = staticmethod(write_sevenscenes)
        tiny_scene_frames = staticmethod(tiny_scene_frames)

    return _Kit
