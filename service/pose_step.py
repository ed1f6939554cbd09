"""The pose stage of a query and the LOCALIZED / NOT_LOCALIZED decision (model.geometry.registration).

Two methods, both giving query camera -> candidate camera chained with the candidate's stored pose to
the query's camera -> map pose (4x4, metres, OpenCV axes):

* "keypoints" (`PoseStep.verify`, the default): the query's RGB-D keypoints are matched with the stored
  keypoints of the best reranked candidates, RANSAC on the best few, point-to-plane ICP of the best
  hypothesis on the candidate's stored points (registration.keypoint_pose). LOCALIZED when the
  evidence passes the model folder's calibrated `KeypointDecision` (model/localization.py;
  `Settings.keypoint_min_*` override it); `confidence` is that folder's calibrated probability that
  the pose is within 10 cm / 10 degrees.
* "centres" (`PoseStep.estimate`, geometry only: maps stored without keypoints, queries without
  colour): the query's SCC centres matched with the candidates' centres, RANSAC + ICP; LOCALIZED when
  the pose passes `RejectionConfig` (inliers, ICP fitness, rmse).

Without a pose (return_pose=false) the best match's score must reach the threshold of the ranking used
(`Settings.localize_threshold` for CSCC scores, `Settings.global_threshold` with rerank=false).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from model.geometry.preprocess import NetworkInput
from model.geometry.registration import (
    FrameGeometry,
    PoseConfig,
    RejectionConfig,
    RejectionFeatures,
    combine_estimates,
    decide,
    estimate_poses,
)
from model.geometry.registration.keypoint_pose import KeypointCandidate, VerificationConfig, verify_candidates
from model.geometry.registration.keypoints import FrameKeypoints
from model.localization import ConfidenceModel, KeypointDecision
from service.runtime import Embedding


@dataclass(frozen=True)
class PoseOutcome:
    """The pose answer of one query: pose (16 floats) or None, with its evidence and the time it took."""

    pose: tuple[float, ...] | None
    confidence: float
    inliers: int
    fitness: float
    rmse: float
    agreeing: int
    candidate: str | None
    failure: str | None
    timing_ms: dict[str, float] = field(default_factory=dict)
    method: str = "centres"
    matches: int = 0
    candidates_verified: int = 0
    refined: bool = False
    note: str | None = None
    # Keypoint method: the calibrated decision's verdict (None for the centre method, decided later).
    accepted: bool | None = None
    rejections: tuple[str, ...] = ()

    @property
    def inlier_ratio(self) -> float:
        return self.inliers / self.matches if self.matches else 0.0


@dataclass(frozen=True, eq=False)
class PoseCandidate:
    """A stored match as the pose stage needs it (its camera frame; arrays as the store returns them).

    centres [M x C] float16, centre_xyz [M x 3] float32, points [P x 9] float16 (xyz, normal, rgb),
    pose [4 x 4] float64 camera->map.
    """

    frame_id: str
    centres: np.ndarray
    centre_xyz: np.ndarray
    points: np.ndarray
    pose: np.ndarray


@dataclass(frozen=True)
class PoseStep:
    """Pose estimation over the top `candidates` matches, and the decision."""

    config: PoseConfig = field(default_factory=PoseConfig)
    rejection: RejectionConfig = field(default_factory=RejectionConfig)
    candidates: int = 1
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    keypoint_decision: KeypointDecision = field(default_factory=KeypointDecision)
    confidence: ConfidenceModel = field(default_factory=ConfidenceModel)

    def verify(
        self, query: FrameKeypoints, net: NetworkInput, candidates: list[KeypointCandidate]
    ) -> PoseOutcome:
        """The keypoint-verified pose against `candidates` (best first; the first
        `verification.candidates` are matched) and the calibrated verdict on it."""
        start = time.perf_counter()
        v = verify_candidates(
            query.xyz, query.descriptors, net.xyz, net.normals, candidates, self.verification
        )
        timing = {
            "verify": (time.perf_counter() - start) * 1000.0,
            **{f"verify_{k}": t for k, t in v.timing_ms.items()},
        }
        verified = min(len(candidates), self.verification.candidates)
        if v.pose is None:
            return PoseOutcome(
                pose=None,
                confidence=0.0,
                inliers=0,
                fitness=float("nan"),
                rmse=float("nan"),
                agreeing=0,
                candidate=None,
                failure=v.failure,
                timing_ms=timing,
                method="keypoints",
                matches=v.matches,
                candidates_verified=verified,
                accepted=False,
                rejections=(f"no pose: {v.failure}",) if v.failure else ("no pose",),
            )
        accepted, reasons = self.keypoint_decision.accepts(v.inliers, v.inlier_ratio, v.icp_fitness)
        assert v.best is not None
        return PoseOutcome(
            pose=tuple(float(x) for x in np.asarray(v.pose).reshape(16)),
            confidence=self.confidence.probability(v.inliers, v.inlier_ratio, v.icp_fitness),
            inliers=v.inliers,
            fitness=v.icp_fitness,
            rmse=v.icp_rmse,
            agreeing=v.agreeing,
            candidate=candidates[v.best].frame_id,
            failure=None,
            timing_ms=timing,
            method="keypoints",
            matches=v.matches,
            candidates_verified=verified,
            refined=v.refined,
            accepted=accepted,
            rejections=reasons,
        )

    def estimate(self, net: NetworkInput, emb: Embedding, matches: list[PoseCandidate]) -> PoseOutcome:
        """The query's pose from `matches` (best first; the first `candidates` are used)."""
        start = time.perf_counter()
        query = FrameGeometry(
            centre_xyz=emb.centre_xyz, centre_features=emb.centres, points=net.xyz, normals=net.normals
        )
        chosen = matches[: max(1, self.candidates)]
        candidates = [
            FrameGeometry(
                centre_xyz=r.centre_xyz,
                centre_features=r.centres.astype(np.float32),
                points=r.points[:, 0:3].astype(np.float32),
                normals=r.points[:, 3:6].astype(np.float32),
                pose=r.pose,
            )
            for r in chosen
        ]
        estimates = estimate_poses(query, candidates, self.config)
        timing = {"pose": (time.perf_counter() - start) * 1000.0}
        best = 0
        pose = estimates[0].pose if estimates[0].success else None
        confidence = estimates[0].confidence
        agreeing = 0
        if len(estimates) > 1:
            consensus = combine_estimates(estimates, self.config.consensus)
            if consensus is not None:
                best = int(consensus.members[0])
                pose, confidence, agreeing = consensus.pose, consensus.confidence, int(consensus.agreeing)
        est = estimates[best]
        return PoseOutcome(
            pose=None if pose is None else tuple(float(v) for v in np.asarray(pose).reshape(16)),
            confidence=float(confidence),
            inliers=int(est.inliers),
            fitness=float(est.fitness),
            rmse=float(est.rmse),
            agreeing=agreeing,
            candidate=chosen[best].frame_id if pose is not None else None,
            failure=None if pose is not None else est.failure,
            timing_ms=timing,
            matches=int(est.correspondences),
        )

    def decide(
        self,
        *,
        score: float | None,
        global_score: float | None,
        reranked: bool,
        score_threshold: float,
        pose: PoseOutcome | None,
    ) -> tuple[bool, tuple[str, ...]]:
        """(localized, reasons it is not) for the best match's scores and the pose (None: not asked)."""
        if score is None:
            return False, ("the map has no frames",)
        if pose is not None and pose.accepted is not None:
            return pose.accepted, pose.rejections
        if pose is not None:
            cfg = replace(self.rejection, min_rerank_score=None, min_global_score=None)
        else:
            cfg = replace(
                self.rejection.scores_only(),
                min_rerank_score=score_threshold if reranked else None,
                min_global_score=None if reranked else score_threshold,
            )
        features = RejectionFeatures(
            rerank_score=score if reranked else float("nan"),
            global_score=float("nan") if global_score is None else global_score,
            inliers=float("nan") if pose is None or pose.pose is None else pose.inliers,
            fitness=float("nan") if pose is None or pose.pose is None else pose.fitness,
            rmse=float("nan") if pose is None or pose.pose is None else pose.rmse,
            agreeing=float("nan") if pose is None else pose.agreeing,
            confidence=float("nan") if pose is None else pose.confidence,
        )
        decision = decide(features, cfg)
        reasons = decision.reasons
        if pose is not None and pose.pose is None and pose.failure:
            reasons = (f"no pose: {pose.failure}", *reasons)
        return decision.localized, tuple(reasons)
