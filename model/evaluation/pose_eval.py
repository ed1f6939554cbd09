"""Relocalization evaluation (issue 8): the query's 6-DoF pose from its retrieved candidates, and the
open-set rejection of queries from places that are not in the map.

    preds = predict_poses(model, table, embeddings, query_frames, database_frames, coverage, cfg)
    errors = pose_errors(preds.pose_top, preds.gt_pose)       # scoring reads only the predictions
    report = pose_report(cfg, maps, calibrate_on)             # + write_pose_report(report, out_dir)

Predictions first, scoring after (the architecture's convention): `predict_poses` runs retrieval
(global cosine over the map, the reranker on the global top-R, as the service does) and
`model.geometry.registration.estimate_pose` per query against
* `top`: the best reranked candidate (the service's default, `pose_candidates=1`);
* `consensus`: the best `consensus_top` reranked candidates combined (`combine_estimates`);
* `oracle`: the map frame of highest GT coverage of the query (isolates pose estimation from retrieval).
Each pose is chained with the candidate's stored GT pose and compared with the query's GT pose.

Open set: every map (a dataset's frames) is queried with its own keyframes (in-map, leave one out) and
with keyframes of the other datasets (out-of-map). The rejection features of the `top` answer (the
evidence the service decides on) calibrate `calibrate_rejection` on one map; the operating point is then
measured on the other maps, and swept over target precisions for the trade-off curve.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from model.geometry.registration import (
    FrameGeometry,
    ICPTarget,
    PoseConfig,
    PoseEstimate,
    RejectionConfig,
    RejectionFeatures,
    accept_mask,
    calibrate_rejection,
    combine_estimates,
    estimate_pose,
)
from model.geometry.registration.rigid import rigid_inverse, rotation_angle_deg
from model.ranking import RankingConfig, final_scores

#: The rejection features the service reads from its settings (service/settings.py pose_*).
SERVICE_FEATURES: tuple[str, ...] = ("inliers", "fitness", "rmse")
FEATURE_NAMES: tuple[str, ...] = (
    "rerank_score",
    "global_score",
    "inliers",
    "fitness",
    "rmse",
    "agreeing",
    "confidence",
)


@dataclass(frozen=True)
class PoseEvalConfig:
    """rerank_top: global candidates reranked (as the service's rerank_k); consensus_top: reranked
    candidates whose poses are combined; max_queries: seeded subset per query set (the machine is small);
    correct_m / correct_deg: an in-map answer counts as right for the rejection calibration when its pose
    is within both; thresholds: (metres, degrees) pairs whose shares are reported; target_precision: the
    operating point; sweep: target precisions of the trade-off curve; rejection_features: the criteria
    calibrated (default: the ones the service reads from its settings); ranking: how the reranked
    candidates are ordered (model.ranking, as the served model's sidecar says)."""

    rerank_top: int = 20
    consensus_top: int = 3
    max_queries: int | None = 60
    seed: int = 0
    correct_m: float = 0.10
    correct_deg: float = 10.0
    thresholds: tuple[tuple[float, float], ...] = ((0.05, 5.0), (0.10, 10.0))
    target_precision: float = 0.95
    sweep: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 0.98, 1.0)
    rejection_features: tuple[str, ...] = SERVICE_FEATURES
    pose: PoseConfig = field(default_factory=PoseConfig)
    ranking: RankingConfig = field(default_factory=RankingConfig)


@dataclass(frozen=True, eq=False)
class Embeddings:
    """What the model gives per frame (rows aligned with `frames`): descriptor [F x D] unit, centres
    [F x M x C] reranker centre features, centre_xyz [F x M x 3] camera-frame positions."""

    frames: np.ndarray
    descriptor: np.ndarray
    centres: np.ndarray
    centre_xyz: np.ndarray

    def row(self, frame: int) -> int:
        """Row of one global frame index (KeyError when it was not embedded)."""
        hits = np.flatnonzero(self.frames == frame)
        if not len(hits):
            raise KeyError(frame)
        return int(hits[0])


@dataclass(frozen=True, eq=False)
class PosePredictions:
    """Per query [Q]: queries (global frames), candidates [Q x R] reranked map frames (best first);
    pose_top / pose_consensus / pose_oracle [Q x 4 x 4] camera -> map (NaN where no pose);
    oracle [Q] the GT-best map frame (-1 without GT); gt_pose [Q x 4 x 4] (NaN without GT);
    features: name -> [Q] rejection features of the `top` answer; consensus_agreeing [Q];
    pose_ms [Q]: estimate_pose time of the top candidate; failure_top / failure_oracle [Q] str: why
    that estimate failed ("" when it succeeded or was not run)."""

    queries: np.ndarray
    candidates: np.ndarray
    pose_top: np.ndarray
    pose_consensus: np.ndarray
    pose_oracle: np.ndarray
    oracle: np.ndarray
    gt_pose: np.ndarray
    features: dict[str, np.ndarray]
    consensus_agreeing: np.ndarray
    pose_ms: np.ndarray
    failure_top: np.ndarray
    failure_oracle: np.ndarray

    def save(self, path: Path) -> None:
        """Write the arrays to one .npz (no pickle)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "features"}
        arrays.update({f"feature_{k}": v for k, v in self.features.items()})
        np.savez(path, **arrays)


def pose_errors(estimate: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """estimate, reference [Q x 4 x 4] camera -> map -> (translation error [Q] metres, rotation error
    [Q] degrees); a missing estimate (any NaN) gives +inf in both, so it lies outside every threshold."""
    estimate = np.asarray(estimate, dtype=np.float64).reshape(-1, 4, 4)
    reference = np.asarray(reference, dtype=np.float64).reshape(-1, 4, 4)
    if estimate.shape != reference.shape:
        raise ValueError(f"shapes differ: {estimate.shape} vs {reference.shape}")
    t = np.full(len(estimate), np.inf)
    r = np.full(len(estimate), np.inf)
    for i, (e, g) in enumerate(zip(estimate, reference, strict=True)):
        if np.isfinite(e).all() and np.isfinite(g).all():
            t[i] = float(np.linalg.norm(e[:3, 3] - g[:3, 3]))
            r[i] = rotation_angle_deg((rigid_inverse(g) @ e)[:3, :3])
    return t, r


def error_summary(
    t: np.ndarray, r: np.ndarray, thresholds: Sequence[tuple[float, float]] = ((0.05, 5.0), (0.10, 10.0))
) -> dict[str, Any]:
    """t [Q] metres, r [Q] degrees (inf = no pose) -> median errors (over all queries, failures count as
    infinitely wrong) and the share of queries within each (metres, degrees) pair."""
    t, r = np.asarray(t, np.float64), np.asarray(r, np.float64)
    n = len(t)
    out: dict[str, Any] = {
        "queries": int(n),
        "no_pose": int((~np.isfinite(t)).sum()),
        "median_translation_m": float(np.median(t)) if n else float("nan"),
        "median_rotation_deg": float(np.median(r)) if n else float("nan"),
    }
    posed = np.isfinite(t)
    # the errors of the queries that got a pose, apart from the misses
    out["median_translation_m_posed"] = float(np.median(t[posed])) if posed.any() else float("nan")
    out["median_rotation_deg_posed"] = float(np.median(r[posed])) if posed.any() else float("nan")
    for m, deg in thresholds:
        key = f"within_{round(m * 100):g}cm_{deg:g}deg"
        out[key] = float(np.mean((t <= m) & (r <= deg))) if n else float("nan")
    return out


def _geometry(table: Any, emb: Embeddings, frame: int, with_pose: bool) -> FrameGeometry:
    pts = table.network_points(frame)
    k = emb.row(frame)
    return FrameGeometry(
        centre_xyz=np.asarray(emb.centre_xyz[k], np.float32),
        centre_features=np.asarray(emb.centres[k], np.float32),
        points=np.ascontiguousarray(pts[:, 0:3], np.float32),
        normals=np.ascontiguousarray(pts[:, 3:6], np.float32),
        pose=table.pose(frame) if with_pose else None,
    )


def _pose_or_nan(pose: np.ndarray | None) -> np.ndarray:
    return np.full((4, 4), np.nan) if pose is None else np.asarray(pose, np.float64)


def _nan(value: float) -> float:
    return float(value) if value is not None else float("nan")


def predict_poses(
    table: Any,
    emb: Embeddings,
    rerank: Any,
    queries: np.ndarray,
    database: np.ndarray,
    coverage: Any,
    cfg: PoseEvalConfig,
) -> PosePredictions:
    """Poses of `queries` [Q] (global frames of table) against the map `database` [N] (see the module
    docstring). rerank(query_row, candidate_rows [R]) -> [R] reranker scores over emb rows;
    coverage(query, frames [N]) -> [N] GT coverage, or None when the query is not of the map's place."""
    db = np.asarray(database, np.int64)
    db_desc = emb.descriptor[[emb.row(int(f)) for f in db]]
    targets: dict[int, tuple[FrameGeometry, ICPTarget]] = {}

    def candidate(f: int) -> tuple[FrameGeometry, ICPTarget]:
        if f not in targets:
            geo = _geometry(table, emb, f, with_pose=True)
            targets[f] = (geo, ICPTarget(geo.points, geo.normals))
        return targets[f]

    def estimate(query: FrameGeometry, f: int) -> PoseEstimate:
        geo, target = candidate(f)
        return estimate_pose(query, geo, cfg.pose, target=target)

    q_count = len(queries)
    r = min(cfg.rerank_top, len(db) - 1)
    out_cands = np.full((q_count, r), -1, np.int64)
    pose_top, pose_cons, pose_orc, gt = (np.full((q_count, 4, 4), np.nan) for _ in range(4))
    oracle = np.full(q_count, -1, np.int64)
    feats = {name: np.full(q_count, np.nan) for name in FEATURE_NAMES}
    agreeing = np.zeros(q_count, np.int64)
    pose_ms = np.full(q_count, np.nan)
    fail_top = np.full(q_count, "", dtype=object)
    fail_orc = np.full(q_count, "", dtype=object)
    for i, q in enumerate(np.asarray(queries, np.int64)):
        q = int(q)
        keep = db != q  # leave one out
        pool = db[keep]
        sims = db_desc[keep] @ emb.descriptor[emb.row(q)]
        glob = np.argsort(-sims, kind="stable")[:r]
        local = np.asarray(rerank(emb.row(q), np.array([emb.row(int(f)) for f in pool[glob]])))
        scores = final_scores(sims[glob], local, cfg.ranking)
        order = np.argsort(-scores, kind="stable")
        ranked = pool[glob[order]]
        out_cands[i, : len(ranked)] = ranked
        query = _geometry(table, emb, q, with_pose=False)
        t0 = time.perf_counter()
        best = estimate(query, int(ranked[0]))
        pose_ms[i] = (time.perf_counter() - t0) * 1000.0
        pose_top[i] = _pose_or_nan(best.pose)
        fail_top[i] = best.failure or ""
        ok = best.success and best.pose is not None
        feats["rerank_score"][i] = float(scores[order[0]])
        feats["global_score"][i] = float(sims[glob[order[0]]])
        feats["inliers"][i] = float(best.inliers) if ok else np.nan
        feats["fitness"][i] = _nan(best.fitness) if ok else np.nan
        feats["rmse"][i] = _nan(best.rmse) if ok else np.nan
        feats["agreeing"][i] = 0.0
        feats["confidence"][i] = float(best.confidence)
        ests = [best] + [estimate(query, int(f)) for f in ranked[1 : cfg.consensus_top]]
        consensus = combine_estimates(ests, cfg.pose.consensus)
        if consensus is not None:
            pose_cons[i] = consensus.pose
            agreeing[i] = int(consensus.agreeing)
        cov = coverage(q, pool)
        if cov is not None:
            gt[i] = table.pose(q)
            oracle[i] = int(pool[int(np.argmax(cov))])
            est = estimate(query, int(oracle[i]))
            pose_orc[i] = _pose_or_nan(est.pose)
            fail_orc[i] = est.failure or ""
    return PosePredictions(
        queries=np.asarray(queries, np.int64),
        candidates=out_cands,
        pose_top=pose_top,
        pose_consensus=pose_cons,
        pose_oracle=pose_orc,
        oracle=oracle,
        gt_pose=gt,
        features=feats,
        consensus_agreeing=agreeing,
        pose_ms=pose_ms,
        failure_top=fail_top.astype(str),
        failure_oracle=fail_orc.astype(str),
    )


def failure_counts(failures: np.ndarray) -> dict[str, int]:
    """How often each kind of failure occurred (numbers in the messages replaced by N, so that the
    same cause with other counts is one kind)."""
    kinds = [re.sub(r"\d+(\.\d+)?", "N", str(f)) for f in failures if str(f)]
    return dict(Counter(kinds).most_common())


def correct_mask(preds: PosePredictions, cfg: PoseEvalConfig) -> np.ndarray:
    """[Q] bool: the `top` pose is within correct_m and correct_deg of the GT."""
    t, r = pose_errors(preds.pose_top, preds.gt_pose)
    return (t <= cfg.correct_m) & (r <= cfg.correct_deg)


def features_of(preds: PosePredictions) -> RejectionFeatures:
    """The rejection features of a prediction set as the vectorised RejectionFeatures."""
    return RejectionFeatures(**{k: np.asarray(v, np.float64) for k, v in preds.features.items()})


def operating_point(
    cfg: RejectionConfig, in_map: RejectionFeatures, correct: np.ndarray, out_of_map: RejectionFeatures
) -> dict[str, Any]:
    """Precision / recall / rejection of a fixed rejection config on labelled data: precision = right
    LOCALIZED / all LOCALIZED (1 when nothing is accepted), recall = right LOCALIZED / in-map queries."""
    acc_in = accept_mask(in_map, cfg)
    acc_out = accept_mask(out_of_map, cfg)
    correct = np.asarray(correct, bool)
    tp = int((acc_in & correct).sum())
    accepted = int(acc_in.sum() + acc_out.sum())
    n_in, n_out = len(acc_in), len(acc_out)
    return {
        "precision": tp / accepted if accepted else 1.0,
        "recall": tp / n_in if n_in else 0.0,
        "in_map_localized": float(acc_in.mean()) if n_in else 0.0,
        "out_of_map_rejected": float(1.0 - acc_out.mean()) if n_out else 1.0,
        "in_map": n_in,
        "in_map_correct": int(correct.sum()),
        "out_of_map": n_out,
        "in_map_posed": int(np.isfinite(np.asarray(in_map.inliers, np.float64)).sum()),
        "out_of_map_posed": int(np.isfinite(np.asarray(out_of_map.inliers, np.float64)).sum()),
        "true_positive": tp,
        "false_positive": accepted - tp,
    }


def threshold_curve(
    in_map: RejectionFeatures, correct: np.ndarray, out_of_map: RejectionFeatures, feature: str
) -> list[dict[str, float]]:
    """Precision / recall / out-of-map rejection when LOCALIZED needs only `feature` >= t (<= t for
    rmse), for every distinct value t of the feature on the data (NaN: no pose, always rejected)."""
    sign = -1.0 if feature == "rmse" else 1.0
    v_in = sign * np.asarray(getattr(in_map, feature), np.float64)
    v_out = sign * np.asarray(getattr(out_of_map, feature), np.float64)
    correct = np.asarray(correct, bool)
    values = np.unique(np.r_[v_in, v_out][np.isfinite(np.r_[v_in, v_out])])
    rows = []
    for t in values:
        acc_in, acc_out = v_in >= t, v_out >= t
        tp = int((acc_in & correct).sum())
        accepted = int(acc_in.sum() + acc_out.sum())
        rows.append(
            {
                "threshold": float(sign * t),
                "precision": tp / accepted if accepted else 1.0,
                "recall": tp / len(v_in) if len(v_in) else 0.0,
                "out_of_map_rejected": float(1.0 - acc_out.mean()) if len(v_out) else 1.0,
            }
        )
    return rows


def _config_dict(cfg: RejectionConfig) -> dict[str, float | None]:
    return {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class MapRun:
    """One map's predictions: name, its in-map queries' and the other places' (out-of-map) queries'."""

    name: str
    in_map: PosePredictions
    out_of_map: PosePredictions | None
    database: int


def _concat(features: Sequence[RejectionFeatures]) -> RejectionFeatures:
    return RejectionFeatures(
        **{
            k: np.concatenate([np.asarray(getattr(f, k), np.float64) for f in features])
            for k in FEATURE_NAMES
        }
    )


def pose_report(
    cfg: PoseEvalConfig, maps: Sequence[MapRun], calibrate_on: Sequence[str] | None
) -> dict[str, Any]:
    """The scored report: pose errors per map (top, consensus, oracle) and, when out-of-map queries are
    given, the rejection calibrated on the maps `calibrate_on` (pooled) and measured on the others
    (held out), with the threshold curves of single features on the held-out maps."""
    results: dict[str, Any] = {}
    curves: dict[str, Any] = {}
    for run in maps:
        p = run.in_map
        block: dict[str, Any] = {"database": run.database}
        for name, pose in (("top", p.pose_top), ("consensus", p.pose_consensus), ("oracle", p.pose_oracle)):
            t, r = pose_errors(pose, p.gt_pose)
            block[name] = error_summary(t, r, cfg.thresholds)
            curves[f"{run.name}/{name}"] = {"translation_m": t.tolist(), "rotation_deg": r.tolist()}
        block["failures_top"] = failure_counts(p.failure_top)
        block["failures_oracle"] = failure_counts(p.failure_oracle)
        block["top_is_oracle"] = float(np.mean(p.candidates[:, 0] == p.oracle))
        block["consensus_agreeing_mean"] = float(np.mean(p.consensus_agreeing))
        block["pose_ms_median"] = float(np.nanmedian(p.pose_ms))
        results[run.name] = block
    report: dict[str, Any] = {"pose": results, "curves": curves}
    with_out = [m for m in maps if m.out_of_map is not None and len(m.out_of_map.queries)]
    if not with_out or calibrate_on is None:
        return report
    calibrate_on = list(calibrate_on)
    calib = [m for m in with_out if m.name in calibrate_on]
    held = [m for m in with_out if m.name not in calibrate_on]
    if len(calib) != len(set(calibrate_on)):
        raise ValueError(f"--calibrate-on {calibrate_on!r} is none of the maps {[m.name for m in with_out]}")

    def sets(runs: Sequence[MapRun]) -> tuple[RejectionFeatures, np.ndarray, RejectionFeatures]:
        ins = _concat([features_of(m.in_map) for m in runs])
        ok = np.concatenate([correct_mask(m.in_map, cfg) for m in runs])
        outs = _concat([features_of(m.out_of_map) for m in runs if m.out_of_map is not None])
        return ins, ok, outs

    c_in, c_ok, c_out = sets(calib)
    cal = calibrate_rejection(
        c_in,
        c_out,
        in_map_correct=c_ok,
        target_precision=cfg.target_precision,
        features=cfg.rejection_features,
    )
    rejection: dict[str, Any] = {
        "calibrated_on": calibrate_on,
        "held_out": [m.name for m in held],
        "features": list(cfg.rejection_features),
        "correct": {"translation_m": cfg.correct_m, "rotation_deg": cfg.correct_deg},
        "target_precision": cfg.target_precision,
        "config": _config_dict(cal.config),
        "feasible": cal.feasible,
        "calibration": operating_point(cal.config, c_in, c_ok, c_out),
        "uncalibrated_defaults": {"config": _config_dict(RejectionConfig())},
    }
    rejection["uncalibrated_defaults"]["calibration"] = operating_point(RejectionConfig(), c_in, c_ok, c_out)
    # Requests without a pose are decided by the ranking score alone (the service's localize_threshold).
    score = calibrate_rejection(
        c_in, c_out, in_map_correct=c_ok, target_precision=cfg.target_precision, features=("rerank_score",)
    )
    rejection["score_only"] = {
        "config": _config_dict(score.config),
        "feasible": score.feasible,
        "calibration": operating_point(score.config, c_in, c_ok, c_out),
    }
    sweep = []
    if held:
        h_in, h_ok, h_out = sets(held)
        rejection["held_out_point"] = operating_point(cal.config, h_in, h_ok, h_out)
        rejection["uncalibrated_defaults"]["held_out"] = operating_point(RejectionConfig(), h_in, h_ok, h_out)
        rejection["held_out_per_map"] = {m.name: operating_point(cal.config, *sets([m])) for m in held}
        rejection["score_only"]["held_out"] = operating_point(score.config, h_in, h_ok, h_out)
        rejection["held_out_curves"] = {
            name: threshold_curve(h_in, h_ok, h_out, name)
            for name in ("fitness", "confidence", "inliers", "rerank_score")
        }
    for target in cfg.sweep:
        point = calibrate_rejection(
            c_in, c_out, in_map_correct=c_ok, target_precision=target, features=cfg.rejection_features
        )
        row: dict[str, Any] = {
            "target": target,
            "calibration": operating_point(point.config, c_in, c_ok, c_out),
        }
        if held:
            row["held_out"] = operating_point(point.config, h_in, h_ok, h_out)
        sweep.append(row)
    rejection["sweep"] = sweep
    report["rejection"] = rejection
    return report


def write_pose_report(report: dict[str, Any], out_dir: Path) -> tuple[Path, list[Path]]:
    """out_dir/pose_report.json, pose_cdf.png (error CDFs) and, with a rejection block, rejection.png
    (precision vs recall of the swept operating points); returns the JSON path and the PNGs."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "pose_report.json"
    path.write_text(json.dumps(report, indent=1, sort_keys=True, allow_nan=True) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, c in report["curves"].items():
        for ax, key, scale in ((axes[0], "translation_m", 100.0), (axes[1], "rotation_deg", 1.0)):
            v = np.sort(np.asarray(c[key], np.float64) * scale)
            if not len(v):
                continue
            ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=name)
    axes[0].set_xlabel("translation error (cm)")
    axes[1].set_xlabel("rotation error (deg)")
    for ax, lim in ((axes[0], 30.0), (axes[1], 30.0)):
        ax.set_xlim(0, lim)
        ax.set_ylim(0, 1.02)
        ax.set_ylabel("share of queries")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    pngs = [out_dir / "pose_cdf.png"]
    fig.savefig(pngs[0], dpi=100)
    plt.close(fig)
    rej = report.get("rejection")
    if rej:
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
        for name, rows in rej.get("held_out_curves", {}).items():
            if rows:
                pts = sorted((row["recall"], row["precision"]) for row in rows)
                ax2.plot(*zip(*pts, strict=True), marker=".", label=f"{name} >= t")
        _precision_recall_axes(ax2, "recall on the held-out maps", "one threshold, held-out maps")
        for key in ("calibration", "held_out"):
            pts = [(row[key]["recall"], row[key]["precision"]) for row in rej["sweep"] if key in row]
            if pts:
                xs, ys = zip(*sorted(pts), strict=True)
                ax.plot(xs, ys, marker="o", label=key)
        _precision_recall_axes(
            ax,
            "recall (right LOCALIZED / in-map queries)",
            f"calibrated at swept targets on {', '.join(rej['calibrated_on'])}",
        )
        fig.tight_layout()
        pngs.append(out_dir / "rejection.png")
        fig.savefig(pngs[1], dpi=100)
        plt.close(fig)
    return path, pngs


def _precision_recall_axes(ax: Any, xlabel: str, title: str) -> None:
    """Labels, unit limits, grid, legend and title of one precision-recall panel."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)


def _coverage_lookup(table: Any, roots: dict[str, Path]) -> Any:
    """coverage(query, frames [N]) -> [N] GT coverage of the query's scene's coverage.npy (0 for frames
    of other scenes), or None when no frame is of the query's scene."""
    cache: dict[int, np.ndarray] = {}

    def matrix(scene: int) -> np.ndarray:
        if scene not in cache:
            entry = table.scenes[scene]
            name = entry.name.split("/", 1)[1]
            cache[scene] = np.load(roots[entry.dataset] / "scenes" / name / "coverage.npy")
        return cache[scene]

    def coverage(query: int, frames: np.ndarray) -> np.ndarray | None:
        scene = int(table.scene_of[query])
        same = table.scene_of[frames] == scene
        if not same.any():
            return None
        start = table.scenes[scene].start
        out = np.zeros(len(frames))
        out[same] = matrix(scene)[query - start, frames[same] - start]
        return out

    return coverage


def evaluate_poses(
    cfg: PoseEvalConfig,
    model: Any,
    table: Any,
    maps: dict[str, Sequence[int]],
    roots: dict[str, Path],
    out_dir: Path,
    calibrate_on: Sequence[str] | None,
) -> dict[str, Any]:
    """The whole run: embed every frame once (torch model), then per map (name -> scene indices of
    table) its in-map queries and the other maps' frames as out-of-map queries; predictions are written
    to out_dir/pose_<map>_{in,out}.npz, then scored (pose_report). Returns the report with timings."""
    import torch

    from model.evaluation.predictions import export_predictions

    out_dir = Path(out_dir)
    started = time.perf_counter()
    frames = {
        name: np.flatnonzero(np.isin(table.scene_of, list(sc))).astype(np.int64) for name, sc in maps.items()
    }
    every = np.unique(np.concatenate(list(frames.values())))
    preds = export_predictions(model, table, every, out_dir / "predictions.npz")
    emb = Embeddings(preds.frames, preds.descriptor, preds.centres, preds.centre_xyz)
    centres = torch.from_numpy(preds.centres)
    model.eval()

    def rerank(q: int, rows: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model.rerank(centres[q], centres[torch.from_numpy(rows)]).numpy()

    coverage = _coverage_lookup(table, roots)

    def subset(f: np.ndarray) -> np.ndarray:
        # a fresh generator per set: a map's queries do not depend on the order of the maps
        if cfg.max_queries is None or len(f) <= cfg.max_queries:
            return f
        return np.sort(np.random.default_rng(cfg.seed).choice(f, cfg.max_queries, replace=False))

    runs = []
    embed_s = time.perf_counter() - started
    for name, db in frames.items():
        inside = predict_poses(table, emb, rerank, subset(db), db, coverage, cfg)
        inside.save(out_dir / f"pose_{name}_in.npz")
        others = [f for n, f in frames.items() if n != name]
        outside = None
        if others:
            outside = predict_poses(table, emb, rerank, subset(np.concatenate(others)), db, coverage, cfg)
            outside.save(out_dir / f"pose_{name}_out.npz")
        runs.append(MapRun(name=name, in_map=inside, out_of_map=outside, database=len(db)))
    report = pose_report(cfg, runs, calibrate_on)
    report["timings"] = {
        "embed_s": round(embed_s, 2),
        "embed_ms_per_frame": round(preds.seconds_per_frame * 1000, 2),
        "total_s": round(time.perf_counter() - started, 2),
    }
    report["protocol"] = {
        "maps": {
            n: {"frames": int(len(f)), "scenes": [table.scenes[s].name for s in maps[n]]}
            for n, f in frames.items()
        },
        "database": "every keyframe of the map's scenes; in-map queries leave themselves out",
        "out_of_map": "keyframes of the other maps' scenes, queried against this map",
    }
    return report
