"""RerankerConfig: the architecture of a reranker (SCC/CSCC and its Table II ablations).

Part of a checkpoint's config, like the encoder's. Defaults are the paper configuration (spec section 4,
the authors' ``CoCsConfig`` for ``CrossCluster``: dense_dim 128, heads 8, head_dim 32, mlp_ratio 4,
max_matches 500); ``dense_dim`` is the width of the encoder's reranker tap and is set by the encoder
variant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

RerankerKind = Literal["cscc", "attention", "no_scc", "no_correlation"]
MaskedPairs = Literal["lc_zero", "excluded"]
CSCCImpl = Literal["fast", "naive"]

KINDS: tuple[str, ...] = ("cscc", "attention", "no_scc", "no_correlation")


@dataclass(frozen=True)
class RerankerConfig:
    """How a reranker is built.

    kind: which reranker (paper Table II):
        "cscc"           SCC per frame + CSCC per pair: the paper's model (the authors' ``cross_type 1``).
        "no_scc"         "Ours/SCC": SCC replaced by the mean of the tap over each centre's neighbours,
                         mapped by an MLP to the centre width; CSCC unchanged.
        "no_correlation" "Ours/Correlation": SCC unchanged; CSCC without the correlation matrix: no
                         top-k, no weighting, the plain mean of l_c over all centre pairs.
        "attention"      "Attention": self- then cross-attention blocks in place of SCC/CSCC.
    dense_dim: channels of the encoder tap (the 300 level-2 points' features), C.
    heads, head_dim: SCC/CSCC heads; the centre width is heads * head_dim (256), for every kind, so the
        map store holds 100 x 256 per frame whatever the reranker.
    mlp_ratio: SCC's output MLP (and no_scc's centre MLP) has int(dense_dim * mlp_ratio) hidden units.
    cscc_hidden: hidden units of CSCC's l_q, l_d (head_dim -> cscc_hidden -> head_dim) and l_c
        (2 head_dim -> cscc_hidden -> head_dim).
    score_hidden: hidden units of the score head l_f (heads * head_dim -> score_hidden -> 1).
    max_matches: centre pairs kept per head and candidate by CSCC's top-k (of num_centres**2).
    masked_pairs: what pairs outside the top-k contribute to CSCC's sums. "lc_zero" (default): l_c(0),
        as in the authors' code, where l_c runs on all pairs and the masked ones have zero input.
        "excluded": nothing, as the paper's wording ("aggregates the most correlated 500 features").
        The normalisers are the same in both modes (masked correlations are 0).
    cscc_impl: "fast" (closed form for masked pairs, l_c's first layer split per centre, its second layer
        applied after the sums; spec 11.3) or "naive" (literal: l_c on every pair). Same function;
        tests hold them equal to 1e-5.
    num_centres: centres per frame (pyramid level 3), M.
    centre_knn: tap points averaged into each centre (edges[2] width), K.
    norm_eps: epsilon of SCC's frame GroupNorm (torch's GroupNorm default).
    init_std: std of the truncated-normal init of every Linear weight (biases start at 0); 0.02 is the
        authors'. None: 1 / sqrt(fan_in) per layer instead. With narrow layers (the cpu variant's 32-64
        channels) std 0.02 shrinks the signal ~10x per layer over the ~9 layers from the taps to the
        score, so the score starts constant and the SCC layers get gradients of ~1e-10; the reranker
        then only learns the positives' base rate (see model/variants.py).
    attn_self_layers, attn_cross_layers: blocks of the "attention" kind (self-attention within each frame,
        then bidirectional cross-attention between query and candidate).
    attn_mlp_ratio: feed-forward hidden units of each attention block = int(centre width * ratio).
    """

    kind: RerankerKind = "cscc"
    dense_dim: int = 128
    heads: int = 8
    head_dim: int = 32
    mlp_ratio: float = 4.0
    cscc_hidden: int = 128
    score_hidden: int = 128
    max_matches: int = 500
    masked_pairs: MaskedPairs = "lc_zero"
    cscc_impl: CSCCImpl = "fast"
    num_centres: int = 100
    centre_knn: int = 20
    norm_eps: float = 1e-5
    init_std: float | None = 0.02
    attn_self_layers: int = 2
    attn_cross_layers: int = 2
    attn_mlp_ratio: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.masked_pairs not in ("lc_zero", "excluded"):
            raise ValueError(f"masked_pairs must be 'lc_zero' or 'excluded', got {self.masked_pairs!r}")
        if self.init_std is not None and not self.init_std > 0:
            raise ValueError(f"init_std must be > 0 or None (1/sqrt(fan_in)), got {self.init_std!r}")
        if self.cscc_impl not in ("fast", "naive"):
            raise ValueError(f"cscc_impl must be 'fast' or 'naive', got {self.cscc_impl!r}")
        for name in (
            "dense_dim",
            "heads",
            "head_dim",
            "cscc_hidden",
            "score_hidden",
            "num_centres",
            "centre_knn",
            "max_matches",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_matches > self.num_centres**2:
            raise ValueError(
                f"max_matches ({self.max_matches}) exceeds the {self.num_centres**2} centre pairs"
            )
        if int(self.dense_dim * self.mlp_ratio) < 1 or int(self.centre_dim * self.attn_mlp_ratio) < 1:
            raise ValueError("mlp_ratio and attn_mlp_ratio must leave at least one hidden unit")
        if self.attn_self_layers < 0 or self.attn_cross_layers < 0:
            raise ValueError("attention layer counts must be >= 0")

    @property
    def centre_dim(self) -> int:
        """Width of a centre feature, heads * head_dim (256 in the paper configuration)."""
        return self.heads * self.head_dim

    @property
    def mlp_hidden(self) -> int:
        """Hidden units of SCC's output MLP, int(dense_dim * mlp_ratio) (512)."""
        return int(self.dense_dim * self.mlp_ratio)
