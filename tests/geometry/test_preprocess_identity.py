"""Preprocessing reproduces the outputs recorded before its speed-ups (models are trained on those).

tests/geometry/data/preprocess_reference.npz was written by ``python tests/geometry/test_preprocess_identity.py``
with the code of commit 382643f (before the speed-ups), and must never be rewritten to make this test
pass: serving has to preprocess as the pyramids a model was trained on. Real frames store only index
tables, normals and a digest of the points (the sequences' licences forbid committing their data);
synthetic cases store their input cloud and every output.

Identity means: points (xyz, rgb) bit-identical; every FPS level and kNN row the same up to exact ties;
normals within 1e-5 with the same sign. A tie is two candidates at equal float64 squared distance
((dx^2 + dy^2) + dz^2) at the decision: the running minima at an FPS step's argmax, the K-th and
(K+1)-th neighbour of a kNN row or of a normal's neighbourhood. Today's code breaks every tie by the
lowest index on every machine; the reference broke some the way its machine's BLAS rounded. So each
recorded level must be a farthest-point sequence by today's arithmetic that leaves today's only at
ties, each recorded table today's table of the recorded levels up to ties, and a recorded normal
that differs must be the normal of a neighbourhood another tie-break gives.

Run as is and with PLACEREC_NO_KERNELS=1 (the numpy path, as a clone without the compiled extension
runs); test_the_numpy_path_in_a_fresh_process_* does the latter in a subprocess and compares the two
paths down to the network's embeddings.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from model.data.sources import open_source
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.knn import knn_table
from model.geometry.normals import smallest_eigenvectors
from model.geometry.preprocess import (
    NetworkInput,
    PreprocessConfig,
    choose_voxel_size,
    pixel_stride,
    preprocess_frame,
    preprocess_points,
)
from model.geometry.rgbd import depth_to_points
from model.geometry.sampling import farthest_point_sampling
from model.geometry.voxel import voxel_downsample
from service.settings import shipped_model_dir

REFERENCE = Path(__file__).parent / "data" / "preprocess_reference.npz"

# (case name, reader, folder under the shared data, frame index)
REAL_FRAMES = [
    ("fr1_xyz_0", "tum", "tum/rgbd_dataset_freiburg1_xyz_first10", 0),
    ("fr1_rpy_300", "tum", "tum/rgbd_dataset_freiburg1_rpy", 300),
    ("fr3_cabinet_20", "tum", "tum/rgbd_dataset_freiburg3_cabinet_keyframes", 20),
    ("icl_living_100", "redwood", "icl_nuim/livingroom1_clean_micro", 100),
    ("lounge_3", "7scenes", "7scenes_layout/3dmatch_lounge", 3),
]
SYNTHETIC_CASES = ["room_box_frame", "gaussian_cloud", "sparse_cloud"]

K_VGA = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5)


def room_box_frame() -> RGBDFrame:
    """A 640x480 view of a floor, two walls and a box (analytic, so it needs no stored input)."""
    height, width = 480, 640
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([(u - K_VGA.cx) / K_VGA.fx, (v - K_VGA.cy) / K_VGA.fy, np.ones_like(u)], axis=-1)
    t = np.full((height, width), np.inf)
    for normal, dist in [((0.0, -1.0, 0.0), -1.2), ((0.0, 0.0, 1.0), 4.0), ((1.0, 0.0, 0.3), 2.5)]:
        with np.errstate(divide="ignore", invalid="ignore"):
            hit = dist / (rays @ np.asarray(normal))
        t = np.where((hit > 0) & (hit < t), hit, t)
    lo, hi = np.array([-0.3, 0.6, 1.8]), np.array([0.3, 1.2, 2.4])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = lo / rays, hi / rays
    near, far = np.minimum(t1, t2).max(axis=-1), np.maximum(t1, t2).min(axis=-1)
    t = np.where((near <= far) & (near > 0) & (near < t), near, t)
    depth = np.where(np.isfinite(t), t * 1000.0, 0).astype(np.uint16)
    colour = np.stack([u % 256, v % 256, (u + v) % 256], axis=-1).astype(np.uint8)
    return RGBDFrame("room_box", depth, 1000.0, K_VGA, colour)


def synthetic_cloud(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Input clouds written into the reference: a dense Gaussian blob and one short of geometry."""
    rng = np.random.default_rng(7)
    if name == "gaussian_cloud":
        n, spread = 60_000, [1.5, 1.0, 0.4]
    else:  # ~1000-2000 voxels: the count is fixed by repeating points (exact distance ties)
        n, spread = 1_500, [0.8, 0.6, 0.2]
    xyz = (rng.normal(size=(n, 3)) * spread + [0.0, 0.0, 2.5]).astype(np.float32)
    rgb = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    return xyz, rgb


