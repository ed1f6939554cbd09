"""The compiled kernels against the numpy path: identical FPS levels and kNN tables (both follow one
definition: element-wise IEEE arithmetic, lowest index on ties), normals within 1e-5, identical points.

Run both ways: as is (compiled where built) and with PLACEREC_NO_KERNELS=1 (the numpy path only, as on
a machine without a compiler), where the comparisons skip and the rest must still pass.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

from model.geometry import fastgeom
from model.geometry.knn import knn_table
from model.geometry.normals import estimate_normals
from model.geometry.pyramid import build_pyramid
from model.geometry.sampling import farthest_point_sampling

compiled = pytest.mark.skipif(
    not fastgeom.enabled(),
    reason="model.geometry._fastgeom is not in use (not built, or PLACEREC_NO_KERNELS=1)",
)


def _cloud(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 3)) * [1.5, 1.0, 0.4] + [0.0, 0.0, 2.5]).astype(np.float32).astype(np.float64)


def _lattice_with_repeats(seed: int) -> np.ndarray:
    """Points on a 5 cm grid (many exactly equal distances), a third of them repeated (exact ties)."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(12), np.arange(10), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    xyz = grid * 0.05 + [0.0, 0.0, 2.0]
    return xyz[rng.permutation(np.concatenate([np.arange(len(xyz)), rng.choice(len(xyz), 120)]))]


def _brute_knn(query: np.ndarray, reference: np.ndarray, k: int, skip: np.ndarray | None) -> np.ndarray:
    """k nearest by (squared distance, index), the distance as ((dx^2 + dy^2) + dz^2) like the kernel."""
    diff = query[:, None, :] - reference[None, :, :]
    dist = (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]) + diff[..., 2] * diff[..., 2]
    if skip is not None:
        dist[np.arange(len(query)), skip] = np.inf
    index = np.broadcast_to(np.arange(reference.shape[0]), dist.shape)
    return np.stack([np.lexsort((index[i], dist[i]))[:k] for i in range(len(query))])


def test_numpy_only_switches_off_and_restores() -> None:
    before = fastgeom.enabled(), fastgeom.cloud_enabled()
    with fastgeom.numpy_only():
        assert not fastgeom.enabled() and not fastgeom.cloud_enabled()
    assert (fastgeom.enabled(), fastgeom.cloud_enabled()) == before


_CAN_BUILD = (shutil.which("gcc") or shutil.which("cc")) is not None and (
    Path(sysconfig.get_paths()["include"]) / "Python.h"
).exists()


@pytest.mark.skipif(not _CAN_BUILD, reason="no C compiler or no Python headers: the numpy path is used")
@pytest.mark.skipif(
    bool(os.environ.get("PLACEREC_NO_KERNELS")), reason="PLACEREC_NO_KERNELS switches them off"
)
def test_the_extension_is_built_where_it_can_be() -> None:
    # `pip install -e .` builds it as an optional extension: a failed build would silently fall back.
    assert fastgeom.enabled(), "model.geometry._fastgeom did not build (see the pip install log)"
    assert fastgeom.cloud_enabled(), "model.geometry._fastcloud did not build (see the pip install log)"


def test_kernels_in_use_reports_the_switch() -> None:
    assert fastgeom.kernels_in_use() == {
        "_fastgeom": fastgeom.enabled(),
        "_fastcloud": fastgeom.cloud_enabled(),
    }
    with fastgeom.numpy_only():
        assert fastgeom.kernels_in_use() == {"_fastgeom": False, "_fastcloud": False}
    # A fresh interpreter with the variable set never loads them, whether they are built or not.
    code = "from model.geometry import fastgeom; import sys; print(fastgeom.kernels_in_use()); "
    code += "print(sorted(m for m in sys.modules if m.startswith('model.geometry._fast')))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "PLACEREC_NO_KERNELS": "1"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    assert out == ["{'_fastgeom': False, '_fastcloud': False}", "[]"]


