"""Diagnostic: global vs r_s vs fused ranking on a protocol (not project code)."""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from model.checkpoint import read_checkpoint
from model.evaluation.evaluate import rerank_scores
from model.evaluation.predictions import export_predictions
from model.evaluation.protocol import build_protocol
from model.evaluation.recall import ranking_by_similarity, recall_at_k, rerank_top
from model.training.frame_table import DatasetSelection, FrameTable

torch.set_num_threads(1)
ck, split = sys.argv[1], sys.argv[2]
data = sys.argv[3].split(",")
distr = sys.argv[4].split(",") if len(sys.argv) > 4 and sys.argv[4] else []
c = read_checkpoint(Path(ck))
model = c.build()
sel = [DatasetSelection(Path(d), (split,), "query") for d in data] + [
    DatasetSelection(Path(d), ("test",), "distractor") for d in distr
]
table = FrameTable.load(sel, c.config.preprocess.pyramid, None)
qs = [k for k, s in enumerate(table.scenes) if s.role == "query"]
proto = build_protocol(table, qs, list(range(len(table.scenes))), "dominating")
frames = np.union1d(proto.queries, proto.database)
preds = export_predictions(model, table, frames, Path("/tmp/diag_preds.npz"), "")
qr, dr = preds.rows(proto.queries), preds.rows(proto.database)
ranked = ranking_by_similarity(preds.descriptor[qr], preds.descriptor[dr], 20, -np.ones(len(qr), np.int64))
cands = ranked[:, :20]
rs = rerank_scores(model, preds, qr, dr[cands])
d = preds.descriptor
cos = np.einsum("qd,qrd->qr", d[qr], d[dr[cands]]) / (
    np.linalg.norm(d[qr], axis=1)[:, None] * np.linalg.norm(d[dr[cands]], axis=2)
)
scored = proto.scored("strict")
gt = [proto.gt_strict[q] for q in scored]
out = {"queries": len(scored), "db": len(proto.database)}
for name, rk in [
    ("global", ranked),
    ("r_s", rerank_top(cands, rs)),
    ("fused", rerank_top(cands, 0.5 * cos + 0.5 * rs)),
]:
    out[name] = [round(float(x), 3) for x in recall_at_k(rk[scored], gt, 5)]
print(json.dumps(out))
