"""How much of one frame's voxels another frame sees: the counts behind Algorithm 1 and the labels.

Ratios for frames a, b with voxel sets V_a, V_b (OverlapConfig.method says how |V_a & V_b| is counted):
  coverage(a -> b)       |V_a seen by b| / |V_a|                 (asymmetric; positives / negatives)
  iou(a, b)              s / (|V_a| + |V_b| - s)                 (the paper's keyframe test)
  intersection_over_max  s / max(|V_a|, |V_b|)                   (the authors' code's keyframe test)
with s = (|V_a seen by b| + |V_b seen by a|) / 2 (= |V_a & V_b| for the "voxels" method).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from model.data.build.config import OverlapConfig
from model.data.build.voxelsets import FrameVoxels


def observed_mask(
    centres: np.ndarray, sides: np.ndarray, view: FrameVoxels, cfg: OverlapConfig
) -> np.ndarray:
    """[P] bool: which world voxels (centres [3 x P], sides [3 x P] unit normals; planar float64, so each
    coordinate is contiguous and no BLAS call is made) the frame `view` observes.

    Observed: in front of the camera, projecting (nearest grid pixel) onto valid depth d with
    |z - d| <= observe_tol, and (same_side) with the normal facing view's camera.
    """
    rotation, translation = view.pose[:3, :3], view.pose[:3, 3]
    # World -> camera: R^T (x - t); row k of R^T is column k of R.
    shift = translation @ rotation
    px, py, pz = centres

    def cam(k: int, sel: slice | np.ndarray = slice(None)) -> np.ndarray:
        r = rotation[:, k]
        return px[sel] * r[0] + py[sel] * r[1] + pz[sel] * r[2] - shift[k]

    z = cam(2)
    in_front = np.flatnonzero(z > 1e-6)
    zf = z[in_front]
    fx, fy, cx, cy = view.grid
    height, width = view.depth.shape
    u = np.floor(fx * cam(0, in_front) / zf + (cx + 0.5))
    v = np.floor(fy * cam(1, in_front) / zf + (cy + 0.5))
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    idx = in_front[inside]
    d = view.depth[v[inside].astype(np.intp), u[inside].astype(np.intp)]
    idx = idx[(d > 0) & (np.abs(zf[inside] - d) <= cfg.observe_tol)]
    if cfg.same_side and idx.size:
        toward = translation[:, None] - centres[:, idx]
        facing = (sides[:, idx] * toward).sum(axis=0)
        idx = idx[facing > cfg.min_normal_dot * np.sqrt((toward * toward).sum(axis=0))]
    mask = np.zeros(centres.shape[1], dtype=bool)
    mask[idx] = True
    return mask


def seen_by(a: FrameVoxels, b: FrameVoxels, cfg: OverlapConfig | None = None) -> int:
    """|V_a seen by b|: a's voxels that b observes ("observed") or holds too ("voxels")."""
    cfg = OverlapConfig() if cfg is None else cfg
    if len(a) == 0:
        return 0
    if cfg.method == "observed":
        planar = np.ascontiguousarray(a.centres.T, dtype=np.float64)
        sides = np.ascontiguousarray(a.sides.T, dtype=np.float64)
        return int(np.count_nonzero(observed_mask(planar, sides, b, cfg)))
    return _shared_keys(a, b, cfg)


def _shared_keys(a: FrameVoxels, b: FrameVoxels, cfg: OverlapConfig) -> int:
    """Voxel keys in both sets (with same_side: whose two mean normals agree); symmetric."""
    if len(a) == 0 or len(b) == 0:
        return 0
    if len(a) > len(b):
        a, b = b, a
    pos = np.minimum(np.searchsorted(b.keys, a.keys), len(b) - 1)
    hit = np.flatnonzero(b.keys[pos] == a.keys)
    if not cfg.same_side:
        return int(hit.size)
    dots = np.einsum("ij,ij->i", a.sides[hit], b.sides[pos[hit]])
    return int(np.count_nonzero(dots > cfg.min_normal_dot))


def shared(a: FrameVoxels, b: FrameVoxels, cfg: OverlapConfig | None = None) -> float:
    """The symmetric shared count s = (|V_a seen by b| + |V_b seen by a|) / 2."""
    cfg = OverlapConfig() if cfg is None else cfg
    if cfg.method == "voxels":
        return float(_shared_keys(a, b, cfg))
    return 0.5 * (seen_by(a, b, cfg) + seen_by(b, a, cfg))


def coverage(a: FrameVoxels, b: FrameVoxels, cfg: OverlapConfig | None = None) -> float:
    """|V_a seen by b| / |V_a|: how much of what a sees b sees too (asymmetric); 0 when V_a is empty."""
    return seen_by(a, b, cfg) / len(a) if len(a) else 0.0


