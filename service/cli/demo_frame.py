"""A deterministic RGB-D frame rendered from an analytic room, so the CLI can run with no dataset at hand."""

from __future__ import annotations

import numpy as np

from model.geometry.frame import Intrinsics, RGBDFrame

_ROOM_MIN = np.array([-2.0, -1.3, -0.5])  # x right, y down, z forward (camera axes), metres
_ROOM_MAX = np.array([2.0, 1.2, 4.0])
_BOX_MIN = np.array([-0.6, 0.4, 1.8])
_BOX_MAX = np.array([0.3, 1.2, 2.6])


def _room_hits(rays: np.ndarray) -> np.ndarray:
    """Distance along each ray [P x 3] to the room's inside walls (the camera is inside the room)."""
    with np.errstate(divide="ignore"):
        bound = np.where(rays > 0, _ROOM_MAX, _ROOM_MIN)
        t = np.where(rays != 0, bound / rays, np.inf)
    return t.min(axis=1)


def _box_hits(rays: np.ndarray) -> np.ndarray:
    """Distance along each ray [P x 3] to the box's outside (slab test); inf where the ray misses."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = _BOX_MIN / rays
        t2 = _BOX_MAX / rays
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((far >= near) & (near > 0), near, np.inf)


def demo_frame(width: int = 640, height: int = 480) -> RGBDFrame:
    """Render the demo room: depth [H x W] uint16 (1/1000 m), colour [H x W x 3] uint8 with checker texture."""
    intrinsics = Intrinsics(
        fx=525.0 * width / 640, fy=525.0 * height / 480, cx=width / 2 - 0.5, cy=height / 2 - 0.5
    )
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack(
        [
            (u - intrinsics.cx) / intrinsics.fx,
            (v - intrinsics.cy) / intrinsics.fy,
            np.ones_like(u, dtype=float),
        ],
        axis=-1,
    ).reshape(-1, 3)
    t = np.minimum(_room_hits(rays), _box_hits(rays))
    hit = rays * t[:, None]
    checker = (np.floor(hit[:, 0] * 4) + np.floor(hit[:, 1] * 4) + np.floor(hit[:, 2] * 4)) % 2
    base = np.array([200, 170, 120]) * (0.6 + 0.4 * checker[:, None])
    colour = np.clip(base * (0.5 + 0.5 * np.abs(hit[:, 2:3]) / 4.0), 0, 255).astype(np.uint8)
    depth = np.round(hit[:, 2] * 1000).astype(np.uint16)
    return RGBDFrame(
        frame_id="demo",
        depth=depth.reshape(height, width),
        depth_scale=1000.0,
        intrinsics=intrinsics,
        color=colour.reshape(height, width, 3),
        pose=np.eye(4),
    )
