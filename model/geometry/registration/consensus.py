"""Agreement between the poses that several candidates give for one query, and their combination.

When the query sees a mapped place, its top candidates usually are several stored frames of that place,
and each, chained with its own stored pose, should put the query camera at the same place in the map.
Poses that agree within a tolerance form a consensus; the largest (confidence-weighted) one wins, its
poses are averaged (weighted mean translation, chordal L2 mean rotation), and how many candidates back
it is a strong open-set cue: wrong matches rarely agree on a pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from model.geometry.registration.errors import InvalidRegistrationInputError


@dataclass(frozen=True)
class ConsensusConfig:
    """Two query poses (camera -> map) agree when their camera centres are within translation_tolerance
    metres and their orientations within rotation_tolerance_deg degrees."""

    translation_tolerance: float = 0.10
    rotation_tolerance_deg: float = 10.0

    def __post_init__(self) -> None:
        if not self.translation_tolerance > 0 or not 0 < self.rotation_tolerance_deg <= 180:
            raise ValueError("tolerances must be positive (rotation at most 180 degrees)")


@dataclass(frozen=True, eq=False)
class ConsensusResult:
    """pose [4 x 4] float64: the combined query camera -> map pose; members [S] int64: indices (into the
    poses given) that agree with it; agreeing: S - 1, how many other candidates back the best one;
    confidence: the highest member confidence, raised by each agreeing member as independent evidence
    (1 - prod(1 - c_i))."""

    pose: np.ndarray
    members: np.ndarray
    agreeing: int
    confidence: float


def pose_agreement(poses: np.ndarray, cfg: ConsensusConfig | None = None) -> np.ndarray:
    """[K x K] bool: which of the poses [K x 4 x 4] (camera -> map) agree pairwise (diagonal True)."""
    cfg = ConsensusConfig() if cfg is None else cfg
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (4, 4) or not np.isfinite(p).all():
        raise InvalidRegistrationInputError(f"poses must be finite [K x 4 x 4], got shape {p.shape}")
    centres = p[:, :3, 3]
    dist = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    # trace(Ri^T Rj) = 1 + 2 cos(angle): compare cosines, no arccos needed.
    traces = np.einsum("aji,bji->ab", p[:, :3, :3], p[:, :3, :3])
    cos_tol = np.cos(np.radians(cfg.rotation_tolerance_deg))
    return (dist <= cfg.translation_tolerance) & ((traces - 1.0) / 2.0 >= cos_tol - 1e-12)


def mean_pose(poses: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean [4 x 4] of poses [K x 4 x 4] with weights [K] > 0: mean translation and the rotation
    nearest (Frobenius) to the weighted sum of rotations (the chordal L2 mean)."""
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    summed = np.einsum("k,kij->ij", w, poses[:, :3, :3])
    u, _, vt = np.linalg.svd(summed)
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    out = np.eye(4)
    out[:3, :3] = (u * d) @ vt
    out[:3, 3] = w @ poses[:, :3, 3]
    return out


def combine_poses(
    poses: np.ndarray, confidences: np.ndarray | Sequence[float], cfg: ConsensusConfig | None = None
) -> ConsensusResult:
    """The consensus of K >= 1 query poses [K x 4 x 4] with confidences [K] in [0, 1].

    Each pose's support is the summed confidence of the poses that agree with it; the best-supported
    pose (ties: its own confidence, then the lower index) and the poses agreeing with it are averaged.
    """
    cfg = ConsensusConfig() if cfg is None else cfg
    conf = np.asarray(confidences, dtype=np.float64)
    agree = pose_agreement(poses, cfg)
    if conf.shape != (agree.shape[0],) or agree.shape[0] == 0:
        raise InvalidRegistrationInputError(
            f"need K >= 1 poses and K confidences, got {conf.shape}, {agree.shape}"
        )
    if not np.isfinite(conf).all() or (conf < 0).any() or (conf > 1).any():
        raise InvalidRegistrationInputError("confidences must lie in [0, 1]")
    support = agree.astype(np.float64) @ conf
    order = np.lexsort((np.arange(len(conf)), -conf, -support))
    best = int(order[0])
    members = np.flatnonzero(agree[best])
    pose = mean_pose(np.asarray(poses, dtype=np.float64)[members], np.maximum(conf[members], 1e-6))
    confidence = 1.0 - float(np.prod(1.0 - conf[members]))
    return ConsensusResult(pose=pose, members=members, agreeing=len(members) - 1, confidence=confidence)
