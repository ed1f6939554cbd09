"""6-DoF relocalization core (numpy + scipy only, never torch): a query's pose from its retrieved candidates,
with a confidence, and the open-set LOCALIZED / NOT_LOCALIZED decision.

Conventions: poses are [4 x 4] float64 camera -> map, metres, OpenCV camera axes (x right, y down,
z forward); a transform ``query_to_candidate`` maps query-camera coordinates to candidate-camera
coordinates, so the query's map pose is ``candidate.pose @ query_to_candidate``.

Main entry points (what the service imports)::

    from model.geometry.registration import (
        FrameGeometry, PoseConfig, PoseEstimate, estimate_pose, estimate_poses, combine_estimates,
        RejectionConfig, RejectionFeatures, decide, LocalizationStatus, ICPTarget,
    )

    query = FrameGeometry(centre_xyz=q_xyz, centre_features=q_feat, points=q_points)
    cand = FrameGeometry(centre_xyz=c_xyz, centre_features=c_feat, points=c_points, normals=c_normals,
                         pose=c_pose)
    est = estimate_pose(query, cand, PoseConfig())  # or similarity=<CSCC correlation [M x K]>
    if est.success:
        est.pose, est.confidence, est.inliers, est.fitness, est.rmse, est.timing_ms
    decision = decide(RejectionFeatures(rerank_score=s, global_score=g, inliers=est.inliers,
                                        fitness=est.fitness, rmse=est.rmse, agreeing=k), RejectionConfig())
    decision.status  # LocalizationStatus.LOCALIZED or NOT_LOCALIZED, decision.reasons

- ``estimate_pose(query, candidate, cfg, *, similarity=None, target=None) -> PoseEstimate``: centre pairs
  (correspondences.py) -> seeded vectorised RANSAC (ransac.py) -> robust point-to-plane ICP (icp.py)
  -> confidence (confidence.py) -> chained map pose. ``target``: a cached ICPTarget (k-d tree) of the
  candidate.
- ``estimate_poses`` (several candidates) and ``combine_estimates`` (consensus of agreeing poses,
  consensus.py; ``ConsensusResult.agreeing`` is the pose-consistency feature of the decision).
- ``decide(features, RejectionConfig) -> Decision`` and ``calibrate_rejection(in_map, out_of_map,
  target_precision=0.95) -> Calibration`` (openset.py); ``fit_confidence`` calibrates the confidence.

Errors (errors.py): malformed input (shapes, NaN/inf, non-rigid poses) raises
InvalidRegistrationInputError; input that does not determine a pose (fewer than 3 pairs, collinear
points, no consensus, no overlap) raises DegenerateRegistrationError from the building blocks
(``kabsch``, ``ransac``, ``icp``) and gives ``PoseEstimate(success=False, failure=<why>)`` from
``estimate_pose``. Both subclass model.geometry.errors.GeometryError.
"""

from model.geometry.registration.confidence import ConfidenceConfig, fit_confidence, pose_confidence
from model.geometry.registration.consensus import ConsensusConfig, ConsensusResult, combine_poses
from model.geometry.registration.correspondences import Correspondences, MatchConfig, match_centres
from model.geometry.registration.errors import (
    DegenerateRegistrationError,
    InvalidRegistrationInputError,
    RegistrationError,
)
from model.geometry.registration.estimate import (
    FrameGeometry,
    PoseConfig,
    PoseEstimate,
    combine_estimates,
    estimate_pose,
    estimate_poses,
)
from model.geometry.registration.icp import ICPConfig, ICPResult, ICPTarget, icp
from model.geometry.registration.openset import (
    Calibration,
    Decision,
    LocalizationStatus,
    RejectionConfig,
    RejectionFeatures,
    accept_mask,
    calibrate_rejection,
    decide,
)
from model.geometry.registration.ransac import RansacConfig, RansacResult, ransac
from model.geometry.registration.rigid import kabsch, pose_error, transform_points

__all__ = [
    "Calibration",
    "ConfidenceConfig",
    "ConsensusConfig",
    "ConsensusResult",
    "Correspondences",
    "Decision",
    "DegenerateRegistrationError",
    "FrameGeometry",
    "ICPConfig",
    "ICPResult",
    "ICPTarget",
    "InvalidRegistrationInputError",
    "LocalizationStatus",
    "MatchConfig",
    "PoseConfig",
    "PoseEstimate",
    "RansacConfig",
    "RansacResult",
    "RegistrationError",
    "RejectionConfig",
    "RejectionFeatures",
    "accept_mask",
    "calibrate_rejection",
    "combine_estimates",
    "combine_poses",
    "decide",
    "estimate_pose",
    "estimate_poses",
    "fit_confidence",
    "icp",
    "kabsch",
    "match_centres",
    "pose_confidence",
    "pose_error",
    "ransac",
    "transform_points",
]
