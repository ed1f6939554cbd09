"""The pose pipeline for one query and its candidates: centre matches -> RANSAC -> ICP -> confidence.

For one candidate (a stored frame): the query's SCC centres are paired with the candidate's by feature
similarity, RANSAC fits the query camera -> candidate camera motion to those pairs, point-to-plane ICP
refines it on the frames' points, and the result is chained with the candidate's stored camera -> map
pose to give the query camera -> map pose:

    T_query_to_map = T_candidate_to_map @ T_query_to_candidate

Poses are [4 x 4] float64 camera -> map, metres, OpenCV camera axes. For several candidates,
``estimate_poses`` runs the pipeline per candidate and ``combine_estimates`` keeps the consensus.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from model.geometry.registration.confidence import ConfidenceConfig, pose_confidence
from model.geometry.registration.consensus import ConsensusConfig, ConsensusResult, combine_poses
from model.geometry.registration.correspondences import MatchConfig, match_centres
from model.geometry.registration.errors import DegenerateRegistrationError, InvalidRegistrationInputError
from model.geometry.registration.icp import ICPConfig, ICPTarget, icp
from model.geometry.registration.inputs import as_points, as_rigid
from model.geometry.registration.ransac import RansacConfig, ransac


@dataclass(frozen=True)
class PoseConfig:
    """Everything the pose pipeline needs; frozen, so a calibrated config can be stored and loaded.

    min_inliers: fewer RANSAC inliers than this is a failure (a handful of centres can fit anything).
    min_fitness: a refined pose explaining less than this share of the query points is a failure.
    """

    match: MatchConfig = field(default_factory=MatchConfig)
    ransac: RansacConfig = field(default_factory=RansacConfig)
    icp: ICPConfig = field(default_factory=ICPConfig)
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    consensus: ConsensusConfig = field(default_factory=ConsensusConfig)
    min_inliers: int = 5
    min_fitness: float = 0.1

    def __post_init__(self) -> None:
        if self.min_inliers < 3 or not 0 <= self.min_fitness <= 1:
            raise ValueError("need min_inliers >= 3 and 0 <= min_fitness <= 1")


@dataclass(frozen=True, eq=False)
class FrameGeometry:
    """What the pose pipeline needs of one frame (query or stored candidate), in its camera frame.

    centre_xyz [M x 3]: positions of the SCC centres, metres.
    centre_features [M x C] or None: their features (any float dtype; None when a similarity matrix is
        given to estimate_pose instead).
    points [N x 3] or None: the frame's points (a few thousand; float32 is fine). Required of the query;
        a candidate may leave it None when its cached ICPTarget is passed to estimate_pose.
    normals [N x 3] or None: unit normals of the points facing the frame's camera. Candidate side:
        the point-to-plane normals (estimated when missing). Query side (optional): ICP drops pairs with
        disagreeing normals.
    pose [4 x 4] or None: the stored camera -> map pose (candidates only).
    """

    centre_xyz: np.ndarray
    points: np.ndarray | None = None
    centre_features: np.ndarray | None = None
    normals: np.ndarray | None = None
    pose: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """The outcome for one query / candidate pair.

    success: a pose was found and passed the gates; otherwise ``failure`` says why and confidence is 0.
    query_to_candidate [4 x 4] or None: query camera -> candidate camera (None on failure).
    pose [4 x 4] or None: query camera -> map (None on failure or when the candidate has no pose).
    correspondences: putative centre pairs; inliers: RANSAC inliers among them;
    inlier_mask [P] bool over the pairs (empty when RANSAC did not run).
    fitness, rmse: ICP's share of query points with a candidate point within the final gate, and the
        point-to-plane RMS residual (metres) of those pairs; NaN when ICP did not run.
    confidence in [0, 1] (see confidence.py).
    ransac_iterations, icp_iterations: work done; timing_ms: per stage ("match", "ransac", "icp").
    """

    success: bool
    query_to_candidate: np.ndarray | None
    pose: np.ndarray | None
    correspondences: int
    inliers: int
    inlier_mask: np.ndarray
    fitness: float
    rmse: float
    confidence: float
    failure: str | None = None
    ransac_iterations: int = 0
    icp_iterations: int = 0
    timing_ms: dict[str, float] = field(default_factory=dict)

    @property
    def T_query_to_candidate(self) -> np.ndarray | None:  # noqa: N802 (the usual name of a transform)
        """Alias of query_to_candidate."""
        return self.query_to_candidate


def _failure(reason: str, **values: object) -> PoseEstimate:
    """A PoseEstimate with success False, no pose and confidence 0, keeping the measured values."""
    base = {
        "correspondences": 0,
        "inliers": 0,
        "inlier_mask": np.zeros(0, dtype=bool),
        "fitness": float("nan"),
        "rmse": float("nan"),
    }
    base.update(values)
    return PoseEstimate(
        success=False, query_to_candidate=None, pose=None, confidence=0.0, failure=reason, **base
    )


def estimate_pose(
    query: FrameGeometry,
    candidate: FrameGeometry,
    cfg: PoseConfig | None = None,
    *,
    similarity: np.ndarray | None = None,
    target: ICPTarget | None = None,
) -> PoseEstimate:
    """The query's pose from one candidate (see the module docstring).

    similarity [M x K] (optional): centre similarities (e.g. the CSCC correlation) used instead of the
    cosine of the centre features. target: the candidate's ICPTarget when the caller caches it (its
    k-d tree); built from candidate.points / normals otherwise.
    Malformed input (shapes, NaN/inf, a non-rigid pose) raises InvalidRegistrationInputError; input that
    does not determine a pose returns a PoseEstimate with success False and the reason in ``failure``.
    """
    cfg = PoseConfig() if cfg is None else cfg
    timing: dict[str, float] = {}
    start = time.perf_counter()
    candidate_pose = None if candidate.pose is None else as_rigid(candidate.pose, "candidate pose")
    if query.points is None:
        raise InvalidRegistrationInputError("the query has no points to refine the pose with")
    query_points = as_points(query.points, "query points")
    matches = match_centres(
        query.centre_xyz,
        candidate.centre_xyz,
        query_features=query.centre_features,
        candidate_features=candidate.centre_features,
        similarity=similarity,
        cfg=cfg.match,
    )
    timing["match"] = (time.perf_counter() - start) * 1e3
    start = time.perf_counter()
    try:
        coarse = ransac(matches.query_xyz, matches.candidate_xyz, cfg.ransac)
    except DegenerateRegistrationError as err:
        timing["ransac"] = (time.perf_counter() - start) * 1e3
        return _failure(str(err), correspondences=len(matches), timing_ms=timing)
    timing["ransac"] = (time.perf_counter() - start) * 1e3
    common = {
        "correspondences": len(matches),
        "inliers": coarse.num_inliers,
        "inlier_mask": coarse.inlier_mask,
        "ransac_iterations": coarse.iterations,
        "timing_ms": timing,
    }
    if coarse.num_inliers < cfg.min_inliers:
        return _failure(
            f"only {coarse.num_inliers} RANSAC inliers among {len(matches)} centre pairs "
            f"(need {cfg.min_inliers})",
            **common,
        )
    start = time.perf_counter()
    try:
        if target is None:
            if candidate.points is None:
                raise InvalidRegistrationInputError("the candidate has no points to refine the pose on")
            target = ICPTarget(candidate.points, candidate.normals)
        fine = icp(query_points, target, coarse.transform, cfg.icp, query_normals=query.normals)
    except DegenerateRegistrationError as err:
        timing["icp"] = (time.perf_counter() - start) * 1e3
        return _failure(str(err), **common)
    timing["icp"] = (time.perf_counter() - start) * 1e3
    common.update(fitness=fine.fitness, rmse=fine.rmse, icp_iterations=fine.iterations)
    if fine.fitness < cfg.min_fitness:
        return _failure(
            f"the refined pose explains only {fine.fitness:.0%} of the query points "
            f"(need {cfg.min_fitness:.0%}): too little overlap",
            **common,
        )
    confidence = pose_confidence(coarse.num_inliers, len(matches), fine.fitness, fine.rmse, cfg.confidence)
    pose = None if candidate_pose is None else candidate_pose @ fine.transform
    return PoseEstimate(
        success=True, query_to_candidate=fine.transform, pose=pose, confidence=confidence, **common
    )


def estimate_poses(
    query: FrameGeometry,
    candidates: Sequence[FrameGeometry],
    cfg: PoseConfig | None = None,
    *,
    similarities: Sequence[np.ndarray | None] | None = None,
    targets: Sequence[ICPTarget | None] | None = None,
) -> list[PoseEstimate]:
    """estimate_pose of the query against each candidate (similarities / targets: one per candidate)."""
    cfg = PoseConfig() if cfg is None else cfg
    count = len(candidates)
    sims = [None] * count if similarities is None else list(similarities)
    tgts = [None] * count if targets is None else list(targets)
    if len(sims) != count or len(tgts) != count:
        raise InvalidRegistrationInputError("give one similarity and one target per candidate (or none)")
    return [
        estimate_pose(query, cand, cfg, similarity=sim, target=tgt)
        for cand, sim, tgt in zip(candidates, sims, tgts, strict=True)
    ]


def combine_estimates(
    estimates: Sequence[PoseEstimate], cfg: ConsensusConfig | None = None
) -> ConsensusResult | None:
    """Consensus of the successful estimates that carry a map pose (indices refer to ``estimates``);
    None when there is none."""
    usable = [i for i, est in enumerate(estimates) if est.success and est.pose is not None]
    if not usable:
        return None
    poses = np.stack([estimates[i].pose for i in usable])
    result = combine_poses(poses, [estimates[i].confidence for i in usable], cfg)
    return ConsensusResult(
        pose=result.pose,
        members=np.asarray(usable, dtype=np.int64)[result.members],
        agreeing=result.agreeing,
        confidence=result.confidence,
    )
