"""PoCo global encoder (spec 3.3; authors' ContextCluster + coarse head): frame -> descriptor and tap.

    level 0 (3000 x 9) --embed--> L1 (800 x 64) --S0--> --R1--> L2 (300 x 128) --S1--> tap
      --R2--> L3 (100 x 320) --S2--> --R3--> L4 (40 x 512) --S3--> head PCF -> 256, L2-normalised

(paper sizes). Reducer s maps level s to s+1 through edges[s] and refines within it through
self_edges[s]; stage s clusters level s+1 around the level s+2 centres through edges[s+1].

The sampling pyramid comes in as inputs (spec 11.2): idx_s are level s's points as indices into level 0
(their geometry is a gather of the input), edges_s / self_edges_s the kNN tables. Input and output names
are those of the ONNX graph.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch.nn.functional as F
from torch import Tensor, nn

from model.encoders.config import NUM_STAGES, TAP_STAGE, EncoderConfig
from model.networks.cluster_block import ClusterStage
from model.networks.gather import flat_index, gather_rows
from model.networks.pcf import PCFConfig, PCFLayer
from model.networks.reducer import PointReducer

GEOMETRY_CHANNELS = 6  # xyz + normal: what sampling, kNN and the VI coordinates see

ENCODER_INPUTS: tuple[str, ...] = (
    "points",
    *(f"idx_{s}" for s in range(1, NUM_STAGES + 1)),
    *(f"edges_{s}" for s in range(NUM_STAGES + 1)),
    *(f"self_edges_{s}" for s in range(NUM_STAGES)),
)
ENCODER_OUTPUTS: tuple[str, ...] = ("descriptor", "features", "geometry", "centre_neighbours")


class EncoderOutput(NamedTuple):
    """What the encoder returns (a tuple, so it traces and exports as four outputs).

    descriptor [B x D] float32: the L2-normalised global descriptor (D = descriptor_dim, 256).
    features [B x n_2 x C1] float32: the reranker tap, stage-1 features after its GroupNorm
        (n_2 = 300 points of pyramid level 2, C1 = embed_dims[1]).
    geometry [B x n_2 x 6] float32: xyz and normal of those points (camera frame).
    centre_neighbours [B x n_3 x K_2] int64: edges_2, each level-3 centre's K_2 = 20 neighbours as indices
        into the n_2 tap points (n_3 = 100).
    """

    descriptor: Tensor
    features: Tensor
    geometry: Tensor
    centre_neighbours: Tensor


class DescriptorHead(nn.Module):
    """One PCF from the last level to a single virtual point (authors' coarse model).

    The virtual point sits at the mean xyz and the (unnormalised) mean normal of the points; all of them
    are its neighbours, so the guidance key is their max.
    """

    def __init__(self, in_channels: int, out_channels: int, cfg: PCFConfig) -> None:
        super().__init__()
        self.pcf = PCFLayer(in_channels, out_channels, cfg, residual=False)

    def forward(self, geo: Tensor, feats: Tensor) -> Tensor:
        """geo [B x N x 6], feats [B x N x C] -> descriptor [B x D], L2-normalised."""
        centre = geo.mean(dim=1, keepdim=True)  # [B x 1 x 6]
        out = self.pcf(geo, feats, centre, None)  # [B x 1 x D]
        return F.normalize(out.squeeze(1), dim=-1)


class PoCoEncoder(nn.Module):
    """The PoCo encoder and descriptor head. See EncoderOutput for what it returns."""

    input_names = ENCODER_INPUTS
    output_names = ENCODER_OUTPUTS

    def __init__(self, cfg: EncoderConfig) -> None:
        super().__init__()
        self.cfg = cfg
        reducer_pcf = cfg.pcf(cfg.reducer_heads)
        dims = (cfg.in_channels, *cfg.embed_dims)
        self.reducers = nn.ModuleList(
            PointReducer(dims[s], dims[s + 1], reducer_pcf, cfg.reducer_residual_blocks)
            for s in range(NUM_STAGES)
        )
        self.stages = nn.ModuleList(
            ClusterStage(
                cfg.embed_dims[s],
                cfg.heads[s],
                cfg.head_dim,
                cfg.layers[s],
                cfg.mlp_ratios[s],
                cfg.layer_scale_init,
            )
            for s in range(NUM_STAGES)
        )
        self.head = DescriptorHead(cfg.embed_dims[-1], cfg.descriptor_dim, cfg.pcf(cfg.head_heads))

    def forward(
        self,
        points: Tensor,
        idx_1: Tensor,
        idx_2: Tensor,
        idx_3: Tensor,
        idx_4: Tensor,
        edges_0: Tensor,
        edges_1: Tensor,
        edges_2: Tensor,
        edges_3: Tensor,
        edges_4: Tensor,
        self_edges_0: Tensor,
        self_edges_1: Tensor,
        self_edges_2: Tensor,
        self_edges_3: Tensor,
    ) -> EncoderOutput:
        """Encode a batch of frames (sizes of the default pyramid in brackets).

        points [B x n_0 x 9] float32 (3000): xyz, normal, rgb in camera coordinates (NetworkInput.points).
        idx_s [B x n_s] int64 (800, 300, 100, 40): level s as indices into level 0.
        edges_s [B x n_{s+1} x K_s] int64 (800x98, 300x50, 100x20, 40x10, 20x10): into level s.
        self_edges_s [B x n_{s+1} x K_s] int64 (800x98, 300x50, 100x20, 40x10): into level s+1.
        Returns EncoderOutput(descriptor [B x 256], features [B x 300 x C1], geometry [B x 300 x 6],
        centre_neighbours [B x 100 x 20]).
        """
        edges = (edges_0, edges_1, edges_2, edges_3, edges_4)
        self_edges = (self_edges_0, self_edges_1, self_edges_2, self_edges_3)
        idx = (idx_1, idx_2, idx_3, idx_4)
        sizes = (points.shape[1], *(i.shape[1] for i in idx))

        geo0 = points[..., :GEOMETRY_CHANNELS]
        geos = [geo0, *(gather_rows(geo0, flat_index(i, sizes[0])) for i in idx)]  # [B x n_s x 6]
        # Flat indices into the B*n_s points of a level, computed once: edges_{s+1} serves stage s and
        # reducer s+1.
        edges_flat = [flat_index(e, sizes[s]) for s, e in enumerate(edges)]
        self_flat = [flat_index(e, sizes[s + 1]) for s, e in enumerate(self_edges)]
        x = points
        tap = geos[0]
        for s in range(NUM_STAGES):
            k = self.cfg.reducer_neighbours[s]  # the tables are sorted: a prefix is the k nearest
            down, within = (
                (edges_flat[s], self_flat[s])
                if k is None
                else (edges_flat[s][..., :k], self_flat[s][..., :k])
            )
            x = self.reducers[s](geos[s], x, geos[s + 1], down, within)
            x = self.stages[s](x, edges_flat[s + 1])
            if s == TAP_STAGE:
                tap = x
        descriptor = self.head(geos[NUM_STAGES], x)
        return EncoderOutput(descriptor, tap, geos[TAP_STAGE + 1], edges[TAP_STAGE + 1])

    def forward_batch(self, batch: Mapping[str, Tensor]) -> EncoderOutput:
        """forward() on a collated batch (model.batch.collate); keys beyond input_names are ignored."""
        return self(**{name: batch[name] for name in self.input_names})
