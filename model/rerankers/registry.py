"""build_reranker: RerankerConfig -> Reranker, by ``cfg.kind``."""

from __future__ import annotations

from collections.abc import Callable

from model.rerankers.attention import AttentionReranker
from model.rerankers.base import Reranker
from model.rerankers.config import KINDS, RerankerConfig
from model.rerankers.scc_cscc import CSCPRReranker

RERANKERS: dict[str, Callable[[RerankerConfig], Reranker]] = {
    "cscc": CSCPRReranker,
    "no_scc": CSCPRReranker,
    "no_correlation": CSCPRReranker,
    "attention": AttentionReranker,
}
assert set(RERANKERS) == set(KINDS)


def build_reranker(cfg: RerankerConfig | None = None) -> Reranker:
    """A freshly initialised reranker of kind cfg.kind (the paper's SCC + CSCC when cfg is None)."""
    cfg = cfg or RerankerConfig()
    return RERANKERS[cfg.kind](cfg)
