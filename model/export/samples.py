"""Deterministic synthetic frames to trace and check the exported graphs with (no data set needed)."""

from __future__ import annotations

import numpy as np

from model.geometry.preprocess import NetworkInput, PreprocessConfig, preprocess_points
from model.geometry.pyramid import TableWidths


def room_cloud(seed: int, n: int = 30_000) -> tuple[np.ndarray, np.ndarray]:
    """A camera-frame corner of a room (back wall, floor, side wall, a box) with smooth colours.

    Returns xyz [n x 3] metres (OpenCV camera axes, z forward) and rgb [n x 3] in [0, 1]; seed moves the
    walls and the box, so two seeds give two different but overlapping views.
    """
    rng = np.random.default_rng(seed)
    k = n // 4
    u, v = rng.uniform(-2.0, 2.0, k), rng.uniform(-1.5, 1.2, k)
    back = np.stack([u, v, np.full(k, 3.5 + 0.3 * seed)], 1)
    u, w = rng.uniform(-2.0, 2.0, k), rng.uniform(0.5, 3.5, k)
    floor = np.stack([u, np.full(k, 1.2), w], 1)
    v, w = rng.uniform(-1.5, 1.2, k), rng.uniform(0.5, 3.5, k)
    side = np.stack([np.full(k, -1.8), v, w], 1)
    box = rng.uniform(-0.4, 0.4, (n - 3 * k, 3))
    face = rng.integers(0, 3, box.shape[0])
    rows = np.arange(box.shape[0])
    box[rows, face] = np.sign(box[rows, face]) * 0.4
    box += np.array([0.5 - 0.2 * seed, 0.6, 2.2])
    xyz = np.concatenate([back, floor, side, box])
    rgb = np.clip(0.5 + 0.4 * np.sin(xyz * (3.0 + seed)), 0.0, 1.0)
    return xyz.astype(np.float32), rgb.astype(np.float32)


def sample_inputs(
    cfg: PreprocessConfig, count: int = 2, seed: int = 0, widths: TableWidths | None = None
) -> list[NetworkInput]:
    """`count` preprocessed synthetic frames (room_cloud of seeds seed, seed+1, ...), kNN tables `widths`
    wide (default: full)."""
    return [preprocess_points(*room_cloud(seed + i), cfg=cfg, widths=widths) for i in range(count)]