def points_digest(inp: NetworkInput) -> str:
    """SHA-256 of the xyz and rgb channels (bit-exact identity of the points)."""
    return hashlib.sha256(np.ascontiguousarray(inp.points[:, [0, 1, 2, 6, 7, 8]]).tobytes()).hexdigest()


def reference_arrays(inp: NetworkInput, with_points: bool) -> dict[str, np.ndarray]:
    """What the reference records of one NetworkInput (indices as int16: every level has < 32768 points)."""
    out = {
        "normals": inp.normals.copy(),
        "digest": np.array(points_digest(inp)),
        "voxel_size": np.array(inp.voxel_size),
    }
    if with_points:
        out["points"] = inp.points.copy()
    pyr = inp.pyramid
    for s in range(len(pyr.levels)):
        out[f"levels{s}"] = pyr.levels[s].astype(np.int16)
        out[f"absolute{s + 1}"] = pyr.absolute[s + 1].astype(np.int16)
        out[f"edges{s}"] = pyr.edges[s].astype(np.int16)
        out[f"self_edges{s}"] = pyr.self_edges[s].astype(np.int16)
    return out


def _case_input(name: str, shared: Path | None) -> RGBDFrame | tuple[np.ndarray, np.ndarray]:
    """A case's frame, or its (xyz, rgb) cloud for a synthetic cloud case."""
    real = {case: (reader, folder, index) for case, reader, folder, index in REAL_FRAMES}
    if name in real:
        reader, folder, index = real[name]
        assert shared is not None
        return open_source(reader, shared / folder)[index]
    if name == "room_box_frame":
        return room_box_frame()
    return synthetic_cloud(name)


def compute_case(name: str, shared: Path | None) -> tuple[NetworkInput, dict[str, np.ndarray]]:
    """The current code's NetworkInput for one case, and the inputs a synthetic case must store."""
    source = _case_input(name, shared)
    if isinstance(source, RGBDFrame):
        return preprocess_frame(source, PreprocessConfig()), {}
    xyz, rgb = source
    return preprocess_points(xyz, rgb, PreprocessConfig()), {"input_xyz": xyz, "input_rgb": rgb}


def voxel_cloud(name: str, shared: Path | None) -> np.ndarray:
    """[N x 3] float64: the voxelised cloud the case's normals are computed in (preprocess's steps)."""
    cfg = PreprocessConfig()
    source = _case_input(name, shared)
    if isinstance(source, RGBDFrame):
        height, width = source.shape
        cloud = depth_to_points(
            source.depth,
            source.depth_scale,
            source.intrinsics,
            source.color,
            min_range=cfg.min_range,
            max_range=cfg.max_range,
            stride=pixel_stride(height, width, cfg.max_pixels),
        )
        xyz, rgb = cloud.xyz, cloud.rgb
    else:
        xyz, rgb = source[0], source[1].astype(np.float32) / 255.0
        keep = (xyz[:, 2] > cfg.min_range) & (xyz[:, 2] <= cfg.max_range)
        xyz, rgb = xyz[keep], rgb[keep]
    return voxel_downsample(xyz, rgb, choose_voxel_size(xyz, cfg))[0].astype(np.float64)


# kNN rows are compared by their members' float32-scale distances: 1e-6 m is a few float32 ulps at
# room scale, far below any real difference between neighbours, and covers the reference's rounding.
TIE_TOLERANCE = 1e-6


