"""Rerankers: the paper's SCC + CSCC (CSCPR, spec section 4) and its Table II ablations.

    from model.rerankers import RerankerConfig, build_reranker
    reranker = build_reranker(RerankerConfig(dense_dim=128))      # kind="cscc": SCC + CSCC
    centres = reranker.frame_features(tap, centre_nbrs)             # [B x 100 x 256], once per frame
    scores = reranker.score(query_centres, candidate_centres)       # [B x N], in (0, 1)

The interface every kind implements (``Reranker``, an nn.Module; the encoder and the ONNX export rely
on it):

``frame_features(tap [B x P x dense_dim], centre_nbrs [B x M x K] int64) -> centres [B x M x 256]``
    The per-frame part. tap is the encoder's reranker tap, the features of the P = 300 level-2 points
    (the output of stage S1); centre_nbrs is the pyramid's edges[2], each of the M = 100 level-3
    centres' K = 20 nearest level-2 points (indices into P, self excluded). It runs once per frame,
    at ingestion or for the query, and is exported with the encoder; the map store keeps its output.
``score(query [B x M x 256], candidates [B x N x M x 256]) -> scores [B x N]`` in (0, 1)
    The per-pair part: one query against a batch of N candidates (N is a dynamic axis in the ONNX
    graph). Scores are higher-is-better. ``forward`` is ``score``.

Every kind keeps the M x 256 (heads * head_dim) centre shape, so the map store is the same whatever
the reranker; what a kind puts there differs: SCC centres (cscc, no_correlation), mean-pooled and
MLP-mapped tap features (no_scc), or pooled pre-attention projections (attention, whose self-attention
then runs inside ``score``).

Kinds (RerankerConfig.kind): "cscc" (paper), "no_scc", "no_correlation", "attention"; see
``config.RerankerConfig`` and the modules named in ``cscpr.py`` and ``attention.py`` for their
definitions. Numerics: SCC's GroupNorm has one group over a frame (all P x 256 values, per-channel
affine); every nn.Linear starts trunc-normal(0.02) with zero bias; GELU is the exact (erf) one.
"""

from model.rerankers.base import Reranker
from model.rerankers.config import KINDS, RerankerConfig
from model.rerankers.registry import RERANKERS, build_reranker

__all__ = ["KINDS", "RERANKERS", "Reranker", "RerankerConfig", "build_reranker"]