@compiled
@pytest.mark.parametrize(
    ("total", "n"), [(3000, 800), (800, 300), (1001, 300), (1503, 100), (20, 20), (20_000, 1500)]
)
def test_fps_equals_the_numpy_loop(total: int, n: int) -> None:
    # Sizes that are not multiples of 4 exercise the kernel's tail arithmetic; the large cloud its
    # pruning of cells that cannot change.
    xyz = _cloud(total, total)
    fast = farthest_point_sampling(xyz, n)
    with fastgeom.numpy_only():
        slow = farthest_point_sampling(xyz, n)
    assert fast.dtype == np.int64
    np.testing.assert_array_equal(fast, slow)


@compiled
def test_fps_with_repeated_points_equals_the_numpy_loop() -> None:
    # A lattice ties many distances exactly: both paths take the lowest index among equal maxima of
    # bit-identical distances, so the sequences stay the same however many ties they meet.
    xyz = _lattice_with_repeats(1)
    fast = farthest_point_sampling(xyz, 300)
    with fastgeom.numpy_only():
        slow = farthest_point_sampling(xyz, 300)
    np.testing.assert_array_equal(fast, slow)


@compiled
@pytest.mark.parametrize("k", [1, 10, 99])
def test_kernel_knn_is_the_sorted_brute_force(k: int) -> None:
    reference = _lattice_with_repeats(2)
    query = reference[::3] + 0.01
    skip = np.arange(0, len(reference), 3)
    nbr, dist = fastgeom.knn(query, reference, k, skip=skip)
    np.testing.assert_array_equal(nbr, _brute_knn(query, reference, k, skip))
    assert (nbr != skip[:, None]).all()
    np.testing.assert_array_equal(dist, ((query[:, None, :] - reference[nbr]) ** 2).sum(axis=2))
    far = np.array([[5.0, -3.0, 9.0]])  # outside the grid's box
    np.testing.assert_array_equal(fastgeom.knn(far, reference, k)[0], _brute_knn(far, reference, k, None))


@compiled
@pytest.mark.parametrize("n_ref", [3000, 800])
def test_knn_table_equals_numpy_on_ties_and_repeats(n_ref: int) -> None:
    # The lattice's exact ties are broken by index on both paths.
    reference = np.concatenate([_lattice_with_repeats(3), _cloud(n_ref, 4)])[:n_ref]
    idx = farthest_point_sampling(reference, 200)
    for query, query_indices, k in ((reference[idx], idx, 50), (reference[idx], None, 20)):
        fast = knn_table(query, reference, k, query_indices=query_indices)
        with fastgeom.numpy_only():
            slow = knn_table(query, reference, k, query_indices=query_indices)
        np.testing.assert_array_equal(fast, slow)


@compiled
def test_normals_and_pyramid_equal_numpy_on_a_lattice() -> None:
    xyz = np.concatenate([_lattice_with_repeats(5), _cloud(2600, 6)])[:3000]
    at = np.arange(0, 3000, 2)
    fast_normals, fast_pyramid = estimate_normals(xyz, k=20, at=at), build_pyramid(xyz)
    with fastgeom.numpy_only():
        slow_normals, slow_pyramid = estimate_normals(xyz, k=20, at=at), build_pyramid(xyz)
    np.testing.assert_allclose(fast_normals, slow_normals, rtol=0, atol=1e-5)
    for name in ("levels", "absolute", "edges", "self_edges"):
        for a, b in zip(getattr(fast_pyramid, name), getattr(slow_pyramid, name), strict=True):
            np.testing.assert_array_equal(a, b)


