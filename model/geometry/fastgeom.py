"""The compiled kernels (model/geometry/_fastgeom.c, _fastcloud.c) and the switch back to numpy.

sampling.py, knn.py and normals.py (FPS, kNN, PCA normals: _fastgeom) and rgbd.py (back-projection:
_fastcloud) call these when the extensions were built and fall back to their own numpy code when they
were not (a machine without a C compiler installs placerec all the same; the extensions are optional
builds) or when PLACEREC_NO_KERNELS=1. Both paths follow one definition of each result (IEEE-754
element-wise arithmetic, fixed tie-breaking, no BLAS), so they give the same FPS levels and kNN tables
on any machine and normals within rounding: tests/geometry/test_fastgeom.py and
test_preprocess_identity.py. kernels_in_use() says which path runs (readiness, startup log, version).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

import numpy as np

_log = logging.getLogger(__name__)


def _load(name: str) -> ModuleType | None:
    """The extension module model.geometry.<name>, or None (logged) when not importable."""
    try:
        module = __import__(f"model.geometry.{name}", fromlist=[name])
    except ImportError as err:
        _log.info("model.geometry.%s not importable (%s): using the numpy code", name, err)
        return None
    return module


# PLACEREC_NO_KERNELS=1 runs the numpy code as on a machine where the extensions were never built.
_NO_KERNELS = os.environ.get("PLACEREC_NO_KERNELS", "").strip() not in ("", "0")
_EXTENSION = None if _NO_KERNELS else _load("_fastgeom")
_CLOUD = None if _NO_KERNELS else _load("_fastcloud")
_numpy_only = False


def kernels_in_use() -> dict[str, bool]:
    """{"_fastgeom": ..., "_fastcloud": ...}: True where that compiled extension is used right now
    (built, importable, not switched off by PLACEREC_NO_KERNELS or numpy_only())."""
    return {"_fastgeom": enabled(), "_fastcloud": cloud_enabled()}


def enabled() -> bool:
    """True when the compiled FPS, kNN and normal kernels are used (built, and not switched off)."""
    return _EXTENSION is not None and not _numpy_only


def cloud_enabled() -> bool:
    """True when the compiled back-projection kernel is used (built, and not switched off)."""
    return _CLOUD is not None and not _numpy_only


@contextmanager
def numpy_only() -> Iterator[None]:
    """Run the numpy implementations inside the block (benchmarks and tests compare both paths).

    Process-wide, not thread-local: meant for benchmarks and tests, not for serving code.
    """
    global _numpy_only
    previous, _numpy_only = _numpy_only, True
    try:
        yield
    finally:
        _numpy_only = previous


def fps(points: np.ndarray, n: int) -> np.ndarray:
    """Indices [n] int64 of farthest point sampling over points [N x 3] float64.

    Same contract and arithmetic as the numpy loop of sampling.farthest_point_sampling (start 0,
    running minimum of ((dx^2 + dy^2) + dz^2), lowest index on ties). Requires enabled().
    """
    out = np.empty(n, dtype=np.int64)
    _EXTENSION.fps(np.ascontiguousarray(points, dtype=np.float64), out)
    return out


def knn(
    query: np.ndarray, reference: np.ndarray, k: int, skip: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest reference [N x 3] points of each query [M x 3]: indices [M x k] int64, squared
    distances [M x k] float64.

    Rows ascend by squared distance ((dx^2 + dy^2) + dz^2), ties by lowest index; skip [M] int64 names
    one reference index per query to leave out (its own point), or None. Requires enabled().
    """
    m = query.shape[0]
    out = np.empty((m, k), dtype=np.int64)
    dist = np.empty((m, k), dtype=np.float64)
    _EXTENSION.knn(
        np.ascontiguousarray(query, dtype=np.float64),
        np.ascontiguousarray(reference, dtype=np.float64),
        k,
        None if skip is None else np.ascontiguousarray(skip, dtype=np.int64),
        out,
        dist,
    )
    return out, dist


def normals(
    points: np.ndarray, centres: np.ndarray, nbr: np.ndarray, viewpoint: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA normals of centres [M x 3] from their neighbours nbr [M x k] in points [N x 3], facing
    viewpoint [3]: (normals [M x 3] float64, unstable [M] bool, cov [M x 3 x 3] float64).

    The closed form of normals.smallest_eigenvectors; rows flagged unstable still need numpy's eigh
    on their cov. Requires enabled().
    """
    m = centres.shape[0]
    out = np.empty((m, 3), dtype=np.float64)
    unstable = np.zeros(m, dtype=np.int8)
    cov = np.empty((m, 3, 3), dtype=np.float64)
    _EXTENSION.normals(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(centres, dtype=np.float64),
        np.ascontiguousarray(nbr, dtype=np.int64),
        np.ascontiguousarray(viewpoint, dtype=np.float64),
        out,
        unstable,
        cov,
    )
    return out, unstable.astype(bool), cov


def backproject(
    depth: np.ndarray,
    stride: int,
    scale: np.float32,
    ray_u: np.ndarray,
    ray_v: np.ndarray,
    bounds: tuple[np.float32, np.float32],
    colour: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """rgbd.depth_to_points's kept points of depth [H x W] uint16 at every stride-th pixel, with
    z = raw / scale in bounds (lo, hi] (float32, lo >= 0), rays ray_u [W] and ray_v [H] float32, and
    colour [H x W x C>=3] uint8 of the same size (or None): (xyz [n x 3] float32, pixels [n x 2] int32
    (u, v), rgb [n x 3] float32 or None). Requires cloud_enabled().
    """
    height, width = depth.shape
    cap = -(-height // stride) * -(-width // stride)
    xyz = np.empty((cap, 3), dtype=np.float32)
    pixels = np.empty((cap, 2), dtype=np.int32)
    rgb = None if colour is None else np.empty((cap, 3), dtype=np.float32)
    n = _CLOUD.backproject(
        np.ascontiguousarray(depth),
        width,
        stride,
        float(scale),
        np.ascontiguousarray(ray_u, dtype=np.float32),
        np.ascontiguousarray(ray_v, dtype=np.float32),
        float(bounds[0]),
        float(bounds[1]),
        None if colour is None else np.ascontiguousarray(colour),
        0 if colour is None else colour.shape[2],
        xyz,
        pixels,
        rgb,
    )
    return xyz[:n].copy(), pixels[:n].copy(), None if rgb is None else rgb[:n].copy()
