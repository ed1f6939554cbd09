"""Geometric verification of retrieved candidates with RGB-D keypoints, and the refined pose.

For the best ``candidates`` reranked map frames (cheap first, full work only for the few that earn it):

1. match the query's ORB descriptors with each candidate's stored ones (``keypoints.QueryMatcher``,
   the query indexed once) and count the matches;
2. for the ``hypotheses`` candidates with the most matches (and at least ``min_matches``): 3-point
   RANSAC + Kabsch on the matches' 3D positions (``ransac``; a 3 cm gate: both ends of a right match are
   the same surface point, up to depth noise);
3. the hypothesis with the most inliers is refined by point-to-plane ICP of the query's points against
   the candidate's stored points (``icp``). ICP runs on voxel averages (~3.5 cm cells), which pull a
   pose that keypoints already fix to millimetres by a centimetre or two on flat scenes, so the refined
   pose is kept only while it still explains the keypoint inliers (their RMS residual under it at most
   ``keep_refined_within`` x that under the RANSAC pose, or under the inlier gate); otherwise the RANSAC
   pose stands. Either way ICP measures the evidence of the decision: the share of query points the
   pose puts on the candidate's surface (``icp_fitness``) and their point-to-plane RMS.

The candidate's stored camera -> map pose chained with query -> candidate gives the query's map pose.
``agreeing`` counts the RANSAC hypotheses whose map poses agree with the chosen one.

Measured on TUM sequences (map every 6th frame, queries 3 frames later; candidates from the served
ranking): keypoints alone put 97-100 % of the queries within 10 cm / 10 degrees on fr1/rpy, fr1/xyz
and fr3/teddy (median 4-11 mm), 59 % on the low-texture fr3/cabinet.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from model.geometry.registration.errors import DegenerateRegistrationError
from model.geometry.registration.icp import ICPConfig, ICPTarget, icp
from model.geometry.registration.keypoints import KeypointMatchConfig, QueryMatcher
from model.geometry.registration.ransac import RansacConfig, ransac
from model.geometry.registration.rigid import rotation_angle_deg


@dataclass(frozen=True)
class VerificationConfig:
    """Keypoint verification settings (distances in metres).

    candidates: reranked candidates whose keypoints are matched (the cheap step: against every
        ``count_stride``-th query keypoint).
    hypotheses: of those, the ones with the most matches that get RANSAC (a runner-up only with at
        least ``runner_up_share`` of the leader's matches, and only while the leader is not decisive:
        ``decisive_inliers`` inliers at an inlier ratio of at least 0.5).
    min_matches: fewer matches than this and a candidate gets no RANSAC (a handful fits anything).
    refine: run ICP on the best hypothesis (False: the RANSAC pose, no ICP evidence).
    keep_refined_within: see the module docstring.
    agree_translation, agree_rotation_deg: two hypotheses' map poses agree within these.
    """

    candidates: int = 5
    hypotheses: int = 2
    min_matches: int = 8
    match: KeypointMatchConfig = field(default_factory=KeypointMatchConfig)
    ransac: RansacConfig = field(
        default_factory=lambda: RansacConfig(inlier_threshold=0.03, max_iterations=300, chunk=32)
    )
    refine: bool = True
    icp: ICPConfig = field(
        default_factory=lambda: ICPConfig(
            max_correspondence_distance=0.05,
            initial_correspondence_distance=0.05,
            max_points=250,
            max_iterations=4,
        )
    )
    runner_up_share: float = 0.5
    count_stride: int = 2
    decisive_inliers: int = 60
    keep_refined_within: float = 1.5
    agree_translation: float = 0.1
    agree_rotation_deg: float = 5.0

    def __post_init__(self) -> None:
        if self.candidates < 1 or not 1 <= self.hypotheses <= self.candidates:
            raise ValueError("need candidates >= 1 and 1 <= hypotheses <= candidates")
        if self.min_matches < 3 or self.keep_refined_within < 1 or self.count_stride < 1:
            raise ValueError("need min_matches >= 3, keep_refined_within >= 1 and count_stride >= 1")


@dataclass(frozen=True, eq=False)
class KeypointCandidate:
    """A stored map frame as verification needs it (its camera frame).

    keypoint_xyz [K x 3], descriptors [K x 32] uint8, points [P x 3] and normals [P x 3] (the stored
    preprocessed cloud), pose [4 x 4] camera -> map.
    """

    frame_id: str
    keypoint_xyz: np.ndarray
    descriptors: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    pose: np.ndarray


@dataclass(frozen=True, eq=False)
class CandidateVerification:
    """One candidate's outcome: matches counted; RANSAC (inliers, transform) if it was a hypothesis."""

    index: int
    matches: int
    inliers: int = 0
    query_to_candidate: np.ndarray | None = None
    pose: np.ndarray | None = None
    failure: str | None = None

    @property
    def inlier_ratio(self) -> float:
        return self.inliers / self.matches if self.matches else 0.0


@dataclass(frozen=True, eq=False)
class Verification:
    """The outcome over all candidates.

    best: index (into the candidates) of the chosen hypothesis, or None when none had a pose.
    pose [4 x 4] query camera -> map (None without best); query_to_candidate likewise.
    matches, inliers of the best; icp_fitness, icp_rmse: ICP's evidence for the best (NaN when ICP did
    not run or failed); refined: the ICP pose was kept; agreeing: hypotheses agreeing with the best
    (itself included); per_candidate: every candidate's counts; failure: why there is no pose.
    """

    best: int | None
    pose: np.ndarray | None
    query_to_candidate: np.ndarray | None
    matches: int
    inliers: int
    icp_fitness: float
    icp_rmse: float
    refined: bool
    agreeing: int
    per_candidate: list[CandidateVerification]
    failure: str | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)

    @property
    def inlier_ratio(self) -> float:
        return self.inliers / self.matches if self.matches else 0.0


