"""EncoderConfig: the architecture of a PoCo encoder. Part of a checkpoint's config.

Defaults are the paper configuration (spec 3.3, the authors' CoCsConfig): four stages of 64/128/320/512
channels over pyramid levels 1-4 (800/300/100/40 points), 4/4/12/4 context-cluster blocks.
"""

from __future__ import annotations

from dataclasses import dataclass

from model.geometry.pyramid import PyramidConfig, TableWidths
from model.networks.pcf import PCFConfig

NUM_STAGES = 4  # the encoder's forward names its inputs for 4 stages over a 5-level pyramid
TAP_STAGE = 1  # the reranker reads stage 1 (pyramid level 2, 300 points) and its centre table edges[2]


@dataclass(frozen=True)
class EncoderConfig:
    """How a PoCo encoder is built.

    embed_dims: channels of stages 0-3 (stage s works on pyramid level s+1). embed_dims[1] is the width
        of the reranker tap (RerankerConfig.dense_dim).
    heads: context-cluster heads per stage, each head_dim wide.
    layers: context-cluster blocks per stage.
    mlp_ratios: hidden units of each block's MLP = int(dim * ratio).
    head_dim: width of one cluster head (query, value).
    in_channels: input channels per point (xyz, normal, rgb).
    reducer_heads: guidance heads of the reducers' PCF layers; embed_dims[s] / 4 must be a multiple.
    reducer_residual_blocks: PCF layers within level s+1 after each reducer's downsampling PCF.
    reducer_neighbours: per reducer s, how many of the nearest neighbours of edges_s and self_edges_s
        its PCFs read (the tables are sorted by distance, so a prefix is the k nearest); None = all K_s
        (98/50/20/10, the paper). A PCF's cost is linear in it, so the CPU variant reads fewer at
        level 1 while every variant shares one preprocessing.
    guidance_dim, weightnet_hidden, weightnet_dim: PCF sizes (spec 3.1: 32, (9, 16), 16).
    head_heads: guidance heads of the head PCF; descriptor_dim / 4 must be a multiple.
    descriptor_dim: length of the L2-normalised global descriptor.
    layer_scale_init: initial value of the blocks' layer-scale vectors.
    """

    embed_dims: tuple[int, ...] = (64, 128, 320, 512)
    heads: tuple[int, ...] = (6, 6, 12, 12)
    layers: tuple[int, ...] = (4, 4, 12, 4)
    mlp_ratios: tuple[float, ...] = (8, 8, 4, 4)
    head_dim: int = 32
    in_channels: int = 9
    reducer_heads: int = 4
    reducer_residual_blocks: int = 1
    reducer_neighbours: tuple[int | None, ...] = (None, None, None, None)
    guidance_dim: int = 32
    weightnet_hidden: tuple[int, ...] = (9, 16)
    weightnet_dim: int = 16
    head_heads: int = 8
    descriptor_dim: int = 256
    layer_scale_init: float = 1e-5

    def __post_init__(self) -> None:
        for name in ("embed_dims", "heads", "layers", "mlp_ratios"):
            if len(getattr(self, name)) != NUM_STAGES:
                raise ValueError(f"{name} must have {NUM_STAGES} entries, got {getattr(self, name)}")
        for s, dim in enumerate(self.embed_dims):
            if dim % 4 or (dim // 4) % self.reducer_heads:
                raise ValueError(
                    f"embed_dims[{s}]={dim}: dim/4 must be a multiple of reducer_heads={self.reducer_heads}"
                )
        if len(self.reducer_neighbours) != NUM_STAGES or any(
            k is not None and k < 1 for k in self.reducer_neighbours
        ):
            raise ValueError(f"reducer_neighbours needs {NUM_STAGES} entries, each None or >= 1")
        if self.descriptor_dim % 4 or (self.descriptor_dim // 4) % self.head_heads:
            raise ValueError(f"descriptor_dim/4 ({self.descriptor_dim}/4) must be a multiple of head_heads")
        positive = (
            *self.heads,
            *self.layers,
            self.head_dim,
            self.in_channels,
            self.guidance_dim,
            self.weightnet_dim,
            *self.weightnet_hidden,
        )
        if min(positive) < 1 or min(self.mlp_ratios) <= 0 or self.reducer_residual_blocks < 0:
            raise ValueError("heads, layers, widths and mlp_ratios must be positive")

    @property
    def tap_dim(self) -> int:
        """Channels of the reranker tap (stage-1 features)."""
        return self.embed_dims[TAP_STAGE]

    def reducer_knn(self, stage: int, available: int) -> int:
        """Neighbours reducer `stage` reads from tables of `available` columns."""
        k = self.reducer_neighbours[stage]
        return available if k is None else min(k, available)

    def table_widths(self, pyramid: PyramidConfig) -> TableWidths:
        """The columns of each kNN table of `pyramid` this encoder reads: the tables its graph is fed.

        edges_0 and self_edges_s are read by reducer s only (reducer_knn of them); edges_s, s >= 1, also
        by stage s-1, in full. self_edges of the last level is read by no one and stays at its K.
        """
        knn = pyramid.knn
        edges = (self.reducer_knn(0, knn[0]), *knn[1:])
        self_edges = tuple(self.reducer_knn(s, k) if s < NUM_STAGES else k for s, k in enumerate(knn))
        return TableWidths(edges=edges, self_edges=self_edges)

    def pcf(self, heads: int) -> PCFConfig:
        """The PCF sizes of this encoder with `heads` guidance heads."""
        return PCFConfig(
            heads=heads,
            guidance_dim=self.guidance_dim,
            weightnet_hidden=self.weightnet_hidden,
            weightnet_dim=self.weightnet_dim,
        )
