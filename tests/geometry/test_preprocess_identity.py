"""Preprocessing reproduces the outputs recorded before its speed-ups (models are trained on those).

tests/geometry/data/preprocess_reference.npz was written by ``python tests/geometry/test_preprocess_identity.py``
with the code of commit 382643f (before the speed-ups), and must never be rewritten to make this test
pass: serving has to preprocess exactly as the pyramids a model was trained on. Real frames store only
index tables, normals and a digest of the points (the sequences' licences forbid committing their
data); synthetic cases store their input cloud and every output.

Identity means: points (xyz, rgb) bit-identical, normals within 1e-5 with the same sign, FPS levels
identical, kNN rows identical as sets, and in identical order wherever the distances are not tied.
"""

from __future__ import annotations

import hashlib
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from model.data.sources import open_source
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.preprocess import NetworkInput, PreprocessConfig, preprocess_frame, preprocess_points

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


def compute_case(name: str, shared: Path | None) -> tuple[NetworkInput, dict[str, np.ndarray]]:
    """The current code's NetworkInput for one case, and the inputs a synthetic case must store."""
    real = {case: (reader, folder, index) for case, reader, folder, index in REAL_FRAMES}
    if name in real:
        reader, folder, index = real[name]
        assert shared is not None
        return preprocess_frame(open_source(reader, shared / folder)[index], PreprocessConfig()), {}
    if name == "room_box_frame":
        return preprocess_frame(room_box_frame(), PreprocessConfig()), {}
    xyz, rgb = synthetic_cloud(name)
    return preprocess_points(xyz, rgb, PreprocessConfig()), {"input_xyz": xyz, "input_rgb": rgb}


# Distances are computed in float32 by kernels whose rounding depends on the CPU's BLAS path: two points
# at the same distance (a lattice, a box's faces) may be ordered either way. 1e-6 m is a few float32
# ulps at room scale, far below any real difference between neighbours.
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


def assert_matches_reference(inp: NetworkInput, ref: dict[str, np.ndarray]) -> None:
    """inp reproduces the recorded outputs (see the module docstring for what identity means)."""
    assert points_digest(inp) == str(ref["digest"]), "xyz/rgb are not bit-identical"
    assert inp.voxel_size == float(ref["voxel_size"])
    if "points" in ref:
        np.testing.assert_array_equal(inp.points[:, [0, 1, 2, 6, 7, 8]], ref["points"][:, [0, 1, 2, 6, 7, 8]])
    np.testing.assert_allclose(inp.normals, ref["normals"], rtol=0, atol=1e-5)
    # Same sign: a flipped normal would be ~2 away, but also check the dot product itself.
    assert (np.einsum("ni,ni->n", inp.normals, ref["normals"]) > 0.99).all()
    pyr = inp.pyramid
    xyz = inp.xyz.astype(np.float64)
    for s in range(len(pyr.levels)):
        assert np.array_equal(pyr.levels[s], ref[f"levels{s}"]), f"FPS level {s + 1} differs"
        assert np.array_equal(pyr.absolute[s + 1], ref[f"absolute{s + 1}"])
        below, above = xyz[pyr.absolute[s]], xyz[pyr.absolute[s + 1]]
        for key, table, points in (("edges", pyr.edges[s], below), ("self_edges", pyr.self_edges[s], above)):
            expected = ref[f"{key}{s}"].astype(np.int64)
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
    assert_matches_reference(inp, ref)


def test_the_short_case_really_repeats_points() -> None:
    # The tie handling above is only exercised if the reference holds repeated points.
    ref = load_reference("sparse_cloud")
    inp = preprocess_points(ref["input_xyz"], ref["input_rgb"], PreprocessConfig())
    assert inp.num_distinct < PreprocessConfig().num_points


@pytest.mark.parametrize("name", [case[0] for case in REAL_FRAMES])
def test_real_frames_reproduce_the_reference(name: str, shared_data: Path) -> None:
    inp, _ = compute_case(name, shared_data)
    assert_matches_reference(inp, load_reference(name))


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
    assert_matches_reference(inp, ref)
