"""The evaluation run: predictions first, then Recall@K of global retrieval and of the reranked top-R,
beside the baselines measured on the same candidates (spec 7, 11.7; issue 5).

    report = evaluate(EvalConfig(...), model, table, query_scenes, database_scenes, out_dir)

Steps and their timings: (1) predictions (encoder + SCC per frame, predictions.npz), (2) global search
(cosine over the database), (3) reranking the global top-R of each query with the model's reranker
(CSCC on the stored centres; "reranked" ranks by its score r_s, "fused" by the authors' fused score of
r_s and the global cosine, model.ranking), (4) the baselines on the same top-R: the geometric FPFH + RANSAC + Kabsch
reranker and, when given, another reranker on the same encoder (the `attention` ablation).
Recall@K is reported for the strict GT (coverage > T_p) and the authors' loose GT (coverage > T_n),
with the chance level of each (a random ranking of the whole database).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.cscpr import CSCPRModel
from model.evaluation.geometric import GeometricConfig, GeometricReranker
from model.evaluation.predictions import Predictions, export_predictions
from model.evaluation.protocol import Protocol, build_protocol
from model.evaluation.recall import chance_recall, ranking_by_similarity, recall_at_k, rerank_top
from model.ranking import RankingConfig, final_scores
from model.training.frame_table import FrameTable


@dataclass(frozen=True)
class EvalConfig:
    """max_k: Recall@1..max_k of global retrieval; rerank_top: candidates reranked (R = 20, spec 7);
    database: "dominating" (spec 7) or "all" (every keyframe, leave one out; see protocol.py).
    max_queries: score a seeded random subset of the queries (every method on the same ones).
    geometric: run the FPFH + RANSAC baseline (its points: pyramid level `geometric_level`).
    fused: the "fused" row ranks the same candidates by this fused score (model.ranking; spec 11.6)."""

    max_k: int = 20
    rerank_top: int = 20
    database: str = "dominating"
    max_queries: int | None = None
    seed: int = 0
    geometric: bool = True
    geometric_level: int = 1
    geometric_cfg: GeometricConfig = field(default_factory=GeometricConfig)
    fused: RankingConfig = field(default_factory=lambda: RankingConfig(mode="fused"))


@torch.no_grad()
def rerank_scores(
    model: CSCPRModel, preds: Predictions, query_rows: np.ndarray, cand_rows: np.ndarray
) -> np.ndarray:
    """[Q x R] reranker scores: preds rows query_rows [Q] against cand_rows [Q x R]."""
    model.eval()
    centres = torch.from_numpy(preds.centres)
    out = np.zeros(cand_rows.shape, dtype=np.float64)
    for i, (q, cands) in enumerate(zip(query_rows, cand_rows, strict=True)):
        out[i] = model.rerank(centres[int(q)], centres[torch.from_numpy(cands)]).numpy()
    return out


def candidate_cosines(descriptor: np.ndarray, query_rows: np.ndarray, cand_rows: np.ndarray) -> np.ndarray:
    """[Q x R] cosine of each query's descriptor (rows query_rows [Q]) and its candidates' (cand_rows [Q x R])."""
    unit = descriptor / np.maximum(np.linalg.norm(descriptor, axis=1, keepdims=True), 1e-12)
    return np.einsum("qd,qrd->qr", unit[query_rows], unit[cand_rows]).astype(np.float64)


def geometric_scores(
    table: FrameTable, queries: np.ndarray, candidates: np.ndarray, cfg: EvalConfig
) -> np.ndarray:
    """[Q x R] inlier counts of the geometric baseline; queries [Q] and candidates [Q x R] global frames."""
    reranker = GeometricReranker(cfg.geometric_cfg)

    def frame(f: int) -> tuple[np.ndarray, np.ndarray]:
        scene, row = table.locate(f)
        idx = np.asarray(scene.pyramids.tables[f"idx_{cfg.geometric_level}"][row], dtype=np.int64)
        pts = table.network_points(f)[idx]
        return reranker.features(f, pts[:, 0:3], pts[:, 3:6])

    out = np.zeros(candidates.shape, dtype=np.float64)
    for i, q in enumerate(queries):
        fq = frame(int(q))
        for j, c in enumerate(candidates[i]):
            out[i, j] = reranker.score(fq, frame(int(c)))
    return out


def _recalls(ranked: np.ndarray, proto: Protocol, kind: str, max_k: int) -> list[float]:
    scored = proto.scored(kind)
    gt = proto.gt_strict if kind == "strict" else proto.gt_loose
    return [float(x) for x in recall_at_k(ranked[scored], [gt[q] for q in scored], max_k)]


def evaluate(
    cfg: EvalConfig,
    model: CSCPRModel,
    table: FrameTable,
    query_scenes: Sequence[int],
    database_scenes: Sequence[int],
    out_dir: Path,
    fingerprint: str = "",
    extra_rerankers: dict[str, CSCPRModel] | None = None,
) -> dict[str, Any]:
    """Run the evaluation (see the module docstring); writes predictions.npz; returns the report dict
    (without the config block, which the caller adds)."""
    out_dir = Path(out_dir)
    timings: dict[str, float] = {}
    proto = build_protocol(table, query_scenes, database_scenes, cfg.database)
    all_queries = len(proto.queries)
    proto = proto.subset(cfg.max_queries, cfg.seed)
    if len(proto.queries) == 0 or len(proto.database) == 0:
        raise ValueError(
            f"nothing to evaluate: {len(proto.queries)} queries, {len(proto.database)} database frames"
        )
    frames = np.union1d(proto.queries, proto.database)
    t = time.perf_counter()
    preds = export_predictions(model, table, frames, out_dir / "predictions.npz", fingerprint)
    timings["predictions_s"] = time.perf_counter() - t
    timings["embed_ms_per_frame"] = preds.seconds_per_frame * 1000
    q_rows, db_rows = preds.rows(proto.queries), preds.rows(proto.database)

    t = time.perf_counter()
    top = max(cfg.max_k, cfg.rerank_top)
    db_row = {int(f): k for k, f in enumerate(proto.database)}
    self_rows = np.array([db_row.get(int(q), -1) for q in proto.queries], dtype=np.int64)
    ranked = ranking_by_similarity(preds.descriptor[q_rows], preds.descriptor[db_rows], top, self_rows)
    timings["global_search_ms_per_query"] = (time.perf_counter() - t) * 1000 / len(q_rows)
    r = min(cfg.rerank_top, ranked.shape[1])
    cands = ranked[:, :r]  # database rows

    t = time.perf_counter()
    scores = rerank_scores(model, preds, q_rows, db_rows[cands])
    timings["rerank_ms_per_query"] = (time.perf_counter() - t) * 1000 / len(q_rows)
    methods: dict[str, np.ndarray] = {"global": ranked, "reranked": rerank_top(cands, scores)}
    cos = candidate_cosines(preds.descriptor, q_rows, db_rows[cands])
    methods["fused"] = rerank_top(cands, final_scores(cos, scores, cfg.fused))

    if cfg.geometric:
        t = time.perf_counter()
        geo = geometric_scores(table, proto.queries, proto.database[cands], cfg)
        timings["geometric_ms_per_query"] = (time.perf_counter() - t) * 1000 / len(q_rows)
        methods["geometric"] = rerank_top(cands, geo)
    for name, other in (extra_rerankers or {}).items():
        t = time.perf_counter()
        other_preds = export_predictions(other, table, frames, out_dir / f"predictions_{name}.npz")
        o_scores = rerank_scores(
            other, other_preds, other_preds.rows(proto.queries), other_preds.rows(proto.database)[cands]
        )
        timings[f"{name}_ms_per_query"] = (time.perf_counter() - t) * 1000 / len(q_rows)
        methods[name] = rerank_top(cands, o_scores)

    n_db = len(proto.database) - int((self_rows >= 0).any())  # leave one out: N - 1 candidates
    results: dict[str, Any] = {}
    for kind in ("strict", "loose"):
        scored = proto.scored(kind)
        gt = proto.gt_strict if kind == "strict" else proto.gt_loose
        sizes = [len(gt[q]) for q in scored]
        block: dict[str, Any] = {
            "queries_scored": int(len(scored)),
            "queries_without_gt": int(len(proto.queries) - len(scored)),
            "mean_gt_in_database": float(np.mean(sizes)) if sizes else 0.0,
            "chance_gt_fraction": float(np.mean([s / n_db for s in sizes])) if sizes else float("nan"),
            "chance": [float(x) for x in chance_recall(sizes, n_db, cfg.max_k)],
        }
        for name, rk in methods.items():
            k = cfg.max_k if name == "global" else r
            block[name] = _recalls(rk, proto, kind, k)
        results[kind] = block
    scenes = {
        "query_scenes": sorted({table.scenes[s].name for s in query_scenes}),
        "database_scenes": sorted({table.scenes[s].name for s in database_scenes}),
    }
    return {
        "protocol": {
            "queries": int(len(proto.queries)),
            "queries_before_subset": int(all_queries),
            "database": int(n_db),
            "rerank_top": int(r),
            "database_kind": cfg.database,
            **scenes,
        },
        "results": results,
        "timings": {k: round(v, 3) for k, v in timings.items()},
    }
