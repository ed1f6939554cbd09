"""The geometric baseline: Kabsch recovers a motion; RANSAC inliers separate the same place from another."""

from __future__ import annotations

import numpy as np

from model.evaluation.geometric import GeometricConfig, GeometricReranker, kabsch


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_kabsch_recovers_a_rigid_motion() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    rot, t = _rotation(rng), np.array([0.3, -1.0, 2.0])
    r_est, t_est = kabsch(src, src @ rot.T + t)
    np.testing.assert_allclose(r_est, rot, atol=1e-9)
    np.testing.assert_allclose(t_est, t, atol=1e-9)


def _room(rng: np.random.Generator, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """Points on three walls and a box (planes give FPFH something to describe) with their normals."""
    pts, nrm = [], []
    for axis in range(3):
        p = rng.uniform(0, 2, size=(n // 4, 3))
        p[:, axis] = 0.0
        pts.append(p)
        nrm.append(np.tile(np.eye(3)[axis], (n // 4, 1)))
    box = rng.uniform(0.6, 1.0, size=(n // 4, 3))
    face = rng.integers(0, 3, size=n // 4)
    box[np.arange(n // 4), face] = 1.0
    pts.append(box)
    nrm.append(np.eye(3)[face])
    return np.concatenate(pts), np.concatenate(nrm)


def test_same_place_scores_more_inliers_than_another_place() -> None:
    rng = np.random.default_rng(1)
    xyz, normals = _room(rng)
    rot = _rotation(np.random.default_rng(2))
    moved = xyz @ rot.T + np.array([0.2, 0.1, -0.3])
    other = rng.uniform(0, 2, size=xyz.shape)
    other_normals = rng.normal(size=xyz.shape)
    other_normals /= np.linalg.norm(other_normals, axis=1, keepdims=True)
    reranker = GeometricReranker(GeometricConfig(iterations=300))
    query = reranker.features(0, xyz, normals)
    same = reranker.score(query, reranker.features(1, moved, normals @ rot.T))
    different = reranker.score(query, reranker.features(2, other, other_normals))
    assert same > 3 * max(different, 1.0)