def _table_matches(new: np.ndarray, ref: np.ndarray, dist_new: np.ndarray, dist_ref: np.ndarray) -> None:
    """kNN rows equal up to exact ties: the same sorted distances, and where the rows differ (as sets or in
    order) the entries involved are at tied distances (a member of only one row sits at the row's K-th
    distance, i.e. a tie at the boundary)."""
    assert new.shape == ref.shape
    np.testing.assert_allclose(
        np.sort(dist_new, axis=1), np.sort(dist_ref, axis=1), rtol=0, atol=TIE_TOLERANCE
    )
    sets_differ = (np.sort(new, axis=1) != np.sort(ref, axis=1)).any(axis=1)
    for r in np.flatnonzero(sets_differ):
        boundary = max(float(dist_new[r].max()), float(dist_ref[r].max()))
        only = np.isin(new[r], ref[r], invert=True)
        assert np.all(np.abs(dist_new[r][only] - boundary) <= TIE_TOLERANCE), "kNN rows differ as sets"
        only = np.isin(ref[r], new[r], invert=True)
        assert np.all(np.abs(dist_ref[r][only] - boundary) <= TIE_TOLERANCE), "kNN rows differ as sets"
    differ = (new != ref) & ~sets_differ[:, None]
    if differ.any():
        np.testing.assert_allclose(dist_new[differ], dist_ref[differ], rtol=0, atol=TIE_TOLERANCE)


