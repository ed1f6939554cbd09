"""Parameter-free local score on encoder taps: does the encoder's level-2 feature carry matching signal?"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from model.checkpoint import read_checkpoint
from model.evaluation.protocol import build_protocol
from model.evaluation.recall import ranking_by_similarity, recall_at_k, rerank_top
from model.training.embedding import embed_frames
from model.training.frame_table import DatasetSelection, FrameTable

torch.set_num_threads(1)
ck, split, data = sys.argv[1], sys.argv[2], sys.argv[3].split(",")
c = read_checkpoint(Path(ck))
model = c.build()
model.eval()
sel = [DatasetSelection(Path(d), (split,), "query") for d in data]
table = FrameTable.load(sel, c.config.preprocess.pyramid, None)
proto = build_protocol(table, list(range(len(table.scenes))), list(range(len(table.scenes))), "dominating")
frames = np.union1d(proto.queries, proto.database)
out = embed_frames(model, table, frames, taps=True)
row = {int(f): k for k, f in enumerate(frames)}
tap = torch.from_numpy(out.tap)
nb = torch.from_numpy(out.centre_neighbours)
cen = torch.stack([tap[i][nb[i]].mean(1) for i in range(len(frames))])  # F x 100 x C
cen = torch.nn.functional.normalize(cen - cen.mean((0, 1), keepdim=True), dim=-1)
with torch.no_grad():
    scc = model.reranker.frame_features(tap, nb)
scc = torch.nn.functional.normalize(scc, dim=-1)
desc = out.descriptor
qr = np.array([row[int(q)] for q in proto.queries])
dr = np.array([row[int(d)] for d in proto.database])
ranked = ranking_by_similarity(desc[qr], desc[dr], 20, -np.ones(len(qr), np.int64))
cands = ranked[:, :20]


def nn_score(feat, top=None):
    s = np.zeros(cands.shape)
    for i, q in enumerate(qr):
        sim = torch.einsum("mc,rnc->rmn", feat[q], feat[dr[cands[i]]])
        if top is None:
            s[i] = (sim.max(2).values.mean(1)).numpy()
        else:
            s[i] = sim.flatten(1).topk(top, dim=1).values.mean(1).numpy()
    return s


scored = proto.scored("strict")
gt = [proto.gt_strict[q] for q in scored]
res = {"q": len(scored)}
meth = [("global", ranked), ("nn_taps", rerank_top(cands, nn_score(cen)))]
for t in (64, 500, 2000):
    meth.append((f"top{t}_taps", rerank_top(cands, nn_score(cen, t))))
for name, rk in meth:
    res[name] = [round(float(x), 3) for x in recall_at_k(rk[scored], gt, 5)]
print(json.dumps(res))
