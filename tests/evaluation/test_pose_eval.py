"""Relocalization evaluation (model/evaluation/pose_eval.py): pose errors on hand-made poses with known
offsets, the predictions on a synthetic pair with a known motion, the report schema, and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model.evaluation.pose_eval import (
    FEATURE_NAMES,
    Embeddings,
    MapRun,
    PoseEvalConfig,
    PosePredictions,
    error_summary,
    pose_errors,
    pose_report,
    predict_poses,
    write_pose_report,
)
from model.geometry.registration.rigid import se3_exp
from model.geometry.registration.synthetic import make_pair
from model.ranking import RankingConfig


def _rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return se3_exp(np.r_[axis * np.deg2rad(deg), 0.0, 0.0, 0.0])[:3, :3]


def _pose(rot_axis: tuple[float, float, float], deg: float, t: tuple[float, float, float]) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = _rotation(np.array(rot_axis), deg)
    out[:3, 3] = t
    return out


def test_known_offset_gives_its_translation_and_rotation_error() -> None:
    gt = _pose((0.3, -1.0, 0.4), 37.0, (1.2, -0.4, 2.0))
    offset = _pose((1.0, 2.0, -0.5), 2.0, (0.0, 0.0, 0.0))
    offset[:3, 3] = np.array([0.6, -0.8, 0.0]) * 0.03  # 3 cm in the camera frame
    t, r = pose_errors((gt @ offset)[None], gt[None])
    assert t[0] == pytest.approx(0.03, abs=1e-9)
    assert r[0] == pytest.approx(2.0, abs=1e-6)


def test_missing_pose_counts_as_infinitely_wrong() -> None:
    gt = np.stack([np.eye(4), np.eye(4)])
    est = gt.copy()
    est[1] = np.nan
    t, r = pose_errors(est, gt)
    assert t[0] == 0.0 and r[0] == pytest.approx(0.0, abs=1e-6)
    assert np.isinf(t[1]) and np.isinf(r[1])
    with pytest.raises(ValueError):
        pose_errors(est[:1], gt)


def test_summary_medians_and_shares_within_thresholds() -> None:
    t = np.array([0.03, 0.07, 0.20, np.inf])
    r = np.array([2.0, 8.0, 1.0, np.inf])
    s = error_summary(t, r)
    assert s["queries"] == 4 and s["no_pose"] == 1
    assert s["median_translation_m"] == pytest.approx(0.135)
    assert s["median_rotation_deg"] == pytest.approx(5.0)
    assert s["median_translation_m_posed"] == pytest.approx(0.07)
    assert s["median_rotation_deg_posed"] == pytest.approx(2.0)
    assert s["within_5cm_5deg"] == 0.25
    assert s["within_10cm_10deg"] == 0.5
    # 4 cm but 6 deg misses 5 cm / 5 deg: both bounds must hold
    assert error_summary(np.array([0.04]), np.array([6.0]))["within_5cm_5deg"] == 0.0


class _Table:
    """The FrameTable surface predict_poses reads: network points, GT poses, the scene of each frame."""

    def __init__(self, points: list[np.ndarray], poses: list[np.ndarray]) -> None:
        self.points, self.poses = points, poses
        self.scene_of = np.zeros(len(points), np.int32)

    def network_points(self, frame: int) -> np.ndarray:
        return self.points[frame]

    def pose(self, frame: int) -> np.ndarray:
        return self.poses[frame]


def _nine(geo: object) -> np.ndarray:
    pts, normals = geo.points, geo.normals  # type: ignore[attr-defined]
    return np.concatenate([pts, normals, np.zeros_like(pts)], axis=1).astype(np.float32)


def test_predictions_rerank_then_recover_the_known_map_pose() -> None:
    pair = make_pair(outlier_ratio=0.3, seed=3, feature_dim=32)
    other = make_pair(outlier_ratio=0.3, seed=8, feature_dim=32)
    normals_q = pair.query.normals if pair.query.normals is not None else None
    assert normals_q is not None
    gt_query = pair.candidate.pose @ pair.query_to_candidate
    table = _Table(
        [_nine(pair.query), _nine(pair.candidate), _nine(other.candidate)],
        [gt_query, pair.candidate.pose, np.eye(4)],
    )
    # global retrieval prefers the unrelated frame 2; the reranker must put frame 1 first
    desc = np.array([[1.0, 0.0], [0.6, 0.8], [0.8, 0.6]], np.float32)
    emb = Embeddings(
        frames=np.arange(3),
        descriptor=desc,
        centres=np.stack(
            [pair.query.centre_features, pair.candidate.centre_features, other.candidate.centre_features]
        ),
        centre_xyz=np.stack([pair.query.centre_xyz, pair.candidate.centre_xyz, other.candidate.centre_xyz]),
    )

    def rerank(q: int, rows: np.ndarray) -> np.ndarray:
        return np.where(rows == 1, 0.9, 0.1)

    def coverage(q: int, frames: np.ndarray) -> np.ndarray:
        return np.where(frames == 1, 0.8, 0.0)

    cfg = PoseEvalConfig(consensus_top=2)
    preds = predict_poses(table, emb, rerank, np.array([0]), np.array([0, 1, 2]), coverage, cfg)
    assert preds.failure_top[0] == "" and preds.failure_oracle[0] == ""
    assert preds.candidates[0, 0] == 1 and preds.oracle[0] == 1
    for pose in (preds.pose_top, preds.pose_oracle, preds.pose_consensus):
        t, r = pose_errors(pose, preds.gt_pose)
        assert t[0] < 0.005 and r[0] < 0.3
    assert preds.features["rerank_score"][0] == pytest.approx(0.9)
    assert preds.features["global_score"][0] == pytest.approx(0.6)
    assert preds.features["inliers"][0] >= 50 and preds.features["fitness"][0] > 0.8
    assert set(preds.features) == set(FEATURE_NAMES)
    # Ranked as a fused model folder ranks: the score is 0.5 * cosine + 0.5 * reranker score.
    fused = PoseEvalConfig(consensus_top=2, ranking=RankingConfig(mode="fused"))
    preds = predict_poses(table, emb, rerank, np.array([0]), np.array([0, 1, 2]), coverage, fused)
    assert preds.features["rerank_score"][0] == pytest.approx(0.75)


def _hand_made(n: int, correct: bool, inliers: float, seed: int, in_map: bool) -> PosePredictions:
    rng = np.random.default_rng(seed)
    gt = np.stack([_pose((0.0, 0.0, 1.0), float(a), (float(a) * 0.01, 0.0, 0.0)) for a in range(n)])
    est = gt.copy()
    if not correct:
        est[:, :3, 3] += 0.5
    feats = {k: rng.uniform(0.2, 0.4, n) for k in FEATURE_NAMES}
    feats["inliers"] = inliers + rng.uniform(0, 5, n)
    feats["fitness"] = np.full(n, 0.9)
    feats["rmse"] = np.full(n, 0.01)
    return PosePredictions(
        queries=np.arange(n),
        candidates=np.tile(np.arange(3), (n, 1)),
        pose_top=est,
        pose_consensus=est,
        pose_oracle=gt,
        oracle=np.zeros(n, np.int64),
        gt_pose=gt if in_map else np.full_like(gt, np.nan),
        features=feats,
        consensus_agreeing=np.ones(n, np.int64),
        pose_ms=np.full(n, 3.0),
        failure_top=np.array([""] * (n - 1) + ["only 3 RANSAC inliers among 14 centre pairs (need 5)"]),
        failure_oracle=np.array([""] * n),
    )


def test_report_calibrates_on_one_map_and_measures_the_other(tmp_path: Path) -> None:
    maps = [
        MapRun("a", _hand_made(20, True, 40.0, 0, True), _hand_made(20, False, 5.0, 1, False), 30),
        MapRun("b", _hand_made(10, True, 30.0, 2, True), _hand_made(10, False, 3.0, 3, False), 12),
    ]
    cfg = PoseEvalConfig(rejection_features=("inliers",))
    report = pose_report(cfg, maps, ["a"])
    assert set(report["pose"]) == {"a", "b"}
    for block in report["pose"].values():
        assert block["top"]["within_5cm_5deg"] == 1.0 and block["oracle"]["median_translation_m"] == 0.0
    assert report["pose"]["b"]["failures_top"] == {"only N RANSAC inliers among N centre pairs (need N)": 1}
    rej = report["rejection"]
    assert rej["held_out_per_map"]["b"]["recall"] == 1.0
    assert rej["held_out_per_map"]["b"]["out_of_map_posed"] == 10
    # one inliers threshold per distinct value; the lowest accepts everything (precision 1/2)
    curve = rej["held_out_curves"]["inliers"]
    assert len(curve) == 20 and curve[0]["precision"] == 0.5 and curve[0]["recall"] == 1.0
    assert max(row["precision"] for row in curve) == 1.0
    assert rej["calibrated_on"] == ["a"] and rej["held_out"] == ["b"]
    assert 10.0 < rej["config"]["min_inliers"] <= 40.0
    held = rej["held_out_point"]
    assert held["precision"] == 1.0 and held["recall"] == 1.0 and held["out_of_map_rejected"] == 1.0
    assert [row["target"] for row in rej["sweep"]] == list(cfg.sweep)
    # The score-only point (requests without a pose) thresholds the ranking score and nothing else.
    score_cfg = rej["score_only"]["config"]
    assert all(v is None for k, v in score_cfg.items() if k != "min_rerank_score")
    assert set(rej["score_only"]) == {"config", "feasible", "calibration", "held_out"}
    assert "rerank_score" in rej["held_out_curves"]
    json_path, pngs = write_pose_report(report, tmp_path)
    loaded = json.loads(json_path.read_text())
    assert loaded["rejection"]["held_out_point"]["recall"] == 1.0
    assert [p.name for p in pngs] == ["pose_cdf.png", "rejection.png"] and all(
        p.stat().st_size > 0 for p in pngs
    )
    with pytest.raises(ValueError):
        pose_report(cfg, maps, ["nowhere"])


def test_wrong_in_map_poses_lower_precision() -> None:
    wrong = _hand_made(10, False, 40.0, 4, True)
    maps = [MapRun("a", wrong, _hand_made(10, False, 5.0, 5, False), 10)]
    report = pose_report(PoseEvalConfig(rejection_features=("inliers",)), maps, ["a"])
    assert report["pose"]["a"]["top"]["within_10cm_10deg"] == 0.0
    assert report["rejection"]["calibration"]["recall"] == 0.0
    assert report["rejection"]["feasible"] is False


@pytest.mark.slow
def test_cli_pose_report_on_two_tiny_datasets(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from model.checkpoint import save_checkpoint
    from model.cscpr import CSCPRModel
    from model.data.build.config import BuildConfig
    from model.data.build.pipeline import run
    from model.variants import get_variant
    from service.cli.app import app

    roots = []
    for seed in (5, 6):
        out = tmp_path / f"ds{seed}"
        run(
            BuildConfig(
                out=out,
                source="synthetic",
                synthetic_scenes=1,
                synthetic_frames=8,
                seed=seed,
                workers=1,
                progress=False,
            )
        )
        roots.append(out)
    ckpt = save_checkpoint(tmp_path / "m.pt", CSCPRModel(get_variant("test")).eval())
    report_dir = tmp_path / "pose"
    args = ["eval", "--pose", "--checkpoint", str(ckpt), "--split", "train", "--out", str(report_dir)]
    args += ["--data", str(roots[0]), "--data", str(roots[1]), "--max-queries", "3"]
    args += ["--cache-dir", str(tmp_path / "cache"), "--rerank-top", "4"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads((report_dir / "pose_report.json").read_text())
    assert set(report["pose"]) == {"ds5", "ds6"}
    assert report["rejection"]["calibrated_on"] == ["ds5"] and report["rejection"]["held_out"] == ["ds6"]
    assert report["config"]["pose_eval"]["max_queries"] == 3
    assert {"pose_cdf.png", "rejection.png", "pose_ds5_in.npz", "pose_ds6_out.npz"} <= {
        p.name for p in report_dir.iterdir()
    }