def iou(a: FrameVoxels, b: FrameVoxels, cfg: OverlapConfig | None = None) -> float:
    """s / (|V_a| + |V_b| - s), the paper's keyframe test; 0 when both are empty."""
    inter = shared(a, b, cfg)
    union = len(a) + len(b) - inter
    return inter / union if union > 0 else 0.0


def intersection_over_max(a: FrameVoxels, b: FrameVoxels, cfg: OverlapConfig | None = None) -> float:
    """s / max(|V_a|, |V_b|), the authors' keyframe test; 0 when both are empty."""
    largest = max(len(a), len(b))
    return shared(a, b, cfg) / largest if largest else 0.0


def _may_see(view: FrameVoxels, centres: np.ndarray, radii: np.ndarray, cfg: OverlapConfig) -> np.ndarray:
    """[K] bool: which bounding spheres (centres [K x 3], radii [K]) reach into view's frustum (a cheap
    exact pre-test: a frame whose voxels all lie outside it cannot be observed)."""
    rotation, translation = view.pose[:3, :3], view.pose[:3, 3]
    p = (centres - translation) @ rotation
    fx, fy, cx, cy = view.grid
    height, width = view.depth.shape
    far = float(view.depth.max(initial=0.0)) + cfg.observe_tol
    ok = (p[:, 2] + radii > 0) & (p[:, 2] - radii <= far)
    # Side planes through the camera centre at the image borders (x/z = slope), inward unit normals.
    for axis, low, high in (
        (0, (-0.5 - cx) / fx, (width - 0.5 - cx) / fx),
        (1, (-0.5 - cy) / fy, (height - 0.5 - cy) / fy),
    ):
        for sign, slope in ((1.0, low), (-1.0, high)):
            distance = (sign * p[:, axis] - sign * slope * p[:, 2]) / np.sqrt(1.0 + slope * slope)
            ok &= distance >= -radii
    return ok


def _subsample(size: int, cap: int) -> np.ndarray:
    """Indices [min(size, cap)] int64 spread evenly over 0..size-1 (all when cap is 0 or size <= cap)."""
    if cap == 0 or size <= cap:
        return np.arange(size)
    return np.linspace(0, size - 1, cap).round().astype(np.int64)


def coverage_matrix(
    frames: Sequence[FrameVoxels],
    cfg: OverlapConfig | None = None,
    on_row: Callable[[int], None] | None = None,
) -> np.ndarray:
    """coverage [K x K] float32, coverage[i, j] = coverage(frames[i] -> frames[j]); the diagonal is 1
    (0 for an empty frame). on_row(j) is called after each column j (progress).

    "observed": frame j tests the voxels of every frame whose bounding sphere reaches into its view,
    at most cfg.coverage_max_voxels of each (evenly spread).
    """
    cfg = OverlapConfig() if cfg is None else cfg
    count = len(frames)
    sizes = np.array([len(f) for f in frames], dtype=np.int64)
    seen = np.zeros((count, count), dtype=np.float64)
    if cfg.method == "observed" and count:
        picks = [_subsample(len(f), cfg.coverage_max_voxels) for f in frames]
        planar = [
            np.ascontiguousarray(f.centres[k].T, dtype=np.float64) for f, k in zip(frames, picks, strict=True)
        ]
        sides = [
            np.ascontiguousarray(f.sides[k].T, dtype=np.float64) for f, k in zip(frames, picks, strict=True)
        ]
        tested = np.array([k.size for k in picks], dtype=np.int64)
        centres = np.array([p.mean(axis=1) if p.shape[1] else np.zeros(3) for p in planar])
        radii = np.array(
            [
                np.sqrt(((p - c[:, None]) ** 2).sum(axis=0).max(initial=0.0))
                for p, c in zip(planar, centres, strict=True)
            ]
        )
        radii += 1e-6
        for j, view in enumerate(frames):
            for i in np.flatnonzero(_may_see(view, centres, radii, cfg) & (sizes > 0)):
                if i != j:
                    seen[i, j] = np.count_nonzero(observed_mask(planar[i], sides[i], view, cfg)) / tested[i]
            if on_row is not None:
                on_row(j)
        cov = seen
    else:
        for i in range(count):
            for j in range(i + 1, count):
                seen[i, j] = seen[j, i] = _shared_keys(frames[i], frames[j], cfg)
            if on_row is not None:
                on_row(i)
        cov = seen / np.maximum(sizes[:, None], 1)
    # A frame covers itself by definition (its own voxel centroids may miss its coarse depth at edges).
    np.fill_diagonal(cov, (sizes > 0).astype(np.float64))
    return cov.astype(np.float32)
