"""PCA normals: planes give the plane normal, oriented toward the camera; the closed-form eigen solver."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.errors import GeometryError
from model.geometry.normals import estimate_normals, smallest_eigenvectors


def _plane(normal: np.ndarray, offset: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points on the plane normal . x = offset, spread over about 2 m x 2 m."""
    normal = normal / np.linalg.norm(normal)
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    st = rng.uniform(-1, 1, size=(n, 2))
    return (offset * normal + st[:, :1] * a + st[:, 1:] * b).astype(np.float32)


@pytest.mark.parametrize("normal", [(0.0, 0.0, 1.0), (0.0, -1.0, 0.2), (0.3, 0.4, -1.0), (1.0, 0.0, 0.1)])
def test_plane_normals_face_the_camera(normal: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(0)
    n_vec = np.asarray(normal, dtype=np.float64)
    n_vec /= np.linalg.norm(n_vec)
    # Put the plane 2 m from the camera on the side n_vec points to, so the camera is behind -n_vec.
    xyz = _plane(n_vec, 2.0, 800, rng)
    normals = estimate_normals(xyz, k=20)
    assert normals.shape == (800, 3) and normals.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    # +-plane normal ...
    np.testing.assert_allclose(np.abs(normals @ n_vec), 1.0, atol=1e-4)
    # ... and facing the camera at the origin: n . (0 - p) >= 0.
    assert (np.einsum("ni,ni->n", normals, -xyz) > 0).all()
    np.testing.assert_allclose(normals @ n_vec, -1.0, atol=1e-4)


def test_viewpoint_and_subset() -> None:
    rng = np.random.default_rng(1)
    xyz = _plane(np.array([0.0, 0.0, 1.0]), 1.0, 500, rng)
    away = estimate_normals(xyz, k=16, viewpoint=(0.0, 0.0, 5.0))
    assert (away[:, 2] > 0.999).all()
    at = np.array([3, 7, 7, 100])
    assert np.array_equal(estimate_normals(xyz, k=16, at=at), estimate_normals(xyz, k=16)[at])


def test_noisy_box_corner_is_stable() -> None:
    rng = np.random.default_rng(2)
    floor = _plane(np.array([0.0, -1.0, 0.0]), -1.0, 2000, rng)  # y = 1 (OpenCV y points down)
    floor += rng.normal(scale=0.002, size=floor.shape).astype(np.float32)
    floor[:, 2] += 3.0
    normals = estimate_normals(floor, k=20)
    assert np.median(np.abs(normals[:, 1])) > 0.99
    assert (normals[:, 1] < 0).mean() > 0.99  # toward the camera, i.e. up (-y)


def test_smallest_eigenvectors_match_eigh() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(500, 20, 3)) * rng.uniform(0.01, 1.0, size=(500, 1, 3))
    cov = np.einsum("nki,nkj->nij", x, x)
    # Degenerate cases: rank one (a line), isotropic (all equal), zero.
    cov[0] = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    cov[1] = np.eye(3)
    cov[2] = 0.0
    ours = smallest_eigenvectors(cov)
    values, vectors = np.linalg.eigh(cov)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=1), 1.0, atol=1e-9)
    # Each is an eigenvector of the smallest eigenvalue: |C v| = lambda_min.
    residual = np.linalg.norm(np.einsum("nij,nj->ni", cov, ours) - values[:, :1] * ours, axis=1)
    assert residual.max() < 1e-8 * max(1.0, np.abs(cov).max())
    separated = (values[:, 1] - values[:, 0]) > 1e-3 * values[:, 2]
    np.testing.assert_allclose(
        np.abs(np.einsum("ni,ni->n", ours, vectors[:, :, 0]))[separated], 1.0, atol=1e-7
    )


def test_bad_input() -> None:
    with pytest.raises(GeometryError):
        estimate_normals(np.zeros((10, 2)))
    with pytest.raises(GeometryError):
        estimate_normals(np.zeros((10, 3)), k=2)
    assert estimate_normals(np.zeros((0, 3))).shape == (0, 3)
