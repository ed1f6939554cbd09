"""The geometric reranking baseline: FPFH correspondences + RANSAC + Kabsch, score = inlier count.

For a query and a candidate frame (their FPS level-1 points with normals, camera coordinates):
FPFH per point (fpfh.py) -> mutual nearest neighbours in FPFH space as putative pairs -> RANSAC over
rigid motions from 3 random pairs (Kabsch, vectorised over all hypotheses) -> the hypothesis with the
most pairs within `inlier_distance` is refitted on its inliers; the score is the number of inliers
after the refit. A frame pair of the same place has many pairs that agree on one motion; a pair of
different places has few. Numpy/scipy only (no Open3D), seeded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from model.evaluation.fpfh import FPFHConfig, fpfh


@dataclass(frozen=True)
class GeometricConfig:
    """RANSAC iterations, inlier distance (metres), seed, and the FPFH parameters."""

    iterations: int = 1000
    inlier_distance: float = 0.075
    seed: int = 0
    fpfh: FPFHConfig = field(default_factory=FPFHConfig)


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion(s) src -> dst. src, dst [..., n x 3] -> R [..., 3 x 3], t [..., 3]
    with dst ~ src @ R^T + t (reflections corrected)."""
    mu_s, mu_d = src.mean(axis=-2, keepdims=True), dst.mean(axis=-2, keepdims=True)
    h = np.swapaxes(src - mu_s, -1, -2) @ (dst - mu_d)
    u, _, vt = np.linalg.svd(h)
    sign = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(u.shape[:-1])
    fix[..., -1] = sign
    rot = np.swapaxes(vt, -1, -2) @ (fix[..., :, None] * np.swapaxes(u, -1, -2))
    t = mu_d[..., 0, :] - np.einsum("...ij,...j->...i", rot, mu_s[..., 0, :])
    return rot, t


def mutual_matches(feat_a: np.ndarray, feat_b: np.ndarray) -> np.ndarray:
    """[P x 2] int rows (i in a, j in b) that are each other's nearest neighbour in feature space."""
    _, ab = cKDTree(feat_b).query(feat_a, k=1)
    _, ba = cKDTree(feat_a).query(feat_b, k=1)
    rows = np.arange(feat_a.shape[0])
    keep = ba[ab] == rows
    return np.stack([rows[keep], ab[keep]], axis=1)


def ransac_inliers(src: np.ndarray, dst: np.ndarray, cfg: GeometricConfig) -> int:
    """Inlier count of the best rigid motion for putative pairs src[i] <-> dst[i] ([P x 3] each)."""
    n = src.shape[0]
    if n < 3:
        return 0
    rng = np.random.default_rng(cfg.seed)
    picks = np.stack([rng.choice(n, size=3, replace=False) for _ in range(cfg.iterations)])
    rot, t = kabsch(src[picks], dst[picks])  # [I x 3 x 3], [I x 3]
    moved = np.einsum("ijk,pk->ipj", rot, src) + t[:, None, :]
    counts = (np.linalg.norm(moved - dst[None], axis=2) < cfg.inlier_distance).sum(axis=1)
    best = int(np.argmax(counts))
    inl = np.linalg.norm(moved[best] - dst, axis=1) < cfg.inlier_distance
    if inl.sum() >= 3:
        r, tt = kabsch(src[inl], dst[inl])
        inl = np.linalg.norm(src @ r.T + tt - dst, axis=1) < cfg.inlier_distance
    return int(inl.sum())


class GeometricReranker:
    """Scores candidates of a query by RANSAC inliers; FPFH features are computed once per frame.

    frames: frame key -> (xyz [N x 3], normals [N x 3]).
    """

    def __init__(self, cfg: GeometricConfig | None = None) -> None:
        self.cfg = GeometricConfig() if cfg is None else cfg
        self._features: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def features(self, key: int, xyz: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(xyz, fpfh) of a frame, computed on the first call for key."""
        if key not in self._features:
            self._features[key] = (np.asarray(xyz, np.float64), fpfh(xyz, normals, self.cfg.fpfh))
        return self._features[key]

    def score(self, query: tuple[np.ndarray, np.ndarray], candidate: tuple[np.ndarray, np.ndarray]) -> float:
        """Inliers of the query -> candidate motion; both as returned by features()."""
        (q_xyz, q_f), (c_xyz, c_f) = query, candidate
        pairs = mutual_matches(q_f, c_f)
        if len(pairs) < 3:
            return 0.0
        return float(ransac_inliers(q_xyz[pairs[:, 0]], c_xyz[pairs[:, 1]], self.cfg))