def _squared(points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """[N] ((dx^2 + dy^2) + dz^2) from centre [3] to points [N x 3]: the distance ties are defined in."""
    d = points - centre
    d *= d
    return (d[:, 0] + d[:, 1]) + d[:, 2]


def assert_fps_up_to_ties(points: np.ndarray, new: np.ndarray, ref: np.ndarray) -> int:
    """ref [n] is a farthest-point sequence over points [N x 3] (each choice at the largest running
    minimum, exactly) and new [n] equals it up to the first step where the two choices tie; returns the
    number of steps where ref took a tied point other than the lowest index (0: ref is new)."""
    assert new.shape == ref.shape and new[0] == ref[0] == 0
    nearest_chosen = np.full(points.shape[0], np.inf)
    other_breaks, parted = 0, False
    for i, c in enumerate(ref):
        if i:
            best = nearest_chosen.max()
            assert nearest_chosen[c] == best, f"FPS step {i} chose a point that is not the farthest"
            other_breaks += int(c != int(nearest_chosen.argmax()))
            if not parted and new[i] != c:
                assert nearest_chosen[new[i]] == best, f"FPS step {i} differs without a tie"
                parted = True
        nearest_chosen = np.minimum(nearest_chosen, _squared(points, points[c]))
    assert parted or np.array_equal(new, ref)
    return other_breaks


def _tie_break_normals(cloud: np.ndarray, centre: np.ndarray, k: int) -> list[np.ndarray]:
    """The PCA normals (facing the origin) of every k-neighbourhood of centre that a tie-break can give:
    all points nearer than the k-th distance plus any choice among those exactly at it."""
    d = _squared(cloud, centre)
    kth = np.sort(d)[k - 1]
    inner, tied = np.flatnonzero(d < kth), np.flatnonzero(d == kth)
    out = []
    for pick in itertools.islice(itertools.combinations(tied, k - inner.size), 200):
        patch = cloud[np.concatenate([inner, np.asarray(pick, dtype=np.int64)])]
        patch = patch - patch.mean(axis=0)
        normal = smallest_eigenvectors((patch.T @ patch)[None])[0]
        out.append(-normal if normal @ -centre < 0 else normal)
    return out


def assert_matches_reference(inp: NetworkInput, ref: dict[str, np.ndarray], cloud=None) -> None:
    """inp reproduces the recorded outputs (see the module docstring for what identity means).

    cloud: a callable giving the voxelised cloud [N x 3] of the normals, needed only where a normal
    differs (to see whether a tie explains it)."""
    assert points_digest(inp) == str(ref["digest"]), "xyz/rgb are not bit-identical"
    assert inp.voxel_size == float(ref["voxel_size"])
    if "points" in ref:
        np.testing.assert_array_equal(inp.points[:, [0, 1, 2, 6, 7, 8]], ref["points"][:, [0, 1, 2, 6, 7, 8]])
    off = np.flatnonzero(np.abs(inp.normals - ref["normals"]).max(axis=1) > 1e-5)
    if off.size:
        assert off.size <= 0.05 * len(inp.normals) and cloud is not None, f"{off.size} normals differ"
        vox, k = cloud(), PreprocessConfig().normal_k
        xyz = inp.xyz.astype(np.float64)
        for r in off:
            choices = _tie_break_normals(vox, xyz[r], k)
            assert len(choices) > 1, f"normal {r} differs and its neighbourhood is not tied"
            assert min(np.abs(c - ref["normals"][r]).max() for c in choices) <= 1e-5, f"normal {r} differs"
    # Same sign: a flipped normal would be ~2 away, but also check the dot product itself.
    same = np.setdiff1d(np.arange(len(inp.normals)), off)
    assert (np.einsum("ni,ni->n", inp.normals[same], ref["normals"][same]) > 0.99).all()
    pyr = inp.pyramid
    xyz = inp.xyz.astype(np.float64)
    same_so_far = True
    for s in range(len(pyr.levels)):
        # Every recorded array is checked on the recorded levels, also past an FPS tie where today's
        # levels took another point.
        below = xyz[ref[f"absolute{s}"].astype(np.int64)] if s else xyz
        level = ref[f"levels{s}"].astype(np.int64)
        above = below[level]
        ours = farthest_point_sampling(below, level.shape[0])
        assert_fps_up_to_ties(below, ours, level)
        if same_so_far:
            assert np.array_equal(pyr.levels[s], ours)
            same_so_far = np.array_equal(ours, level)
        if same_so_far:
            assert np.array_equal(pyr.absolute[s + 1], ref[f"absolute{s + 1}"])
        for key, points, own in (("edges", below, level), ("self_edges", above, np.arange(level.shape[0]))):
            expected = ref[f"{key}{s}"].astype(np.int64)
            table = knn_table(above, points, expected.shape[1], query_indices=own)
            if same_so_far:
                assert np.array_equal(getattr(pyr, key)[s], table)
            d_new = np.linalg.norm(points[table] - above[:, None, :], axis=2)
            d_ref = np.linalg.norm(points[expected] - above[:, None, :], axis=2)
            _table_matches(table, expected, d_new, d_ref)


def load_reference(name: str) -> dict[str, np.ndarray]:
    """The recorded arrays of one case."""
    with np.load(REFERENCE) as data:
        prefix = f"{name}/"
        return {key[len(prefix) :]: data[key] for key in data.files if key.startswith(prefix)}


@pytest.mark.parametrize("name", SYNTHETIC_CASES)
def test_synthetic_cases_reproduce_the_reference(name: str) -> None:
    ref = load_reference(name)
    if "input_xyz" in ref:
        inp = preprocess_points(ref["input_xyz"], ref["input_rgb"], PreprocessConfig())
    else:
        inp, _ = compute_case(name, None)
    assert_matches_reference(inp, ref, lambda: voxel_cloud(name, None))


def test_the_room_box_reference_broke_fps_ties_another_way() -> None:
    # The FPS tie rule above is exercised: the analytic room's exactly equidistant points were broken
    # by the recording machine's BLAS rounding, not by the lowest index.
    ref = load_reference("room_box_frame")
    inp, _ = compute_case("room_box_frame", None)
    xyz = inp.xyz.astype(np.float64)
    ours = farthest_point_sampling(xyz, ref["levels0"].shape[0])
    assert not np.array_equal(ours, ref["levels0"])
    assert assert_fps_up_to_ties(xyz, ours, ref["levels0"].astype(np.int64)) > 0


def test_the_short_case_really_repeats_points() -> None:
    # The tie handling above is only exercised if the reference holds repeated points.
    ref = load_reference("sparse_cloud")
    inp = preprocess_points(ref["input_xyz"], ref["input_rgb"], PreprocessConfig())
    assert inp.num_distinct < PreprocessConfig().num_points


@pytest.mark.parametrize("name", [case[0] for case in REAL_FRAMES])
def test_real_frames_reproduce_the_reference(name: str, shared_data: Path) -> None:
    inp, _ = compute_case(name, shared_data)
    assert_matches_reference(inp, load_reference(name), lambda: voxel_cloud(name, shared_data))


def test_a_changed_output_is_detected() -> None:
    # The comparison must fail on a real difference: one swapped FPS index, one flipped normal.
    ref = load_reference("gaussian_cloud")
    inp = preprocess_points(ref["input_xyz"], ref["input_rgb"], PreprocessConfig())
    broken = dict(ref)
    broken["levels1"] = ref["levels1"].copy()
    broken["levels1"][[3, 4]] = broken["levels1"][[4, 3]]
    with pytest.raises(AssertionError):
        assert_matches_reference(inp, broken)
    broken = dict(ref)
    broken["normals"] = ref["normals"].copy()
    broken["normals"][10] *= -1
    with pytest.raises(AssertionError):
        assert_matches_reference(inp, broken, lambda: voxel_cloud("gaussian_cloud", None))
    broken = dict(ref)  # a neighbour that is not tied with the one it replaces
    broken["edges0"] = ref["edges0"].copy()
    broken["edges0"][5, -1] = broken["edges0"][6, -1]
    with pytest.raises(AssertionError):
        assert_matches_reference(inp, broken)


def write_reference(shared: Path) -> None:
    """Record every case with the current code (only ever run on the pre-speed-up code)."""
    arrays: dict[str, np.ndarray] = {}
    for name in [case[0] for case in REAL_FRAMES] + SYNTHETIC_CASES:
        inp, inputs = compute_case(name, shared)
        for key, value in {**reference_arrays(inp, name in SYNTHETIC_CASES), **inputs}.items():
            arrays[f"{name}/{key}"] = value
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)


