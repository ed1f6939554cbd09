"""Reranker on training vs held-out scenes: global vs r_s vs fused R@1 on a subset of a split's queries."""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from model.checkpoint import read_checkpoint
from model.evaluation.evaluate import candidate_cosines, rerank_scores
from model.evaluation.predictions import export_predictions
from model.evaluation.protocol import build_protocol
from model.evaluation.recall import ranking_by_similarity, recall_at_k, rerank_top
from model.ranking import RankingConfig, final_scores
from model.training.frame_table import DatasetSelection, FrameTable

torch.set_num_threads(1)
ck, data, split, nq = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
c = read_checkpoint(Path(ck))
model = c.build().eval()
table = FrameTable.load([DatasetSelection(Path(data), (split,), "query")], c.config.preprocess.pyramid, None)
sc = list(range(len(table.scenes)))
proto = build_protocol(table, sc, sc, "dominating").subset(nq, 0)
frames = np.union1d(proto.queries, proto.database)
preds = export_predictions(model, table, frames, Path(f"/tmp/diag_{split}.npz"), "")
qr, dr = preds.rows(proto.queries), preds.rows(proto.database)
db_row = {int(f): k for k, f in enumerate(proto.database)}
self_rows = np.array([db_row.get(int(q), -1) for q in proto.queries], dtype=np.int64)
ranked = ranking_by_similarity(preds.descriptor[qr], preds.descriptor[dr], 20, self_rows)
cands = ranked[:, :20]
rs = rerank_scores(model, preds, qr, dr[cands])
cos = candidate_cosines(preds.descriptor, qr, dr[cands])
scored = proto.scored("strict")
gt = [proto.gt_strict[q] for q in scored]
out = {
    "split": split,
    "queries": len(scored),
    "db": len(proto.database),
    "rs_mean": float(rs.mean()),
    "rs_std_within": float(rs.std(1).mean()),
}
for name, rk in [
    ("global", ranked),
    ("r_s", rerank_top(cands, rs)),
    ("fused", rerank_top(cands, final_scores(cos, rs, RankingConfig("fused")))),
]:
    out[name] = round(float(recall_at_k(rk[scored], gt, 1)[0]), 3)
print(json.dumps(out))