def _agree(a: np.ndarray, b: np.ndarray, cfg: VerificationConfig) -> bool:
    rel = np.linalg.inv(a) @ b
    return bool(
        np.linalg.norm(rel[:3, 3]) <= cfg.agree_translation
        and rotation_angle_deg(rel[:3, :3]) <= cfg.agree_rotation_deg
    )


def _rms(transform: np.ndarray, src: np.ndarray, dst: np.ndarray) -> float:
    moved = src @ transform[:3, :3].T + transform[:3, 3]
    return float(np.sqrt(np.mean(np.sum((moved - dst) ** 2, axis=1))))


def verify_candidates(
    query_keypoint_xyz: np.ndarray,
    query_descriptors: np.ndarray,
    query_points: np.ndarray,
    query_normals: np.ndarray | None,
    candidates: Sequence[KeypointCandidate],
    cfg: VerificationConfig | None = None,
) -> Verification:
    """Verify the first ``cfg.candidates`` candidates (best first) and refine the best (module docstring)."""
    cfg = VerificationConfig() if cfg is None else cfg
    timing: dict[str, float] = {}
    start = time.perf_counter()
    chosen = list(candidates[: cfg.candidates])
    matcher = QueryMatcher(query_descriptors, cfg.match)
    # Counting (which candidates deserve RANSAC) uses every `count_stride`-th query keypoint: the counts
    # rank the candidates alike at a fraction of the cost; the hypotheses are then matched in full.
    counter = (
        matcher if cfg.count_stride == 1 else QueryMatcher(query_descriptors[:: cfg.count_stride], cfg.match)
    )
    counts = [len(counter.match(c.descriptors)[0]) for c in chosen]
    outcomes = [CandidateVerification(i, n) for i, n in enumerate(counts)]
    ranked = sorted(range(len(chosen)), key=lambda i: -counts[i])[: cfg.hypotheses]
    # A runner-up with far fewer matches than the leader rarely has more inliers: not worth a RANSAC.
    ranked = [i for i in ranked if counts[i] >= cfg.runner_up_share * counts[ranked[0]]]
    pairs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i in ranked:
        pairs[i] = matcher.match(chosen[i].descriptors)
        counts[i] = len(pairs[i][0])
    timing["match"] = (time.perf_counter() - start) * 1e3
    start = time.perf_counter()
    masks: dict[int, np.ndarray] = {}
    leader: CandidateVerification | None = None
    for i in ranked:
        if leader is not None and leader.inliers >= cfg.decisive_inliers and leader.inlier_ratio >= 0.5:
            break  # the leader is verified beyond doubt: a runner-up cannot change the answer's quality
        if counts[i] < cfg.min_matches:
            outcomes[i] = CandidateVerification(
                i, counts[i], failure=f"{counts[i]} keypoint matches (need {cfg.min_matches})"
            )
            continue
        qi, ci = pairs[i]
        try:
            result = ransac(query_keypoint_xyz[qi], chosen[i].keypoint_xyz[ci], cfg.ransac)
        except DegenerateRegistrationError as err:
            outcomes[i] = CandidateVerification(i, counts[i], failure=str(err))
            continue
        masks[i] = result.inlier_mask
        outcomes[i] = CandidateVerification(
            i,
            counts[i],
            inliers=result.num_inliers,
            query_to_candidate=result.transform,
            pose=np.asarray(chosen[i].pose, dtype=np.float64) @ result.transform,
        )
        leader = leader or outcomes[i]
    timing["ransac"] = (time.perf_counter() - start) * 1e3
    with_pose = [o for o in outcomes if o.pose is not None]
    if not with_pose:
        best_count = max(counts) if counts else 0
        failure = next((o.failure for o in outcomes if o.failure), None) or (
            f"at most {best_count} keypoint matches with any candidate (need {cfg.min_matches})"
        )
        return Verification(
            None, None, None, best_count, 0, float("nan"), float("nan"), False, 0, outcomes, failure, timing
        )
    best = max(with_pose, key=lambda o: (o.inliers, o.matches))
    agreeing = sum(_agree(best.pose, o.pose, cfg) for o in with_pose)  # type: ignore[arg-type]
    transform = best.query_to_candidate
    assert transform is not None
    fitness = rmse = float("nan")
    refined = False
    if cfg.refine:
        start = time.perf_counter()
        cand = chosen[best.index]
        try:
            fine = icp(
                query_points,
                ICPTarget(cand.points, cand.normals),
                transform,
                cfg.icp,
                query_normals=query_normals,
            )
            fitness, rmse = fine.fitness, fine.rmse
            qi, ci = pairs[best.index]
            mask = masks[best.index]
            src, dst = query_keypoint_xyz[qi][mask], cand.keypoint_xyz[ci][mask]
            before = _rms(transform, src, dst)
            after = _rms(fine.transform, src, dst)
            if after <= max(cfg.keep_refined_within * before, cfg.ransac.inlier_threshold / 2):
                transform, refined = fine.transform, True
        except DegenerateRegistrationError:
            fitness = 0.0
        timing["icp"] = (time.perf_counter() - start) * 1e3
    pose = np.asarray(chosen[best.index].pose, dtype=np.float64) @ transform
    return Verification(
        best=best.index,
        pose=pose,
        query_to_candidate=transform,
        matches=best.matches,
        inliers=best.inliers,
        icp_fitness=float(fitness),
        icp_rmse=float(rmse),
        refined=refined,
        agreeing=int(agreeing),
        per_candidate=outcomes,
        timing_ms=timing,
    )
