"""ICP on real, preprocessed RGB-D frames recovers the ground-truth relative pose (TUM fr1/xyz, ICL-NUIM)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.geometry.pose import rigid_inverse
from model.geometry.registration import ICPConfig, ICPTarget, icp, pose_error
from model.geometry.registration.synthetic import random_motion

TUM_XYZ = ("tum", "tum/rgbd_dataset_freiburg1_xyz_first10")
ICL = ("redwood", "icl_nuim/livingroom1_clean_micro")


def _pair(shared_data: Path, layout: tuple[str, str], first: int, second: int):
    """(candidate NetworkInput, query NetworkInput, true query -> candidate motion [4 x 4])."""
    from model.data.sources import open_source
    from model.geometry.preprocess import preprocess_frame

    name, folder = layout
    path = shared_data / folder
    if not path.is_dir():
        pytest.skip(f"{path} not found; set PLACEREC_SHARED_DATA")
    source = open_source(name, path, load_color=False)
    cand_frame, query_frame = source[first], source[second]
    truth = rigid_inverse(cand_frame.pose) @ query_frame.pose
    return preprocess_frame(cand_frame), preprocess_frame(query_frame), truth


@pytest.mark.data
@pytest.mark.parametrize(
    ("layout", "first", "second", "max_cm", "max_deg"),
    [(TUM_XYZ, 0, 5, 3.0, 2.0), (TUM_XYZ, 0, 9, 3.0, 2.5), (ICL, 0, 20, 2.0, 1.0)],
)
def test_icp_from_identity_recovers_the_ground_truth(
    shared_data: Path, layout, first: int, second: int, max_cm: float, max_deg: float
) -> None:
    cand, query, truth = _pair(shared_data, layout, first, second)
    start_t, start_r = pose_error(np.eye(4), truth)
    result = icp(
        query.xyz,
        ICPTarget(cand.xyz, cand.normals),
        None,
        ICPConfig(max_iterations=40),
        query_normals=query.normals,
    )
    t_err, r_err = pose_error(result.transform, truth)
    assert t_err * 100 < max_cm and r_err < max_deg, (t_err, r_err)
    assert t_err < start_t and r_err < start_r  # it moved toward the truth, not just stayed put
    assert result.fitness > 0.8 and result.rmse < 0.015


@pytest.mark.data
def test_icp_from_a_perturbed_ground_truth_returns_to_it(shared_data: Path) -> None:
    cand, query, truth = _pair(shared_data, TUM_XYZ, 0, 5)
    target = ICPTarget(cand.xyz)  # normals estimated here, as for a stored frame without them
    errors = []
    for seed in range(3):
        start = random_motion(4.0, 0.06, np.random.default_rng(seed)) @ truth
        result = icp(query.xyz, target, start, query_normals=query.normals)
        errors.append(pose_error(result.transform, truth))
    t_errs, r_errs = np.array(errors).T
    assert t_errs.max() < 0.03 and r_errs.max() < 2.0, errors
    # From three starts 6 cm / 4 degrees apart it lands in the same place (the basin is the truth's).
    assert t_errs.max() - t_errs.min() < 0.01


@pytest.mark.data
def test_the_pipeline_on_real_centres_gives_the_query_map_pose(shared_data: Path) -> None:
    """Real geometry, oracle-like features: the centres are the frames' own level-3 FPS points (100, picked
    independently in each frame, so a right pair is only the same patch), paired by giving matching
    features to query centres whose true position lies within 15 cm of a candidate centre, plus 30 %
    of the query centres with a wrong partner's feature."""
    from model.data.sources import open_source
    from model.geometry.preprocess import preprocess_frame
    from model.geometry.registration import FrameGeometry, estimate_pose
    from model.geometry.registration.rigid import transform_points

    path = shared_data / TUM_XYZ[1]
    if not path.is_dir():
        pytest.skip(f"{path} not found; set PLACEREC_SHARED_DATA")
    source = open_source("tum", path, load_color=False)
    cand_frame, query_frame = source[0], source[9]
    cand, query = preprocess_frame(cand_frame), preprocess_frame(query_frame)
    truth = rigid_inverse(cand_frame.pose) @ query_frame.pose
    c_xyz, q_xyz = cand.level_points(3)[:, :3], query.level_points(3)[:, :3]
    rng = np.random.default_rng(0)
    c_feat = rng.normal(size=(len(c_xyz), 64))
    dist = np.linalg.norm(transform_points(truth, q_xyz)[:, None] - c_xyz[None], axis=2)
    partner = dist.argmin(axis=1)
    right = dist.min(axis=1) < 0.15
    wrong = rng.random(len(q_xyz)) < 0.3
    partner[wrong] = rng.integers(0, len(c_xyz), wrong.sum())
    q_feat = np.where((right | wrong)[:, None], c_feat[partner], rng.normal(size=(len(q_xyz), 64)))
    q_feat = q_feat + 0.05 * rng.normal(size=q_feat.shape)
    est = estimate_pose(
        FrameGeometry(centre_xyz=q_xyz, centre_features=q_feat, points=query.xyz, normals=query.normals),
        FrameGeometry(
            centre_xyz=c_xyz,
            centre_features=c_feat,
            points=cand.xyz,
            normals=cand.normals,
            pose=cand_frame.pose,
        ),
    )
    assert est.success, est.failure
    t_err, r_err = pose_error(est.pose, query_frame.pose)
    assert t_err < 0.03 and r_err < 2.5, (t_err, r_err)
    assert est.confidence > 0.8
