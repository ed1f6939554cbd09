"""Surface normals by PCA over nearest neighbours, oriented toward the camera."""

from __future__ import annotations

import numpy as np

from model.geometry import fastgeom
from model.geometry.errors import GeometryError
from model.geometry.knn import nearest


def smallest_eigenvectors(cov: np.ndarray) -> np.ndarray:
    """Unit eigenvectors [N x 3] float64 of the smallest eigenvalue of symmetric cov [N x 3 x 3].

    Closed form (the trigonometric solution of the characteristic cubic, then the longest cross
    product of two rows of cov - lambda I), about 4x faster than np.linalg.eigh on 3x3 batches. Rows
    where that is ill-conditioned (the two smallest eigenvalues nearly equal, e.g. points on a line,
    where any perpendicular direction is as good) fall back to eigh.
    """
    a, b, c = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    d, e, f = cov[:, 0, 1], cov[:, 1, 2], cov[:, 0, 2]
    mean = (a + b + c) / 3.0
    off = d * d + e * e + f * f
    spread = np.sqrt(((a - mean) ** 2 + (b - mean) ** 2 + (c - mean) ** 2 + 2.0 * off) / 6.0)
    safe = np.where(spread > 0, spread, 1.0)
    b00, b11, b22 = (a - mean) / safe, (b - mean) / safe, (c - mean) / safe
    b01, b12, b02 = d / safe, e / safe, f / safe
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    angle = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    smallest = mean + 2.0 * spread * np.cos(angle + 2.0 * np.pi / 3.0)
    rows = cov - smallest[:, None, None] * np.eye(3)
    crosses = np.stack(
        [
            np.cross(rows[:, 0], rows[:, 1]),
            np.cross(rows[:, 0], rows[:, 2]),
            np.cross(rows[:, 1], rows[:, 2]),
        ],
        axis=1,
    )
    sq_norms = np.einsum("nci,nci->nc", crosses, crosses)
    best = sq_norms.argmax(axis=1)
    pick = np.arange(cov.shape[0])
    vectors = crosses[pick, best]
    best_sq = sq_norms[pick, best]
    # The cross product's length is ~ (lambda_1 - lambda_0)(lambda_2 - lambda_0); relative to the scale
    # of cov, a tiny value means the smallest eigenvalue is (nearly) repeated.
    scale = np.maximum(np.abs(cov).max(axis=(1, 2)), np.finfo(np.float64).tiny)
    unstable = best_sq <= (1e-4 * scale * scale) ** 2
    vectors /= np.sqrt(np.where(unstable, 1.0, best_sq))[:, None]
    if unstable.any():
        vectors[unstable] = np.linalg.eigh(cov[unstable])[1][:, :, 0]
    return vectors


def estimate_normals(
    xyz: np.ndarray,
    k: int = 20,
    viewpoint: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    at: np.ndarray | None = None,
) -> np.ndarray:
    """Unit normals [M x 3] float32 of the points xyz[at] (at [M] int indices; all N points when None).

    xyz [N x 3] metres. Neighbourhoods always come from the whole of xyz, so a point's normal does not
    depend on which other points are asked for.

    The normal of a point is the direction of least variance of its k nearest neighbours (itself
    included; fewer when the cloud is smaller), flipped so that it faces viewpoint [3] (the camera
    centre, i.e. the origin for camera-frame points): n . (viewpoint - p) >= 0. The authors' normals are
    unoriented, which makes the network's viewpoint-invariant coordinates sign-ambiguous; a camera
    always sees the front of a surface, so facing it is the one orientation every frame can agree on.
    """
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise GeometryError(f"xyz must be [N x 3], got shape {xyz.shape}")
    if k < 3:
        raise GeometryError(f"a plane needs at least 3 neighbours, got k={k}")
    n = xyz.shape[0]
    if n == 0:
        return np.empty((0, 3), dtype=np.float32)
    points = xyz.astype(np.float64)
    centres = points if at is None else points[np.asarray(at, dtype=np.int64)]
    k = min(k, n)
    # Itself included; (distance, index) order makes a tied k-th neighbour the same one on every path.
    nbr = nearest(centres, points, k)[0]
    view = np.asarray(viewpoint, dtype=np.float64)
    if fastgeom.enabled():
        normals, unstable, cov = fastgeom.normals(points, centres, nbr, view)
        if unstable.any():  # nearly repeated smallest eigenvalue: as smallest_eigenvectors does
            fallback = np.linalg.eigh(cov[unstable])[1][:, :, 0]
            facing = np.einsum("ni,ni->n", fallback, view[None, :] - centres[unstable]) < 0
            fallback[facing] *= -1.0
            normals[unstable] = fallback
        return normals.astype(np.float32)
    # Axis-major patches [3 x M x k]: the six products then run over contiguous rows, which beats a
    # batched [M x k x 3] matmul (3x3 results are too small for BLAS to pay off).
    patches = np.ascontiguousarray(points.T)[:, nbr.reshape(centres.shape[0], k)]
    patches -= patches.mean(axis=2, keepdims=True)
    cov = np.empty((centres.shape[0], 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = np.einsum("nk,nk->n", patches[i], patches[j])
            cov[:, j, i] = cov[:, i, j]
    normals = smallest_eigenvectors(cov)
    to_view = view[None, :] - centres
    flip = np.einsum("ni,ni->n", normals, to_view) < 0
    normals[flip] *= -1.0
    return normals.astype(np.float32)