if __name__ == "__main__":
    write_reference(
        Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parents[2] / ".." / "shared" / "data"
    )


@pytest.mark.parametrize("name", SYNTHETIC_CASES)
def test_the_two_thread_path_reproduces_the_reference(name: str) -> None:
    # With an executor the normals run beside the pyramid; the output must not change.
    ref = load_reference(name)
    with ThreadPoolExecutor(1) as pool:
        if "input_xyz" in ref:
            inp = preprocess_points(ref["input_xyz"], ref["input_rgb"], PreprocessConfig(), executor=pool)
        else:
            inp = preprocess_frame(room_box_frame(), PreprocessConfig(), executor=pool)
    assert_matches_reference(inp, ref, lambda: voxel_cloud(name, None))


# Run in a fresh interpreter with PLACEREC_NO_KERNELS=1: what a clone without the compiled extension
# computes. It checks the reference itself and writes its outputs and embeddings for the comparison.
_NUMPY_CHILD = """
import sys
from pathlib import Path
import numpy as np
sys.path.insert(0, sys.argv[1])
import test_preprocess_identity as t
from model.geometry.fastgeom import kernels_in_use
from service.runtime import ModelRuntime

assert not any(kernels_in_use().values()), kernels_in_use()
runtime = ModelRuntime.from_dir(Path(sys.argv[2]))
out = {}
for name in t.SYNTHETIC_CASES:
    inp, _ = t.compute_case(name, None)
    t.assert_matches_reference(inp, t.load_reference(name), lambda: t.voxel_cloud(name, None))
    for key, value in t.reference_arrays(inp, True).items():
        out[name + "/" + key] = value
    emb = runtime.embed(inp)
    out[name + "/descriptor"], out[name + "/centres"] = emb.descriptor, emb.centres
np.savez(sys.argv[3], **out)
"""

# A shipped model whose input is the reference cases' (the default PreprocessConfig: 3000 points); the
# served cpu_fast model takes 1500.
SERVED_MODEL = shipped_model_dir().parent / "cpu"


@pytest.mark.slow
@pytest.mark.skipif(
    not (SERVED_MODEL / "encoder.onnx").exists(),
    reason="the shipped model model/weights/cpu is not present",
)
def test_the_numpy_path_in_a_fresh_process_matches_the_reference_and_the_compiled_path(
    tmp_path: Path,
) -> None:
    from service.runtime import ModelRuntime

    saved = tmp_path / "numpy_path.npz"
    subprocess.run(
        [sys.executable, "-c", _NUMPY_CHILD, str(Path(__file__).parent), str(SERVED_MODEL), str(saved)],
        env={**os.environ, "PLACEREC_NO_KERNELS": "1"},
        check=True,
        timeout=600,
    )
    runtime = ModelRuntime.from_dir(SERVED_MODEL)
    with np.load(saved) as numpy_path:
        for name in SYNTHETIC_CASES:
            inp, _ = compute_case(name, None)  # compiled kernels where built (this process)
            here = reference_arrays(inp, True)
            there = {key: numpy_path[f"{name}/{key}"] for key in here}
            for key in here:
                if key.startswith(("levels", "absolute", "edges", "self_edges")) or key == "digest":
                    np.testing.assert_array_equal(here[key], there[key], err_msg=f"{name} {key}")
            np.testing.assert_allclose(here["normals"], there["normals"], rtol=0, atol=1e-5)
            np.testing.assert_array_equal(here["points"][:, :3], there["points"][:, :3])
            emb = runtime.embed(inp)
            for key, value in (("descriptor", emb.descriptor), ("centres", emb.centres)):
                np.testing.assert_allclose(value, numpy_path[f"{name}/{key}"], rtol=0, atol=1e-5)
