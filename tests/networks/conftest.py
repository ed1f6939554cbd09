"""Shared inputs for the network tests: real-looking preprocessed frames (synthetic rooms)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.batch import collate
from model.geometry.preprocess import NetworkInput, preprocess_points


def room_cloud(seed: int, n: int = 30_000) -> tuple[np.ndarray, np.ndarray]:
    """A camera-frame room: back wall, floor, side wall and a box, with coloured patches. xyz, rgb [n x 3]."""
    rng = np.random.default_rng(seed)
    parts = []
    k = n // 4
    u, v = rng.uniform(-2.0, 2.0, k), rng.uniform(-1.5, 1.2, k)
    parts.append(np.stack([u, v, np.full(k, 3.5 + 0.3 * seed)], 1))  # back wall
    u, w = rng.uniform(-2.0, 2.0, k), rng.uniform(0.5, 3.5, k)
    parts.append(np.stack([u, np.full(k, 1.2), w], 1))  # floor
    v, w = rng.uniform(-1.5, 1.2, k), rng.uniform(0.5, 3.5, k)
    parts.append(np.stack([np.full(k, -1.8), v, w], 1))  # side wall
    box = rng.uniform(-0.4, 0.4, (n - 3 * k, 3))
    face = rng.integers(0, 3, n - 3 * k)
    box[np.arange(box.shape[0]), face] = np.sign(box[np.arange(box.shape[0]), face]) * 0.4
    parts.append(box + np.array([0.5 - 0.2 * seed, 0.6, 2.2]))
    xyz = np.concatenate(parts)
    rgb = np.clip(0.5 + 0.4 * np.sin(xyz * (3.0 + seed)), 0.0, 1.0)
    return xyz, rgb


@pytest.fixture(scope="session")
def frames() -> list[NetworkInput]:
    """Two preprocessed frames (3000 points, default pyramid)."""
    return [preprocess_points(*room_cloud(seed)) for seed in (0, 1)]


@pytest.fixture(scope="session")
def batch2(frames: list[NetworkInput]) -> dict[str, torch.Tensor]:
    """Both frames collated (batch 2)."""
    return collate(frames)
