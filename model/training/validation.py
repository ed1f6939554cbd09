"""Recall during training: global and reranked Recall@1 of a model on a validation FrameTable
(ValidationSet, the dataset protocol), and R@1 / R@3 at overlap > 20 / 40 / 60 % on a dense map of a real
sequence (DenseValidation: the map a service holds, service.retrieval_eval's protocol)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.cscpr import CSCPRModel
from model.evaluation.evaluate import candidate_cosines
from model.evaluation.protocol import Protocol, build_protocol
from model.evaluation.recall import ranking_by_similarity, recall_at_k, rerank_top
from model.geometry.preprocess import PreprocessConfig
from model.ranking import RankingConfig, final_scores
from model.training.embedding import embed_frames
from model.training.frame_table import FrameTable


@dataclass(frozen=True, eq=False)
class ValidationSet:
    """A table and its protocol (queries and database over all its scenes, cross-scene)."""

    table: FrameTable
    protocol: Protocol

    @staticmethod
    def of(table: FrameTable, max_queries: int | None = None, seed: int = 0) -> ValidationSet:
        """All scenes of table as queries and database; max_queries keeps a seeded random subset of the
        queries (the database stays whole), so a validation costs a bounded number of encoder passes."""
        scenes = list(range(len(table.scenes)))
        proto = build_protocol(table, scenes, scenes).subset(max_queries, seed)
        return ValidationSet(table, proto)


@torch.no_grad()
def validate(model: CSCPRModel, val: ValidationSet, top: int = 20, rerank: bool = True) -> dict[str, float]:
    """{"global_r1", "global_r5", "rerank_r1" and "fused_r1" (when rerank), "queries"} on the strict GT;
    fused_r1 ranks the reranked candidates by the authors' fused score (model.ranking, weight 0.5)."""
    proto = val.protocol
    scored = proto.scored("strict")
    if len(scored) == 0 or len(proto.database) == 0:
        return {"queries": 0}
    queries = proto.queries[scored]
    gt = [proto.gt_strict[q] for q in scored]
    frames = np.concatenate([queries, proto.database])
    out = embed_frames(model, val.table, frames, centres=rerank)
    q_desc, db_desc = out.descriptor[: len(queries)], out.descriptor[len(queries) :]
    ranked = ranking_by_similarity(q_desc, db_desc, top)
    g = recall_at_k(ranked, gt, 5)
    result = {
        "queries": int(len(queries)),
        "global_r1": float(g[0]),
        "global_r5": float(g[min(4, len(g) - 1)]),
    }
    if rerank and out.centres is not None:
        was = model.training
        model.eval()
        q_c = torch.from_numpy(out.centres[: len(queries)])
        db_c = torch.from_numpy(out.centres[len(queries) :])
        scores = np.stack(
            [model.rerank(q_c[i], db_c[torch.from_numpy(ranked[i])]).numpy() for i in range(len(queries))]
        )
        model.train(was)
        result["rerank_r1"] = float(recall_at_k(rerank_top(ranked, scores), gt, 1)[0])
        # out.descriptor holds the queries' rows first, then the database's.
        cos = candidate_cosines(out.descriptor, np.arange(len(queries)), len(queries) + ranked)
        fused = final_scores(cos, scores, RankingConfig(mode="fused"))
        result["fused_r1"] = float(recall_at_k(rerank_top(ranked, fused), gt, 1)[0])
    return result


# ---- the dense map protocol during training ---------------------------------------------------------
# The map a service holds (service.retrieval_eval.DenseProtocol, which serving code owns; these constants
# mirror its defaults, and tests/training/test_dense_validation.py checks that they agree): every 3rd
# frame of the first 60 % of a sequence is the map, every 4th later frame a query, ground truth by
# observed coverage (model.data.build.frameoverlap.coverage) at 20 / 40 / 60 %, top 20 reranked.
DENSE_THRESHOLDS = (0.2, 0.4, 0.6)


@dataclass(frozen=True)
class DenseSplit:
    """How a sequence becomes map and queries (service.retrieval_eval.DenseProtocol's defaults)."""

    map_fraction: float = 0.6
    map_every: int = 3
    query_every: int = 4
    top_n: int = 20

    def split(self, frames: int) -> tuple[list[int], list[int]]:
        """(map frame indices, query frame indices) of a `frames`-frame sequence."""
        from model.data.build.splits import head_count

        cut = head_count(frames, self.map_fraction)
        return list(range(0, cut, self.map_every)), list(range(cut, frames, self.query_every))


