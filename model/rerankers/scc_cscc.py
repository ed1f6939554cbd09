"""CSCPRReranker: a per-frame centre module followed by a per-pair scorer (kinds cscc, no_scc,
no_correlation).

    kind             frame_features        score
    cscc             SCC                   CSCC            (the paper's reranker)
    no_scc           CentreMeanPool        CSCC            ("Ours/SCC")
    no_correlation   SCC                   UncorrelatedCSCC ("Ours/Correlation")
"""

from __future__ import annotations

import torch

from model.rerankers.base import Reranker
from model.rerankers.centre_pool import CentreMeanPool
from model.rerankers.config import RerankerConfig
from model.rerankers.cscc import CSCC
from model.rerankers.no_correlation import UncorrelatedCSCC
from model.rerankers.scc import SCC


class CSCPRReranker(Reranker):
    """SCC (or its ablation) per frame + CSCC (or its ablation) per query/candidate pair."""

    def __init__(self, cfg: RerankerConfig) -> None:
        super().__init__(cfg)
        if cfg.kind not in ("cscc", "no_scc", "no_correlation"):
            raise ValueError(f"CSCPRReranker does not build kind {cfg.kind!r}")
        self.frame = CentreMeanPool(cfg) if cfg.kind == "no_scc" else SCC(cfg)
        self.pair = UncorrelatedCSCC(cfg) if cfg.kind == "no_correlation" else CSCC(cfg)

    def frame_features(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> torch.Tensor:
        """Centres of each frame, run once per frame (at ingestion, exported with the encoder).

        tap [B x P x dense_dim]: the encoder's features of the P (300) level-2 points.
        centre_nbrs [B x M x K] int64: each of the M (100) centres' K (20) neighbours among the P points.
        Returns centres [B x M x centre_dim] (100 x 256).
        """
        self._check_tap(tap, centre_nbrs)
        return self.frame(tap, centre_nbrs)

    def score(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """Local scores of N candidates per query.

        query [B x M x centre_dim]: frame_features of the query frames.
        candidates [B x N x M x centre_dim]: frame_features of N candidate frames per query.
        Returns scores [B x N] in (0, 1), higher = more likely the same place.
        """
        self._check_centres(query, candidates)
        return self.pair(query, candidates)
