"""Seeded RANSAC over 3D-3D correspondences: minimal 3-point samples, vectorised hypothesis scoring.

Hypotheses are drawn and scored a chunk at a time in single array operations (sampling, a length
pre-test, a closed-form fit of each triple, the residuals of every pair under every hypothesis). The best hypothesis
by MSAC cost (sum of squared residuals truncated at the threshold, which ranks ties in inlier count by
how tight they are) wins; sampling stops once the standard bound says a better one is unlikely to be
missed, then the transform is refitted on its inliers until the inlier set stops changing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.geometry.registration.errors import DegenerateRegistrationError, InvalidRegistrationInputError
from model.geometry.registration.inputs import as_points
from model.geometry.registration.rigid import kabsch, triangle_transforms


@dataclass(frozen=True)
class RansacConfig:
    """RANSAC settings.

    inlier_threshold: metres; a pair is an inlier when |R q + t - c| <= this. The pairs are SCC centres
        picked independently in each frame (farthest point samples ~0.2-0.3 m apart over a room-sized
        view), so the two ends of a right pair are the same surface patch but not the same point: the
        default 0.12 m admits them; ICP then brings the pose to centimetres.
    max_iterations: most hypotheses drawn.
    confidence: stop once the chance of never having drawn an all-inlier sample, given the best inlier
        ratio so far, is below 1 - confidence.
    chunk: hypotheses drawn and scored per array operation (the early-termination granularity).
    min_inliers: fewer inliers than this under the best hypothesis is a failure (3 = the sample alone).
    refit_iterations: refits on the inlier set (least squares) after the search.
    seed: seeds the sampler, so the same input always gives the same result.
    """

    inlier_threshold: float = 0.12
    max_iterations: int = 1000
    confidence: float = 0.999
    chunk: int = 64
    min_inliers: int = 3
    refit_iterations: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.inlier_threshold > 0 or not 0 < self.confidence < 1:
            raise ValueError("inlier_threshold must be > 0 and confidence in (0, 1)")
        if self.max_iterations < 1 or self.chunk < 1 or self.min_inliers < 3 or self.refit_iterations < 0:
            raise ValueError("max_iterations, chunk >= 1, min_inliers >= 3, refit_iterations >= 0")


@dataclass(frozen=True, eq=False)
class RansacResult:
    """transform [4 x 4] float64 (query -> candidate); inlier_mask [P] bool over the correspondences;
    num_inliers; rmse (metres, of the inlier residuals); iterations (hypotheses drawn)."""

    transform: np.ndarray
    inlier_mask: np.ndarray
    num_inliers: int
    rmse: float
    iterations: int


def required_iterations(inlier_ratio: float, confidence: float, sample_size: int = 3) -> float:
    """Hypotheses needed to draw at least one all-inlier sample with the given confidence (inf if ratio 0)."""
    good = inlier_ratio**sample_size
    if good <= 0.0:
        return math.inf
    if good >= 1.0:
        return 1.0
    return math.log(1.0 - confidence) / math.log(1.0 - good)


def sample_triplets(rng: np.random.Generator, n: int, count: int) -> np.ndarray:
    """count uniform samples of 3 distinct indices in [0, n) -> [count x 3] int64 (n >= 3)."""
    a = rng.integers(0, n, size=count)
    b = rng.integers(0, n - 1, size=count)
    c = rng.integers(0, n - 2, size=count)
    b += b >= a
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c += c >= lo
    c += c >= hi
    return np.stack([a, b, c], axis=1)


def _residuals(
    rotations: np.ndarray, translations: np.ndarray, src: np.ndarray, dst: np.ndarray
) -> np.ndarray:
    """Squared residuals [H x P] of every pair src/dst [P x 3] under H hypotheses."""
    h = rotations.shape[0]
    # One [P x 3] @ [3 x 3H] product moves every point under every hypothesis; 20x faster than einsum.
    moved = (src @ rotations.transpose(2, 0, 1).reshape(3, 3 * h)).reshape(src.shape[0], h, 3)
    moved += translations[None] - dst[:, None]
    return np.einsum("phi,phi->hp", moved, moved)


def ransac(query_xyz: np.ndarray, candidate_xyz: np.ndarray, cfg: RansacConfig | None = None) -> RansacResult:
    """Robust rigid transform T with candidate ~ T query from putative pairs query_xyz/candidate_xyz [P x 3].

    Raises InvalidRegistrationInputError (shapes, NaN) and DegenerateRegistrationError (fewer than 3 pairs,
    no non-degenerate sample, fewer than cfg.min_inliers inliers).
    """
    cfg = RansacConfig() if cfg is None else cfg
    src = as_points(query_xyz, "query correspondence xyz")
    dst = as_points(candidate_xyz, "candidate correspondence xyz")
    if src.shape != dst.shape:
        raise InvalidRegistrationInputError(f"query {src.shape} and candidate {dst.shape} pairs must match")
    n = src.shape[0]
    if n < 3:
        raise DegenerateRegistrationError(f"RANSAC needs at least 3 correspondences, got {n}")
    rng = np.random.default_rng(cfg.seed)
    thr2 = cfg.inlier_threshold**2
    # Side lengths are preserved by a rigid motion; a sample whose sides disagree by more than the two
    # ends' tolerance cannot be all inliers, and is dropped before the (costlier) fit.
    slack = 2.0 * cfg.inlier_threshold
    best_cost, best_count, best_r, best_t = math.inf, 0, None, None
    drawn = 0
    while drawn < cfg.max_iterations:
        count = min(cfg.chunk, cfg.max_iterations - drawn)
        idx = sample_triplets(rng, n, count)
        drawn += count
        s, d = src[idx], dst[idx]  # [H x 3 x 3]
        ds = np.linalg.norm(s - s[:, [1, 2, 0]], axis=2)
        dd = np.linalg.norm(d - d[:, [1, 2, 0]], axis=2)
        keep = (np.abs(ds - dd) <= slack).all(axis=1)
        if keep.any():
            rotations, translations, ok = triangle_transforms(s[keep], d[keep])
            rotations, translations = rotations[ok], translations[ok]
            if rotations.shape[0]:
                sq = _residuals(rotations, translations, src, dst)
                costs = np.minimum(sq, thr2).sum(axis=1)
                h = int(costs.argmin())
                if costs[h] < best_cost:
                    best_cost = float(costs[h])
                    best_count = int((sq[h] <= thr2).sum())
                    best_r, best_t = rotations[h], translations[h]
        if drawn >= required_iterations(best_count / n, cfg.confidence):
            break
    if best_r is None:
        raise DegenerateRegistrationError(
            f"no non-degenerate, length-consistent 3-point sample among {n} correspondences "
            f"({drawn} drawn): the points are collinear or the pairs are inconsistent"
        )
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = best_r, best_t
    mask = _inliers(transform, src, dst, thr2)
    for _ in range(cfg.refit_iterations):
        if mask.sum() < 3:
            break
        try:
            refit = kabsch(src[mask], dst[mask])
        except DegenerateRegistrationError:
            break
        new_mask = _inliers(refit, src, dst, thr2)
        if new_mask.sum() < mask.sum():
            break
        transform, stable, mask = refit, bool((new_mask == mask).all()), new_mask
        if stable:
            break
    num = int(mask.sum())
    if num < cfg.min_inliers:
        raise DegenerateRegistrationError(
            f"RANSAC found only {num} inliers among {n} correspondences (need {cfg.min_inliers}) "
            f"within {cfg.inlier_threshold} m"
        )
    moved = src[mask] @ transform[:3, :3].T + transform[:3, 3]
    rmse = float(np.sqrt(np.mean(np.sum((moved - dst[mask]) ** 2, axis=1))))
    return RansacResult(transform=transform, inlier_mask=mask, num_inliers=num, rmse=rmse, iterations=drawn)


def _inliers(transform: np.ndarray, src: np.ndarray, dst: np.ndarray, thr2: float) -> np.ndarray:
    """[P] bool: pairs within the threshold under transform [4 x 4]."""
    moved = src @ transform[:3, :3].T + transform[:3, 3]
    return np.sum((moved - dst) ** 2, axis=1) <= thr2