@dataclass(frozen=True, eq=False)
class DenseScene:
    """One sequence as map + queries: network inputs (map frames first) and coverage [Q x M]."""

    name: str
    inputs: tuple[Any, ...]  # NetworkInput per frame: the M map frames, then the Q queries
    map_count: int
    coverage: np.ndarray  # [Q x M] float32: coverage(query -> map frame)

    @staticmethod
    def build(
        name: str,
        source: str,
        path: Path,
        preprocess: PreprocessConfig,
        split: DenseSplit | None = None,
        cache_dir: Path | None = None,
    ) -> DenseScene:
        """Read the sequence (model.data.sources reader `source`), preprocess its map and query frames
        with the model's PreprocessConfig and label every (query, map frame) pair by coverage. The
        coverage matrix, the protocol's slowest part, is cached in cache_dir (keyed by the frames used)."""
        from model.data.build.frameoverlap import coverage
        from model.data.build.voxelsets import frame_voxel_set
        from model.data.sources import open_source
        from model.geometry.preprocess import preprocess_frame

        split = DenseSplit() if split is None else split
        src = open_source(source, path)
        map_idx, query_idx = split.split(len(src))
        if len(map_idx) < 2 or not query_idx:
            raise ValueError(
                f"{name}: {len(src)} frames give {len(map_idx)} map frames and {len(query_idx)} queries"
            )
        frames = [src[i] for i in (*map_idx, *query_idx)]
        ids = [str(f.frame_id) for f in frames]
        key = hashlib.sha256(json.dumps([str(Path(path).resolve()), ids]).encode()).hexdigest()[:12]
        cached = None if cache_dir is None else Path(cache_dir) / f"dense_coverage_{name}_{key}.npy"
        if cached is not None and cached.is_file():
            cov = np.load(cached)
        else:
            vox = [frame_voxel_set(f) for f in frames]
            m = len(map_idx)
            cov = np.array([[coverage(q, v) for v in vox[:m]] for q in vox[m:]], dtype=np.float32)
            if cached is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                np.save(cached, cov)
        inputs = tuple(preprocess_frame(f, preprocess) for f in frames)
        return DenseScene(name, inputs, len(map_idx), cov)


@dataclass(frozen=True, eq=False)
class DenseValidation:
    """Dense-map scenes validated during training; `select` names the one whose figure picks the best
    checkpoint and drives early stopping (the others are logged beside it)."""

    scenes: tuple[DenseScene, ...]
    select: str
    top_n: int = 20

    def __post_init__(self) -> None:
        if self.select not in {s.name for s in self.scenes}:
            raise ValueError(f"the selection scene {self.select!r} is not among the dense scenes")


def dense_recalls(
    coverage: np.ndarray, cosine: np.ndarray, local: np.ndarray | None, top_n: int
) -> dict[str, Any]:
    """R@1 / R@3 of the global order and of the reranked order at each threshold.

    coverage, cosine [Q x M]; local [Q x n] the reranker's scores of each query's top-n map frames by
    cosine (n = min(top_n, M)), or None. The global order ranks the map by cosine; the reranked order
    sorts those top-n by their local score (the CSCC score r_s alone). A query counts at T when a map
    frame covers more than T of it. Returns {"20": {"counted", "global": {"r1", "r3"}, "rerank": ...},
    "40": ..., "60": ...}; a recall is None when no query counts.
    """
    n = min(top_n, coverage.shape[1])
    top = np.argsort(-cosine, axis=1, kind="stable")[:, :n]
    orders = {"global": top}
    if local is not None:
        orders["rerank"] = np.take_along_axis(top, np.argsort(-local, axis=1, kind="stable"), axis=1)
    out: dict[str, Any] = {}
    for t in DENSE_THRESHOLDS:
        positive = coverage > t
        counted = positive.any(axis=1)
        block: dict[str, Any] = {"counted": int(counted.sum())}
        for name, order in orders.items():
            block[name] = {}
            for k in (1, 3):
                hit = np.take_along_axis(positive, order[:, :k], axis=1).any(axis=1)
                block[name][f"r{k}"] = float(hit[counted].mean()) if counted.any() else None
        out[f"{int(round(t * 100))}"] = block
    return out


def mean_r1(figures: dict[str, Any], order: str) -> float:
    """Mean R@1 of `order` over the thresholds at which some query counts (-1 when none does)."""
    values = [
        b[order]["r1"]
        for k, b in figures.items()
        if k.isdigit() and order in b and b[order]["r1"] is not None
    ]
    return float(np.mean(values)) if values else -1.0


@torch.no_grad()
def validate_dense(
    model: CSCPRModel, val: DenseValidation, rerank: bool = True, chunk: int = 8
) -> dict[str, Any]:
    """{"scenes": {name: dense_recalls(...)}, "select": name, "global": mean R@1 of the selection scene's
    global order, "rerank": of its reranked order (when rerank)}; the model runs in eval mode."""
    from model.batch import collate

    was = model.training
    model.eval()
    scenes: dict[str, Any] = {}
    try:
        for scene in val.scenes:
            desc, cen = [], []
            for start in range(0, len(scene.inputs), chunk):
                emb = model.embed(collate(scene.inputs[start : start + chunk]))
                desc.append(emb.descriptor.numpy())
                cen.append(emb.centres)
            d = np.concatenate(desc)
            m = scene.map_count
            cosine = d[m:] @ d[:m].T
            local = None
            if rerank:
                centres = torch.cat(cen)
                n = min(val.top_n, m)
                top = np.argsort(-cosine, axis=1, kind="stable")[:, :n]
                local = np.stack(
                    [
                        model.rerank(centres[m + q], centres[torch.from_numpy(top[q])]).numpy()
                        for q in range(len(top))
                    ]
                )
            figures = dense_recalls(scene.coverage, cosine, local, val.top_n)
            figures["map_frames"], figures["queries"] = m, int(cosine.shape[0])
            scenes[scene.name] = figures
    finally:
        model.train(was)
    sel = scenes[val.select]
    out: dict[str, Any] = {"scenes": scenes, "select": val.select, "global": mean_r1(sel, "global")}
    if rerank:
        out["rerank"] = mean_r1(sel, "rerank")
    return out