@compiled
def test_compiled_normals_equal_numpy_on_lines_planes_and_another_viewpoint() -> None:
    rng = np.random.default_rng(7)
    line = np.outer(rng.uniform(-1, 1, 200), [1.0, 2.0, 0.5]) + [0.0, 0.0, 3.0]  # any perpendicular: eigh
    plane = np.column_stack([rng.uniform(-1, 1, (400, 2)), np.full(400, 2.0)])
    xyz = np.concatenate([line, plane, _cloud(400, 8)])
    for viewpoint in ((0.0, 0.0, 0.0), (0.3, -2.0, 5.0)):
        fast = estimate_normals(xyz, k=12, viewpoint=viewpoint)
        with fastgeom.numpy_only():
            slow = estimate_normals(xyz, k=12, viewpoint=viewpoint)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-5)
        facing = np.einsum("ni,ni->n", fast, np.asarray(viewpoint) - xyz)
        assert (facing >= -1e-9).all()
    _, unstable, _ = fastgeom.normals(xyz, xyz[:200], np.tile(np.arange(200), (200, 1))[:, :12], np.zeros(3))
    assert unstable.all()  # collinear neighbourhoods are left to eigh


cloud_compiled = pytest.mark.skipif(
    not fastgeom.cloud_enabled(),
    reason="model.geometry._fastcloud is not in use (not built, or PLACEREC_NO_KERNELS=1)",
)


def _depth_and_colour(seed: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """uint16 depth with holes, the 65535 sentinel and values outside the range; a uint8 colour image."""
    rng = np.random.default_rng(seed)
    depth = rng.integers(0, 40_000, size=(height, width)).astype(np.uint16)
    depth[rng.random((height, width)) < 0.1] = 0
    depth[rng.random((height, width)) < 0.05] = 65535
    colour = rng.integers(0, 256, size=(height, width, 3)).astype(np.uint8)
    return depth, colour


@cloud_compiled
@pytest.mark.parametrize("stride", [1, 2, 3, 7])
@pytest.mark.parametrize(("height", "width"), [(48, 64), (37, 50)])
def test_backprojection_equals_numpy(stride: int, height: int, width: int) -> None:
    from model.geometry.frame import Intrinsics
    from model.geometry.rgbd import depth_to_points

    depth, colour = _depth_and_colour(stride + height, height, width)
    k = Intrinsics(fx=41.3, fy=40.9, cx=31.7, cy=23.2)
    rgba = np.concatenate([colour, np.full((height, width, 1), 7, np.uint8)], axis=2)
    half = colour[::2, ::2].copy()  # another resolution: the numpy sampling, after compiled points
    for image in (colour, rgba, half, None, colour.astype(np.uint16) * 257):
        for scale, lo, hi in ((5000.0, 0.1, 6.0), (1000.0, 0.0, 8.0), (4.9, 0.3, 1e4)):
            got = depth_to_points(depth, scale, k, image, min_range=lo, max_range=hi, stride=stride)
            with fastgeom.numpy_only():
                want = depth_to_points(depth, scale, k, image, min_range=lo, max_range=hi, stride=stride)
            assert got.xyz.shape[0] > 0
            for a, b in ((got.xyz, want.xyz), (got.rgb, want.rgb), (got.pixels, want.pixels)):
                assert a.dtype == b.dtype and a.flags.c_contiguous
                np.testing.assert_array_equal(a, b)


@cloud_compiled
def test_backprojection_of_an_empty_view_and_non_uint16_depth() -> None:
    from model.geometry.frame import Intrinsics
    from model.geometry.rgbd import depth_to_points

    k = Intrinsics(fx=50.0, fy=50.0, cx=16.0, cy=12.0)
    empty = depth_to_points(np.zeros((24, 32), np.uint16), 1000.0, k, None, min_range=0.1, max_range=6.0)
    assert empty.xyz.shape == (0, 3) and empty.pixels.shape == (0, 2) and empty.rgb.shape == (0, 3)
    metres = np.full((24, 32), 2.0, np.float32)
    metres[3, 4] = np.nan
    floats = depth_to_points(metres, 1.0, k, None, min_range=0.1, max_range=6.0)  # the numpy path
    assert floats.xyz.shape == (24 * 32 - 1, 3)
