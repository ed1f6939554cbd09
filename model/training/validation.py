"""Recall during training: global and reranked Recall@1 of a model on a validation FrameTable."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from model.cscpr import CSCPRModel
from model.evaluation.evaluate import candidate_cosines
from model.evaluation.protocol import Protocol, build_protocol
from model.evaluation.recall import ranking_by_similarity, recall_at_k, rerank_top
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
